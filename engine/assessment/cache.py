"""The distance-map cache on disk: one file per CT content hash and mask settings.

A file is trusted only when it loads whole (zip CRCs), its stored key equals the wanted one
(CT SHA-256, mask settings, version) and its arrays have the shapes, types and value ranges
a map must have; anything else is rebuilt and replaced. Files are written to a temporary
name and renamed (a crash leaves no partial map), owner-only (derived from a patient CT).
Any thread may call these.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import uuid
import zipfile
from pathlib import Path

import numpy as np

from engine.assessment.kernels import map_is_valid, use_threads
from engine.assessment.mask import MaskParams
from engine.assessment.distance_map import (BAND_MM, DistanceMap, build_distance_map,
                                            map_key)

log = logging.getLogger(__name__)


def cache_path(cache_dir, key: dict) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:32]
    return Path(cache_dir) / f"dmap-{digest}.npz"


def _expected_affine(volume, offset) -> np.ndarray:
    a = np.array(volume.affine, np.float64)
    a[:3, 3] = volume.index_to_lps(offset)
    return a


def load_cached(path: Path, key: dict, volume) -> DistanceMap | None:
    """The map in ``path`` if it is whole and is the map of ``key`` for ``volume``, else None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if json.loads(str(z["key"])) != key:
                log.warning("distance map %s: made from another CT or settings; rebuilding", path)
                return None
            sd, feat = z["sd"], z["feat"]
            offset = tuple(int(v) for v in z["offset"])
            ct_shape = tuple(int(v) for v in z["ct_shape"])
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        log.warning("distance map %s unreadable (%s); rebuilding", path, exc)
        return None
    band = float(key["band_mm"])
    problem = None
    if sd.dtype != np.float32 or sd.ndim != 3 or feat.dtype != np.int32 or feat.shape != sd.shape:
        problem = "arrays of the wrong type or shape"
    elif ct_shape != tuple(volume.shape) or len(offset) != 3 or any(
            o < 0 or o + n > m for o, n, m in zip(offset, sd.shape, ct_shape)):
        problem = "a crop that does not fit the CT"
    elif not map_is_valid(sd, feat, band):
        problem = "distances or features out of range"
    if problem:
        log.warning("distance map %s: %s; rebuilding", path, problem)
        return None
    return DistanceMap(sd, feat, _expected_affine(volume, offset), offset, ct_shape, band, key)


def save(path: Path, dmap: DistanceMap) -> None:
    """Write ``dmap`` to ``path`` atomically (temporary file, fsync, rename), owner-only."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}-{path.name}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, sd=dmap.sd, feat=dmap.feat, offset=np.asarray(dmap.offset, np.int64),
                     ct_shape=np.asarray(dmap.ct_shape, np.int64),
                     key=json.dumps(dmap.key, sort_keys=True))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_or_build(volume, params: MaskParams, cache_dir=None, threads: int = 2,
                  band_mm: float = BAND_MM, ct_hash: str | None = None) -> tuple[DistanceMap, bool]:
    """(the distance map of ``volume``, whether it came from the cache).

    ``cache_dir`` None: no cache. A cache that cannot be written is logged, not fatal.
    ``ct_hash``: ``volume.content_hash()`` when the caller has it already (hashing a
    512x512x300 CT takes 0.2 s, ~2 s when its array is Fortran-ordered as NIfTI gives it).
    """
    use_threads(threads)
    key = map_key(ct_hash or volume.content_hash(), params, band_mm)
    path = cache_path(cache_dir, key) if cache_dir is not None else None
    if path is not None:
        dmap = load_cached(path, key, volume)
        if dmap is not None:
            return dmap, True
    dmap = build_distance_map(volume, params, threads=threads, band_mm=band_mm, key=key)
    if path is not None:
        try:
            save(path, dmap)
        except OSError as exc:
            log.warning("distance map not cached in %s: %s", path.parent, exc)
    return dmap, False
