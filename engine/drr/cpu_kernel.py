"""Fused numba kernels: per-ray clipping plus Joseph-style plane sampling of a Layout.

The parallel unit is an 8x8 pixel tile (``prange`` over tiles); each ray's plane loop is
what LLVM vectorises (``fastmath``, unsigned indices, contiguous planes). All kernels are
compiled once and cached on disk (``cache=True``). Call them only through
:class:`engine.drr.projector.Projector`; thread count is set by the caller
(``numba.set_num_threads``), never read here.

Ray parameters: ``G`` (3x4) maps a point of the source frame to layout coordinates
(``layout.index_to_layout @ inv(volume.affine) @ T_pre_source``); ``kinv`` is K⁻¹ (upper
triangular). Pixel (u, v)'s ray leaves the source origin along K⁻¹ (u, v, 1); ``t`` is
in mm along it.

Everything lives in this one file on purpose: numba's disk cache is invalidated per
source file, so a kernel that inlines a helper from another file could run stale code.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TILE = 8
SUBTILE = 4      # pixels per side of the bone-run frustum test (divides TILE)


@numba.njit(cache=True, inline="always", fastmath=True)
def _ray(u, v, G, kinv, na, nb, P):
    """Clip pixel (u, v)'s ray to the layout box.

    Returns (hit, ac, da, bc, db, p0, p1, w0, w1, dt): planes p0..p1 are crossed, the
    sample on plane p lies at (ac + p*da, bc + p*db), interior planes weigh ``dt`` mm,
    the end planes ``w0`` / ``w1`` mm (their partial overlap).
    """
    dx = kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2]
    dy = kinv[1, 1] * v + kinv[1, 2]
    dz = 1.0
    inv_n = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    dx *= inv_n
    dy *= inv_n
    dz *= inv_n
    o0 = G[0, 3]
    o1 = G[1, 3]
    o2 = G[2, 3]
    d0 = G[0, 0] * dx + G[0, 1] * dy + G[0, 2] * dz
    d1 = G[1, 0] * dx + G[1, 1] * dy + G[1, 2] * dz
    d2 = G[2, 0] * dx + G[2, 1] * dy + G[2, 2] * dz
    tmin = 0.0
    tmax = 1e30
    hit = True
    for ax in range(3):
        if ax == 0:
            o, d, lo, hi = o0, d0, 0.5, na + 0.5
        elif ax == 1:
            o, d, lo, hi = o1, d1, 0.5, nb + 0.5
        else:
            o, d, lo, hi = o2, d2, -0.5, P - 0.5
        if abs(d) < 1e-12:
            if o < lo or o > hi:
                hit = False
        else:
            t1 = (lo - o) / d
            t2 = (hi - o) / d
            if t1 > t2:
                t1, t2 = t2, t1
            tmin = max(tmin, t1)
            tmax = min(tmax, t2)
    if not hit or tmax <= tmin or abs(d2) < 1e-12:
        return False, 0.0, 0.0, 0.0, 0.0, 0, -1, 0.0, 0.0, 0.0
    zl = o2 + tmin * d2
    zh = o2 + tmax * d2
    if zl > zh:
        zl, zh = zh, zl
    dt = 1.0 / abs(d2)
    p0 = min(max(int(math.floor(zl + 0.5)), 0), P - 1)
    p1 = min(max(int(math.floor(zh + 0.5)), 0), P - 1)
    if p0 == p1:
        w0 = (zh - zl) * dt
        w1 = 0.0
    else:
        w0 = (p0 + 0.5 - zl) * dt
        w1 = (zh - (p1 - 0.5)) * dt
    da = d0 / d2
    db = d1 / d2
    ac = o0 - o2 * da
    bc = o1 - o2 * db
    return True, ac, da, bc, db, p0, p1, w0, w1, dt


@numba.njit(cache=True, inline="always", fastmath=True)
def _clamp(x, lo, hi):
    return min(max(x, lo), hi)


@numba.njit(cache=True, inline="always", fastmath=True)
def _bilinear_f32(lay, SA, SB, a, b, p):
    ia = np.uint64(a)
    ib = np.uint64(b)
    fa = np.float32(a - ia)
    fb = np.float32(b - ib)
    base = ia * SA + ib * SB + np.uint64(p)
    v00 = lay[base]
    v10 = lay[base + SA]
    v01 = lay[base + SB]
    v11 = lay[base + SA + SB]
    x0 = v00 + fa * (v10 - v00)
    x1 = v01 + fa * (v11 - v01)
    return x0 + fb * (x1 - x0)


@numba.njit(parallel=True, fastmath=True, cache=True, nogil=True)
def render_mono(lay, na, nb, P, G, kinv, out):
    """Line integral of μ (mm⁻¹ · mm) per pixel into ``out`` (H, W) float32.

    ``lay``: the Layout's data raveled (float32, C order), shape (na+2, nb+2, P).
    """
    H, W = out.shape
    SB = np.uint64(P)
    SA = np.uint64((nb + 2) * P)
    tx_n = (W + TILE - 1) // TILE
    ty_n = (H + TILE - 1) // TILE
    amax = na + 0.5
    bmax = nb + 0.5
    for t in numba.prange(tx_n * ty_n):
        ty = t // tx_n
        tx = t - ty * tx_n
        for v in range(ty * TILE, min(ty * TILE + TILE, H)):
            for u in range(tx * TILE, min(tx * TILE + TILE, W)):
                hit, ac, da, bc, db, p0, p1, w0, w1, dt = _ray(u, v, G, kinv, na, nb, P)
                if not hit:
                    out[v, u] = 0.0
                    continue
                acc = np.float32(0.0)
                for p in range(p0 + 1, p1):
                    acc += _bilinear_f32(lay, SA, SB, ac + p * da, bc + p * db, p)
                total = acc * dt
                a = _clamp(ac + p0 * da, 0.5, amax)
                b = _clamp(bc + p0 * db, 0.5, bmax)
                total += w0 * _bilinear_f32(lay, SA, SB, a, b, p0)
                if p1 > p0:
                    a = _clamp(ac + p1 * da, 0.5, amax)
                    b = _clamp(bc + p1 * db, 0.5, bmax)
                    total += w1 * _bilinear_f32(lay, SA, SB, a, b, p1)
                out[v, u] = total


# Bone occupancy bricks (layout.occupancy_bricks): BRICK_AB in-plane voxels per side,
# 2**BRICK_Z_SHIFT planes. Defined here, not imported: numba's cache only notices changes
# to this file.
BRICK_AB = 8
BRICK_Z_SHIFT = 4


@numba.njit(cache=True, inline="always", fastmath=True)
def _field_run(field, SA, SB, ac, da, bc, db, p_lo, p_hi):
    """Sum of one field's samples over planes p_lo..p_hi-1."""
    acc = np.float32(0.0)
    for p in range(p_lo, p_hi):
        acc += _bilinear_f32(field, SA, SB, ac + p * da, bc + p * db, p)
    return acc


@numba.njit(cache=True, inline="always", fastmath=True)
def _pair_run(f1, f2, SA, SB, ac, da, bc, db, p_lo, p_hi):
    """Sums of two same-shaped fields' samples over planes p_lo..p_hi-1 (shared indexing)."""
    acc1 = np.float32(0.0)
    acc2 = np.float32(0.0)
    for p in range(p_lo, p_hi):
        a = ac + p * da
        b = bc + p * db
        ia = np.uint64(a)
        ib = np.uint64(b)
        fa = np.float32(a - ia)
        fb = np.float32(b - ib)
        base = ia * SA + ib * SB + np.uint64(p)
        v00 = f1[base]
        v10 = f1[base + SA]
        v01 = f1[base + SB]
        v11 = f1[base + SA + SB]
        x0 = v00 + fa * (v10 - v00)
        x1 = v01 + fa * (v11 - v01)
        acc1 += x0 + fb * (x1 - x0)
        v00 = f2[base]
        v10 = f2[base + SA]
        v01 = f2[base + SB]
        v11 = f2[base + SA + SB]
        x0 = v00 + fa * (v10 - v00)
        x1 = v01 + fa * (v11 - v01)
        acc2 += x0 + fb * (x1 - x0)
    return acc1, acc2


@numba.njit(cache=True, inline="always", fastmath=True)
def _line(u, v, G, kinv):
    """Pixel (u, v)'s ray in plane form: sample on plane p at (ac + p*da, bc + p*db)."""
    dx = kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2]
    dy = kinv[1, 1] * v + kinv[1, 2]
    d0 = G[0, 0] * dx + G[0, 1] * dy + G[0, 2]
    d1 = G[1, 0] * dx + G[1, 1] * dy + G[1, 2]
    d2 = G[2, 0] * dx + G[2, 1] * dy + G[2, 2]
    if abs(d2) < 1e-12:
        d2 = 1e-12
    da = d0 / d2
    db = d1 / d2
    return G[0, 3] - G[2, 3] * da, da, G[1, 3] - G[2, 3] * db, db


@numba.njit(cache=True, fastmath=True, nogil=True)
def _tile_bone_runs(occ, G, kinv, u0, u1, v0, v1, runs):
    """Plane intervals [start, end) where some ray of the tile (pixels u0..u1, v0..v1) may
    see bone: the tile's rays cross each plane inside the quadrilateral of its corner
    rays, so a brick range test per block of planes is conservative. Returns the count."""
    na_b, nb_b, nz_b = occ.shape
    lines = np.empty((4, 4))
    for c in range(4):
        uu = u0 if c % 2 == 0 else u1
        vv = v0 if c < 2 else v1
        ac, da, bc, db = _line(float(uu), float(vv), G, kinv)
        lines[c, 0] = ac
        lines[c, 1] = da
        lines[c, 2] = bc
        lines[c, 3] = db
    n = 0
    open_run = False
    for zb in range(nz_b):
        pa = float(zb << BRICK_Z_SHIFT)
        pb = pa + (1 << BRICK_Z_SHIFT) - 1
        amin = 1e30
        amax = -1e30
        bmin = 1e30
        bmax = -1e30
        for c in range(4):
            for pp in (pa, pb):
                a = lines[c, 0] + pp * lines[c, 1]
                b = lines[c, 2] + pp * lines[c, 3]
                amin = min(amin, a)
                amax = max(amax, a)
                bmin = min(bmin, b)
                bmax = max(bmax, b)
        hit = False
        if amax >= 0.0 and bmax >= 0.0:
            ia0 = max(int(amin), 0) // BRICK_AB
            ia1 = min(int(amax) // BRICK_AB, na_b - 1)
            ib0 = max(int(bmin), 0) // BRICK_AB
            ib1 = min(int(bmax) // BRICK_AB, nb_b - 1)
            for ia in range(ia0, ia1 + 1):
                for ib in range(ib0, ib1 + 1):
                    if occ[ia, ib, zb]:
                        hit = True
                        break
                if hit:
                    break
        if hit:
            if open_run:
                runs[n - 1, 1] = (zb + 1) << BRICK_Z_SHIFT
            else:
                runs[n, 0] = zb << BRICK_Z_SHIFT
                runs[n, 1] = (zb + 1) << BRICK_Z_SHIFT
                n += 1
                open_run = True
        else:
            open_run = False
    return n


@numba.njit(parallel=True, fastmath=True, cache=True, nogil=True)
def render_poly_paths(soft, bone, occ, na, nb, P, G, kinv, out):
    """Density line integrals (g/cm²) of the soft-tissue-equivalent and bone layouts into
    ``out`` (2, H, W) float32.

    ``soft``, ``bone``: raveled float32 layouts (g/cm³) of one shape. ``occ``: bool bricks
    (``layout.occupancy_bricks``) outside which ``bone`` is exactly 0: per 8x8 tile, bone
    is gathered only on the runs of planes where the tile's rays pass near bone.
    """
    H, W = out.shape[1], out.shape[2]
    SB = np.uint64(P)
    SA = np.uint64((nb + 2) * P)
    tx_n = (W + TILE - 1) // TILE
    ty_n = (H + TILE - 1) // TILE
    amax = na + 0.5
    bmax = nb + 0.5
    for t in numba.prange(tx_n * ty_n):
        ty = t // tx_n
        tx = t - ty * tx_n
        runs = np.empty((occ.shape[2] + 1, 2), np.int64)
        for sub in range(TILE // SUBTILE * (TILE // SUBTILE)):
            su0 = tx * TILE + (sub % (TILE // SUBTILE)) * SUBTILE
            sv0 = ty * TILE + (sub // (TILE // SUBTILE)) * SUBTILE
            if su0 >= W or sv0 >= H:
                continue
            su1 = min(su0 + SUBTILE, W)
            sv1 = min(sv0 + SUBTILE, H)
            n_runs = _tile_bone_runs(occ, G, kinv, su0, su1 - 1, sv0, sv1 - 1, runs)
            for v in range(sv0, sv1):
                for u in range(su0, su1):
                    _poly_ray(soft, bone, SA, SB, G, kinv, na, nb, P, amax, bmax, runs, n_runs,
                              u, v, out)


@numba.njit(cache=True, inline="always", fastmath=True)
def _poly_ray(soft, bone, SA, SB, G, kinv, na, nb, P, amax, bmax, runs, n_runs, u, v, out):
    """One ray of render_poly_paths: soft everywhere, bone only on the tile's runs."""
    hit, ac, da, bc, db, p0, p1, w0, w1, dt = _ray(u, v, G, kinv, na, nb, P)
    if not hit:
        out[0, v, u] = 0.0
        out[1, v, u] = 0.0
        return
    acc_s = np.float32(0.0)
    acc_b = np.float32(0.0)
    cur = p0 + 1
    for r in range(n_runs):
        lo = max(runs[r, 0], cur)
        hi = min(runs[r, 1], p1)
        if hi > lo:
            acc_s += _field_run(soft, SA, SB, ac, da, bc, db, cur, lo)
            s2, b2 = _pair_run(soft, bone, SA, SB, ac, da, bc, db, lo, hi)
            acc_s += s2
            acc_b += b2
            cur = hi
    acc_s += _field_run(soft, SA, SB, ac, da, bc, db, cur, p1)
    ts = acc_s * dt
    tb = acc_b * dt
    a = _clamp(ac + p0 * da, 0.5, amax)
    b = _clamp(bc + p0 * db, 0.5, bmax)
    ts += w0 * _bilinear_f32(soft, SA, SB, a, b, p0)
    tb += w0 * _bilinear_f32(bone, SA, SB, a, b, p0)
    if p1 > p0:
        a = _clamp(ac + p1 * da, 0.5, amax)
        b = _clamp(bc + p1 * db, 0.5, bmax)
        ts += w1 * _bilinear_f32(soft, SA, SB, a, b, p1)
        tb += w1 * _bilinear_f32(bone, SA, SB, a, b, p1)
    # g/cm³ · mm -> g/cm²
    out[0, v, u] = ts * 0.1
    out[1, v, u] = tb * 0.1


@numba.njit(parallel=True, fastmath=True, cache=True, nogil=True)
def neglog_lookup(paths, table, soft_max, bone_max, out):
    """−ln(I/I0) per pixel by bilinear lookup of ``table`` (n_soft, n_bone) spanning
    [0, soft_max] × [0, bone_max] g/cm² (``physics.PolyModel.table``); ``paths`` (2, H, W)."""
    H, W = out.shape
    ns, nb = table.shape
    ks = (ns - 1) / soft_max
    kb = (nb - 1) / bone_max
    for v in numba.prange(H):
        for u in range(W):
            x = min(max(paths[0, v, u] * ks, 0.0), ns - 1.000001)
            y = min(max(paths[1, v, u] * kb, 0.0), nb - 1.000001)
            i = int(x)
            j = int(y)
            fx = x - i
            fy = y - j
            t0 = table[i, j] + fx * (table[i + 1, j] - table[i, j])
            t1 = table[i, j + 1] + fx * (table[i + 1, j + 1] - table[i, j + 1])
            out[v, u] = t0 + fy * (t1 - t0)


@numba.njit(parallel=True, cache=True, nogil=True)
def count_samples(na, nb, P, G, kinv, H, W):
    """Number of plane samples the kernels take for this view (for samples/s)."""
    rows = np.zeros(H, np.int64)
    for v in numba.prange(H):
        n = 0
        for u in range(W):
            hit, ac, da, bc, db, p0, p1, w0, w1, dt = _ray(u, v, G, kinv, na, nb, P)
            if hit:
                n += p1 - p0 + 1
        rows[v] = n
    return rows.sum()
