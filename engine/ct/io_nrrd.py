"""NRRD CT reading (pynrrd): the file's ``space`` decides how its world maps to LPS.

Accepted spaces: left-posterior-superior, right-anterior-superior, left-anterior-superior
(or LPS, RAS, LAS; case-insensitive). A file without ``space`` is refused unless the
caller names one (``nrrd_space``, from config); a file's own ``space`` always wins.
Geometry comes from ``space directions`` and ``space origin``; without directions, the
per-axis ``spacings`` are taken as axis-aligned in that space (origin 0 when absent).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.ct.io_common import make_volume, squeeze_to_3d, to_hu_dtype, translating
from engine.ct.io_size import check_compressed, check_raw, check_voxel_count, declared_voxels
from engine.ct.plausibility import Stored, check_ct
from engine.ct.volume import CTLoadError, Volume

# Each accepted space -> diagonal that maps its x, y, z to LPS.
_SPACES = {
    "left-posterior-superior": (1.0, 1.0, 1.0),
    "right-anterior-superior": (-1.0, -1.0, 1.0),
    "left-anterior-superior": (1.0, -1.0, 1.0),
}
_ABBREV = {"lps": "left-posterior-superior", "ras": "right-anterior-superior",
           "las": "left-anterior-superior"}


# Bytes per sample of each NRRD type name (the NRRD0005 spec's list); "block" is refused.
_TYPE_BYTES = {name: n for n, names in {
    1: "signed char|int8|int8_t|uchar|unsigned char|uint8|uint8_t",
    2: "short|short int|signed short|signed short int|int16|int16_t|ushort|unsigned short|"
       "unsigned short int|uint16|uint16_t",
    4: "int|signed int|int32|int32_t|uint|unsigned int|uint32|uint32_t|float",
    8: "longlong|long long|long long int|signed long long|signed long long int|int64|int64_t|"
       "ulonglong|unsigned long long|unsigned long long int|uint64|uint64_t|double",
}.items() for name in names.split("|")}
_COMPRESSED = {"gzip": "gzip", "gz": "gzip", "bzip2": "bzip2", "bz2": "bzip2"}
_TEXT = {"ascii", "text", "txt"}


def _read_header(path: Path) -> tuple[dict, int]:
    """The parsed header and the byte offset where attached data would start."""
    import nrrd

    with translating(path, "unreadable NRRD file: corrupt, truncated or not NRRD"):
        with open(path, "rb") as fh:
            header = nrrd.read_header(fh)
            return header, fh.tell()


def _check_declared_size(path: Path, header: dict, offset: int) -> None:
    """The header's sizes x type against the bytes the (attached or detached) data holds,
    before pynrrd reads anything (``io_size``)."""
    missing = [f for f in ("dimension", "type", "encoding", "sizes") if f not in header]
    if missing:
        raise CTLoadError(path, f"NRRD header lacks {', '.join(missing)}")
    sizes = np.atleast_1d(header["sizes"]).tolist()
    n = declared_voxels(path, sizes)
    itemsize = _TYPE_BYTES.get(str(header["type"]).strip().lower())
    if itemsize is None:
        raise CTLoadError(path, f"unsupported NRRD sample type '{header['type']}'")
    declared = n * itemsize
    data_file = header.get("data file", header.get("datafile"))
    data_path = path
    if data_file is not None:
        data_path = Path(str(data_file))
        data_path = data_path if data_path.is_absolute() else path.parent / data_path
        offset = 0
    line_skip = int(header.get("line skip", header.get("lineskip", 0)))
    byte_skip = int(header.get("byte skip", header.get("byteskip", 0)))
    if line_skip > 0:
        try:
            with open(data_path, "rb") as fh:
                fh.seek(offset)
                for _ in range(line_skip):
                    fh.readline()
                offset = fh.tell()
        except OSError as exc:
            raise CTLoadError(path, f"cannot read the data file {data_path.name} "
                                    f"({exc.strerror or exc})") from None
    encoding = str(header["encoding"]).strip().lower()
    if encoding == "raw":
        if byte_skip == -1:      # the data are the file's last ``declared`` bytes
            check_raw(path, data_path, 0, declared)
        else:
            check_raw(path, data_path, offset + max(0, byte_skip), declared)
    elif encoding in _COMPRESSED:
        # pynrrd inflates the whole stream: it must hold exactly what the header says.
        need = declared + max(0, byte_skip)
        check_compressed(path, data_path, offset, need, _COMPRESSED[encoding], exact=byte_skip != -1)
    elif encoding in _TEXT:
        check_raw(path, data_path, offset, n)    # at least one character per sample
    else:
        raise CTLoadError(path, f"unsupported NRRD encoding '{header['encoding']}'")
    check_voxel_count(path, sizes)


def normalise_space(space: str) -> str | None:
    """The full NRRD name of an accepted anatomical space, or None if not accepted."""
    key = str(space).strip().lower()
    key = _ABBREV.get(key, key)
    return key if key in _SPACES else None


def _geometry(path: Path, header: dict) -> tuple[np.ndarray, np.ndarray]:
    """(3x3 columns = axis vectors, origin) in the file's own space."""
    origin = header.get("space origin")
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    if "space directions" in header:
        dirs = np.asarray(header["space directions"], dtype=np.float64)
        # pynrrd writes NaN rows for non-spatial axes ("none"); keep the spatial rows.
        spatial = dirs[np.all(np.isfinite(dirs), axis=1)] if dirs.ndim == 2 else dirs
        if spatial.shape != (3, 3):
            raise CTLoadError(path, f"wrong dimensionality: need 3 spatial axes, the "
                                    f"space directions give {len(spatial)}")
        columns = spatial.T  # row a of "space directions" is axis a's step vector
    elif "spacings" in header:
        spacings = np.asarray(header["spacings"], dtype=np.float64)[:3]
        if spacings.shape != (3,) or not np.all(np.isfinite(spacings)):
            raise CTLoadError(path, "no usable geometry: 'spacings' must give 3 finite values")
        if np.any(spacings <= 0):
            # A sign here is ambiguous (a flip, or a broken header); 'space directions' say flips.
            raise CTLoadError(path, f"implausible voxel spacing: 'spacings' "
                                    f"{' '.join(f'{s:g}' for s in spacings)} must be positive "
                                    "(give flipped axes as 'space directions')")
        columns = np.diag(spacings)
    else:
        raise CTLoadError(path, "no geometry: neither 'space directions' nor 'spacings' given")
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise CTLoadError(path, "invalid geometry: 'space origin' must be 3 finite values")
    return columns, origin


def load_nrrd(path: Path, nrrd_space: str | None = None, allow_non_ct: bool = False) -> Volume:
    """Read a .nrrd / .nhdr CT into a Volume (HU, voxel -> LPS mm); ``allow_non_ct`` skips
    the CT plausibility rules (``engine.ct.plausibility``), never the safety ones."""
    import nrrd

    header, offset = _read_header(path)
    _check_declared_size(path, header, offset)
    with translating(path, "unreadable NRRD file: corrupt, truncated or not NRRD"):
        # index_order="F" (pynrrd's default, spelled out): data[i, j, k] with i the fastest
        # axis on disk, i.e. axis order matching the rows of "space directions".
        data, header = nrrd.read(str(path), index_order="F")
    space_field = header.get("space")
    if space_field is not None:
        space = normalise_space(space_field)
        if space is None:
            raise CTLoadError(path, f"unsupported NRRD space '{space_field}' (need LPS, RAS "
                                    "or LAS)")
        space_from = "file"
    elif nrrd_space is not None:
        space = normalise_space(nrrd_space)
        if space is None:
            raise CTLoadError(path, f"configured nrrd_space '{nrrd_space}' is not LPS, RAS "
                                    "or LAS")
        space_from = "config"
    else:
        raise CTLoadError(path, "NRRD header has no 'space' field, so its orientation is "
                                "unknown; name it in config (nrrd_space: LPS, RAS or LAS)")
    data = squeeze_to_3d(path, np.asarray(data))
    check_ct(path, data, Stored(data.dtype), allow_non_ct)
    columns, origin = _geometry(path, header)
    to_lps = np.diag(_SPACES[space])
    affine = np.eye(4)
    affine[:3, :3] = to_lps @ columns
    affine[:3, 3] = to_lps @ origin
    meta = {"format": "nrrd", "path": str(path), "space": space, "space_from": space_from}
    return make_volume(path, to_hu_dtype(data), affine, meta)
