"""A slow, independent reference projector: trilinear samples at a fine fixed step, float64.

Used by the benchmark and the tests to measure the fast projectors' error (the quality
bar: ≤ 0.1 % relative RMS against a 0.25 mm step). It shares nothing with the fast path
but the conventions: the volume occupies its voxels' box (index ``-0.5 .. n - 0.5``),
values clamped to the edge voxel beyond the outermost centres, zero outside; rays start
at the source (t ≥ 0); the midpoint rule over each ray's clipped segment.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from engine.geometry import RigidTransform


@numba.njit(cache=True, inline="always")
def _trilinear(vol, x, y, z, c):
    ni, nj, nk = vol.shape[0], vol.shape[1], vol.shape[2]
    x = min(max(x, 0.0), ni - 1.0)
    y = min(max(y, 0.0), nj - 1.0)
    z = min(max(z, 0.0), nk - 1.0)
    i0 = min(int(x), ni - 2) if ni > 1 else 0
    j0 = min(int(y), nj - 2) if nj > 1 else 0
    k0 = min(int(z), nk - 2) if nk > 1 else 0
    i1 = min(i0 + 1, ni - 1)
    j1 = min(j0 + 1, nj - 1)
    k1 = min(k0 + 1, nk - 1)
    fx = x - i0
    fy = y - j0
    fz = z - k0
    c00 = vol[i0, j0, k0, c] * (1 - fx) + vol[i1, j0, k0, c] * fx
    c10 = vol[i0, j1, k0, c] * (1 - fx) + vol[i1, j1, k0, c] * fx
    c01 = vol[i0, j0, k1, c] * (1 - fx) + vol[i1, j0, k1, c] * fx
    c11 = vol[i0, j1, k1, c] * (1 - fx) + vol[i1, j1, k1, c] * fx
    c0 = c00 * (1 - fy) + c10 * fy
    c1 = c01 * (1 - fy) + c11 * fy
    return c0 * (1 - fz) + c1 * fz


@numba.njit(parallel=True, cache=True, nogil=True)
def _render(vol, M, kinv, step, out):
    H, W, C = out.shape
    n = vol.shape
    for v in numba.prange(H):
        for u in range(W):
            d = np.array([kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2],
                          kinv[1, 1] * v + kinv[1, 2], 1.0])
            d /= math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            o = M[:, 3].copy()
            di = np.empty(3)
            for r in range(3):
                di[r] = M[r, 0] * d[0] + M[r, 1] * d[1] + M[r, 2] * d[2]
            tmin, tmax = 0.0, 1e30
            hit = True
            for ax in range(3):
                lo, hi = -0.5, n[ax] - 0.5
                if abs(di[ax]) < 1e-12:
                    if o[ax] < lo or o[ax] > hi:
                        hit = False
                else:
                    t1 = (lo - o[ax]) / di[ax]
                    t2 = (hi - o[ax]) / di[ax]
                    tmin = max(tmin, min(t1, t2))
                    tmax = min(tmax, max(t1, t2))
            for c in range(C):
                out[v, u, c] = 0.0
            if not hit or tmax <= tmin:
                continue
            ns = max(1, int(math.ceil((tmax - tmin) / step)))
            h = (tmax - tmin) / ns
            for s in range(ns):
                t = tmin + (s + 0.5) * h
                x = o[0] + t * di[0]
                y = o[1] + t * di[1]
                z = o[2] + t * di[2]
                for c in range(C):
                    out[v, u, c] += _trilinear(vol, x, y, z, c) * h


def reference_line_integrals(values: np.ndarray, affine: np.ndarray, K: np.ndarray,
                             width: int, height: int, T_pre_source: RigidTransform,
                             step_mm: float = 0.25) -> np.ndarray:
    """∫ values dl (value units · mm) per pixel, (H, W, C) float64.

    ``values``: (ni, nj, nk) or (ni, nj, nk, C) per-voxel quantities (μ in mm⁻¹, or
    densities per material); ``affine``: index -> LPS mm.
    """
    vol = values if values.ndim == 4 else values[..., None]
    M = (np.linalg.inv(affine) @ T_pre_source.matrix)[:3]
    out = np.zeros((height, width, vol.shape[3]), np.float64)
    _render(vol, np.ascontiguousarray(M), np.linalg.inv(K), float(step_mm), out)
    return out
