"""Numba kernels of the assessment: distances from scipy's feature transform, sampling, entry search.

Voxel space throughout: a point's continuous index ``x = A @ (p, 1)`` (``A``: 3x4, LPS mm ->
crop voxel), voxel centres at integers. ``sd`` is the signed distance (mm) to the outer
bone surface, positive in bone, never below ``-band``; ``feat`` holds, for each bone voxel,
the offset (voxels) to its nearest non-bone voxel, 10 bits a component packed in an int32
(``pack_offset``), and -1 elsewhere (also where an offset exceeds +-511 voxels: such a
voxel is sampled trilinearly).

The surface lies half a voxel beyond the last bone voxel centre: with ``v`` the offset
(voxels) from a point to its nearest feature voxel and ``D`` its length in mm, the distance
to the surface is ``D - 0.5 D / |v|`` (half the voxel size along that direction, so
anisotropic voxels are handled). Sampling interpolates ``sd`` trilinearly, except where
the 8 voxels around the point are all bone: there it takes the smallest such distance
from the point to the 8 voxels' nearest features, which is exact on the medial ridge of
a corridor where trilinear interpolation of a distance map cuts the peak by up to
0.35 voxel. Every kernel releases the GIL; none allocates per sample.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def use_threads(threads: int) -> None:
    """Let the parallel kernels use ``threads`` threads (the config's ``threads.numba``)."""
    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


OFFSET_MAX = 511


@numba.njit(cache=True, nogil=True, inline="always")
def pack_offset(oi, oj, ok):
    """Three offsets in -511..511 in one non-negative int32 (-1 when one does not fit)."""
    if abs(oi) > OFFSET_MAX or abs(oj) > OFFSET_MAX or abs(ok) > OFFSET_MAX:
        return -1
    return ((oi + 512) << 20) | ((oj + 512) << 10) | (ok + 512)


@numba.njit(parallel=True, cache=True, nogil=True)
def signed_from_features(mask, ft_in, ft_out, sp, band, sd, feat):
    """Fill ``sd`` (signed mm to the surface, >= -band) and ``feat`` from the two feature maps.

    ``ft_in``: nearest non-bone voxel of every voxel (EDT of the mask); ``ft_out``: nearest
    bone voxel (EDT of its complement).
    """
    ni, nj, nk = mask.shape
    for i in numba.prange(ni):
        for j in range(nj):
            for k in range(nk):
                if mask[i, j, k]:
                    fi, fj, fk = ft_in[0, i, j, k], ft_in[1, i, j, k], ft_in[2, i, j, k]
                    sign = 1.0
                    feat[i, j, k] = pack_offset(fi - i, fj - j, fk - k)
                else:
                    fi, fj, fk = ft_out[0, i, j, k], ft_out[1, i, j, k], ft_out[2, i, j, k]
                    sign = -1.0
                    feat[i, j, k] = -1
                vi, vj, vk = i - fi, j - fj, k - fk
                a, b, c = vi * sp[0], vj * sp[1], vk * sp[2]
                dmm = math.sqrt(a * a + b * b + c * c)
                dvox = math.sqrt(vi * vi + vj * vj + vk * vk)
                val = dmm - 0.5 * dmm / dvox if dvox > 0 else 0.0
                sd[i, j, k] = max(sign * val, -band)


@numba.njit(cache=True, nogil=True, inline="always")
def _at(sd, feat, A, sp, lo, hi, band, px, py, pz):
    """(sd at LPS point p, 1 if p lies outside the CT's grid else 0); NaN reads as outside.

    No fastmath here: the bounds tests must see NaN (numba does not bounds-check indexing).
    """
    x = A[0, 0] * px + A[0, 1] * py + A[0, 2] * pz + A[0, 3]
    y = A[1, 0] * px + A[1, 1] * py + A[1, 2] * pz + A[1, 3]
    z = A[2, 0] * px + A[2, 1] * py + A[2, 2] * pz + A[2, 3]
    if not (lo[0] - 0.5 <= x <= hi[0] + 0.5 and lo[1] - 0.5 <= y <= hi[1] + 0.5
            and lo[2] - 0.5 <= z <= hi[2] + 0.5):
        return -band, 1
    ni, nj, nk = sd.shape
    if not (0.0 <= x <= ni - 1 and 0.0 <= y <= nj - 1 and 0.0 <= z <= nk - 1):
        return -band, 0           # inside the CT but beyond the crop: farther than band from bone
    i0 = min(int(x), ni - 2) if ni > 1 else 0
    j0 = min(int(y), nj - 2) if nj > 1 else 0
    k0 = min(int(z), nk - 2) if nk > 1 else 0
    fx, fy, fz = x - i0, y - j0, z - k0
    acc = 0.0
    best = 1e30
    inside = True
    for di in range(2):
        wi = fx if di else 1.0 - fx
        ii = min(i0 + di, ni - 1)
        for dj in range(2):
            wj = fy if dj else 1.0 - fy
            jj = min(j0 + dj, nj - 1)
            for dk in range(2):
                wk = fz if dk else 1.0 - fz
                kk = min(k0 + dk, nk - 1)
                acc += wi * wj * wk * sd[ii, jj, kk]
                f = feat[ii, jj, kk]
                if f < 0:
                    inside = False
                elif inside:
                    vi = x - ii - (((f >> 20) & 1023) - 512)
                    vj = y - jj - (((f >> 10) & 1023) - 512)
                    vk = z - kk - ((f & 1023) - 512)
                    a, b, c = vi * sp[0], vj * sp[1], vk * sp[2]
                    dmm = math.sqrt(a * a + b * b + c * c)
                    dvox = math.sqrt(vi * vi + vj * vj + vk * vk)
                    best = min(best, dmm - 0.5 * dmm / dvox)
    return (best if inside else acc), 0


@numba.njit(cache=True, nogil=True)
def sample_points(sd, feat, A, sp, lo, hi, band, pts, out, outside):
    """out[n] = sd at LPS ``pts[n]``; outside[n] = 1 where the point is beyond the CT."""
    for n in range(pts.shape[0]):
        v, o = _at(sd, feat, A, sp, lo, hi, band, pts[n, 0], pts[n, 1], pts[n, 2])
        out[n] = v
        outside[n] = o


@numba.njit(cache=True, nogil=True)
def line_minimum(sd, feat, A, sp, lo, hi, band, origin, n, s0, s1, count):
    """(min sd, s of the min, any sample beyond the CT) over ``count`` samples s0..s1 (inclusive)."""
    best, best_s, out = 1e30, s0, 0
    ds = (s1 - s0) / (count - 1) if count > 1 else 0.0
    for m in range(count):
        s = s0 + m * ds
        v, o = _at(sd, feat, A, sp, lo, hi, band, origin[0] + s * n[0], origin[1] + s * n[1],
                   origin[2] + s * n[2])
        out |= o
        if v < best:
            best, best_s = v, s
    return best, best_s, out


@numba.njit(cache=True, nogil=True)
def find_entry(sd, feat, A, sp, lo, hi, band, tip, n, step, reach):
    """s (mm along ``n`` from ``tip``) where the line enters the bone; NaN if not within ``reach``.

    From a tip outside bone the first crossing ahead; from a tip in bone the last crossing
    behind it (where the channel it is in began). Linear interpolation between samples.
    """
    v0, _ = _at(sd, feat, A, sp, lo, hi, band, tip[0], tip[1], tip[2])
    direction = 1.0 if v0 <= 0.0 else -1.0
    prev_s, prev_v = 0.0, v0
    m = 1
    while m * step <= reach + 1e-9:
        s = direction * m * step
        v, _ = _at(sd, feat, A, sp, lo, hi, band, tip[0] + s * n[0], tip[1] + s * n[1],
                   tip[2] + s * n[2])
        if (v > 0.0) != (prev_v > 0.0):
            t = prev_v / (prev_v - v)
            return prev_s + t * (s - prev_s)
        prev_s, prev_v = s, v
        m += 1
    return np.nan


@numba.njit(parallel=True, cache=True, nogil=True)
def map_is_valid(sd, feat, band):
    """Whether every distance is finite and >= -band, and features exist only where sd > 0."""
    ni, nj, nk = sd.shape
    bad = 0
    for i in numba.prange(ni):
        for j in range(nj):
            for k in range(nk):
                v = sd[i, j, k]
                f = feat[i, j, k]
                if not (v >= -band - 1e-3 and v < 1e30) or f < -1 or f >= (1 << 30) or (f >= 0 and v <= 0):
                    bad += 1
    return bad == 0
