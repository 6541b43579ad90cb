"""Refuse a CT file whose header declares more voxel data than the file holds, before reading.

A header is a promise: ``30000 x 30000 x 30000`` int16 voxels is 54 TB, and a reader that
believes it allocates first and finds the file short afterwards (a MemoryError, or swap).
The loaders call these checks between parsing the header and touching the data, so the
only memory ever allocated is what the file can actually fill.

- Uncompressed data: the bytes after the data offset must be at least the declared size.
- gzip: deflate cannot expand more than ``DEFLATE_MAX_RATIO`` : 1, so a declared size
  beyond that many times the compressed bytes is impossible. Otherwise the gzip trailer
  (ISIZE, the uncompressed size mod 2**32) is read; when it equals the declared size the
  file is taken as whole (what one writer of header + data leaves). Anything else (a cut
  stream, several gzip members, trailing bytes, over 4 GiB) is settled by decompressing
  the stream into nothing, in chunks, counting bytes (memory stays at one chunk).
- bzip2: counted the same way (bzip2 has no size field and no useful ratio bound).
- Any format: at most ``MAX_VOXELS`` voxels (2**31 - 1; the DRR kernels index with 32 bits).

Every refusal is ``CTLoadError(path, reason)``; the reason says declared vs held.
"""

from __future__ import annotations

import bz2
import gzip
import os
import zlib
from pathlib import Path

from engine.ct.volume import CTLoadError

MAX_VOXELS = 2**31 - 1
DEFLATE_MAX_RATIO = 1032    # deflate's hard limit: 258-byte matches coded in ~2 bits
_CHUNK = 1 << 20


def _mb(n: int) -> str:
    """Bytes for a message: exact below 100 kB, else 3 significant digits in kB..EB."""
    if n < 100_000:
        return f"{n} bytes"
    for unit in ("kB", "MB", "GB", "TB", "PB", "EB"):
        n /= 1000.0
        if n < 1000 or unit == "EB":
            return f"{n:.3g} {unit}"


def declared_voxels(path, shape) -> int:
    """The product of ``shape`` as a Python int (no overflow); a negative size is refused."""
    n = 1
    for s in shape:
        if int(s) < 0:
            raise CTLoadError(path, f"header declares a negative size: shape {tuple(shape)}")
        n *= int(s)
    return n


def check_voxel_count(path, shape) -> int:
    """``declared_voxels``, refused beyond ``MAX_VOXELS`` (call after the file-size checks,
    whose message says more about a broken header)."""
    n = declared_voxels(path, shape)
    if n > MAX_VOXELS:
        raise CTLoadError(path, f"header declares {n:.3g} voxels (shape {tuple(int(s) for s in shape)}), "
                                f"more than the {MAX_VOXELS:.3g} this loader supports")
    return n


def _refuse_short(path, declared: int, held: int, what: str):
    raise CTLoadError(path, f"header declares {_mb(declared)} of voxel data but the file holds "
                            f"{what}{_mb(held)}: truncated file or a corrupt header")


def check_raw(path, data_path, offset: int, declared: int) -> None:
    """Uncompressed data of ``declared`` bytes starting at ``offset`` in ``data_path``."""
    try:
        size = os.stat(data_path).st_size
    except OSError as exc:
        raise CTLoadError(path, f"cannot read the data file {Path(data_path).name} "
                                f"({exc.strerror or exc})") from None
    if offset < 0 or offset > size:
        raise CTLoadError(path, f"header puts the voxel data at byte {offset}, past the end of "
                                f"the file ({size} bytes)")
    if size - offset < declared:
        _refuse_short(path, declared, size - offset, "")


def _count(fh, encoding: str, limit: int) -> int | None:
    """Decompressed bytes of the stream in ``fh`` (from its position), counting one chunk at
    a time and stopping just past ``limit``; None when the stream is corrupt or cut short
    (the stdlib readers handle multi-member gzip and multi-stream bzip2)."""
    reader = gzip.GzipFile(fileobj=fh, mode="rb") if encoding == "gzip" else bz2.BZ2File(fh)
    total = 0
    try:
        with reader:
            while total <= limit:
                chunk = reader.read(_CHUNK)
                if not chunk:
                    break
                total += len(chunk)
    except EOFError:                  # cut off inside the stream: what came out still counts
        return -total - 1 if total else -1
    except (OSError, zlib.error, ValueError):
        return None
    return total


def check_compressed(path, data_path, offset: int, declared: int, encoding: str,
                     exact: bool = False) -> None:
    """gzip or bzip2 data starting at ``offset``: it must decompress to >= ``declared`` bytes
    (``exact``: to exactly that many, for readers that inflate the whole stream)."""
    try:
        size = os.stat(data_path).st_size
        fh = open(data_path, "rb")
    except OSError as exc:
        raise CTLoadError(path, f"cannot read the data file {Path(data_path).name} "
                                f"({exc.strerror or exc})") from None
    with fh:
        compressed = size - offset
        if compressed <= 0:
            _refuse_short(path, declared, 0, "")
        if encoding == "gzip":
            if declared > DEFLATE_MAX_RATIO * compressed:
                raise CTLoadError(path, f"header declares {_mb(declared)} of voxel data but the "
                                        f"file holds {_mb(compressed)} of gzip, which cannot expand "
                                        f"beyond {_mb(DEFLATE_MAX_RATIO * compressed)}: truncated "
                                        "file or a corrupt header")
            if compressed >= 18 and declared < 2**32:
                fh.seek(size - 4)
                # Only an exact match is trusted: the last 4 bytes of a cut-off stream are
                # arbitrary, so "ISIZE >= declared" would pass most truncated files.
                if int.from_bytes(fh.read(4), "little") == declared:
                    return
        fh.seek(offset)
        held = _count(fh, encoding, declared)
    if held is None:
        raise CTLoadError(path, f"corrupt {encoding} data (the stream does not decompress)")
    if held < 0:                      # a cut-off stream: say how much it held
        _refuse_short(path, declared, -held - 1, "(decompressed, then cut off) ")
    if held < declared:
        _refuse_short(path, declared, held, "(decompressed) ")
    if exact and held > declared:
        raise CTLoadError(path, f"the {encoding} data decompresses to more than the "
                                f"{_mb(declared)} the header declares: corrupt header")
