"""Volume layouts for the projectors: a copy with the rays' main axis contiguous, box-
resampled along that axis into planes ``step_mm`` apart (Joseph-style sampling).

Why this shape (measured, ``notes/drr-cpu-speed.md``): a ray's samples are fastest to
gather when its main axis is the contiguous one, and bilinear interpolation inside a
plane costs 4 loads against trilinear's 8. Instead of sampling every n-th slice, each
plane holds the *average over its slab* of the volume's linear interpolant along the main
axis, so any step in mm is possible and a ray along the axis integrates the interpolant
exactly; a ray at angle θ to the axis takes a sample every ``step/cos θ`` mm.

Layout coordinates (what the kernels see): ``A = idx[a_axis] + 1``, ``B = idx[b_axis] + 1``
(one replicated voxel of padding each side), ``Z = (idx[main] + 0.5) / delta - 0.5`` with
plane ``p`` covering ``Z`` in ``[p - 0.5, p + 0.5]``. The volume's support is the box of
its voxels, ``idx`` in ``[-0.5, n - 0.5]``, values clamped to the edge voxel beyond the
outermost centres. Mono layouts hold μ (mm⁻¹); poly layouts hold two density fields
(g/cm³): soft tissue (air folded in) and bone, all float32.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

MU_WATER_MONO = 0.0206            # mm^-1, water at ~60 keV (DESIGN.md `--raw`)


@dataclass(frozen=True, eq=False)
class Layout:
    """One resampled, padded copy of a volume for one main axis and one step.

    ``fields``: arrays of shape (na + 2, nb + 2, P), C-contiguous float32: (μ mm⁻¹,) for
    mono; (soft-tissue-equivalent density, bone density) in g/cm³ for poly.
    ``index_to_layout``: 4x4 from volume index (i, j, k, 1) to layout (A, B, Z, 1).
    ``occupancy``: poly only, bricks where the bone field may be non-zero.
    ``field_max``: the largest value of each field.
    """

    kind: str
    main_axis: int
    step_mm: float
    fields: tuple[np.ndarray, ...]
    index_to_layout: np.ndarray
    shape_ab: tuple[int, int]
    n_planes: int
    occupancy: np.ndarray | None
    field_max: tuple[float, ...] = ()

    @property
    def nbytes(self) -> int:
        return int(sum(f.nbytes for f in self.fields))


def main_axis_for(direction_index: np.ndarray, spacing: np.ndarray) -> int:
    """The volume axis a set of rays runs most nearly along.

    ``direction_index``: (N, 3) ray directions in index units per mm. The axis maximising
    the smallest |cos| over the rays (a view's centre and corners) is chosen, so no ray of
    the view runs nearly parallel to the planes.
    """
    d_mm = np.abs(np.atleast_2d(direction_index)) * spacing
    cos = d_mm / np.linalg.norm(d_mm, axis=1, keepdims=True)
    return int(np.argmax(cos.min(axis=0)))


def plane_count(n: int, spacing_mm: float, step_mm: float) -> int:
    """Planes tiling ``n`` voxels of ``spacing_mm`` with a spacing of at most ``step_mm``."""
    return max(1, int(math.ceil(n * spacing_mm / step_mm - 1e-9)))


def _hat_integral(x: np.ndarray) -> np.ndarray:
    """∫_{-inf}^{x} of the unit hat function max(0, 1 - |y|)."""
    x = np.clip(x, -1.0, 1.0)
    return np.where(x < 0, 0.5 * (x + 1.0) ** 2, 1.0 - 0.5 * (1.0 - x) ** 2)


def _ramp_integral(lo, hi, a0, a1, sign):
    """∫ over [lo, hi] ∩ [a0, a1] of sign * (x - pivot), the pivot being the end at 0 weight."""
    a = np.maximum(lo, a0)
    b = np.minimum(hi, a1)
    pivot = a1 if sign < 0 else a0
    val = 0.5 * ((b - pivot) ** 2 - (a - pivot) ** 2) * (1.0 if sign > 0 else -1.0)
    return np.where(b > a, val, 0.0)


def box_weights(n: int, n_planes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab-average weights: plane p = Σ_q w[p, q] · voxel q along the main axis.

    The profile between voxel centres is linear and constant (the edge value) in the outer
    half voxels: voxel q's basis is the hat max(0, 1 - |x - q|) plus, for the two edge
    voxels, the ramp that lifts it to 1 in the outer half voxel. Returns CSR-like
    ``(start (P,), count (P,), weights (P, maxcount))``; each row sums to 1.
    """
    delta = n / n_planes
    lo = (-0.5 + delta * np.arange(n_planes))[:, None]
    hi = lo + delta
    q = np.arange(n)[None, :]
    w = _hat_integral(hi - q) - _hat_integral(lo - q)
    # edge ramps: voxel 0 gains -x on [-0.5, 0]; voxel n-1 gains x-(n-1) on [n-1, n-0.5]
    w[:, :1] += _ramp_integral(lo, hi, -0.5, 0.0, -1)
    w[:, -1:] += _ramp_integral(lo, hi, n - 1.0, n - 0.5, +1)
    w /= delta
    w[np.abs(w) < 1e-12] = 0.0
    nz = w > 0
    start = nz.argmax(axis=1)
    stop = n - nz[:, ::-1].argmax(axis=1)
    count = stop - start
    packed = np.zeros((n_planes, int(count.max())), np.float64)
    for p in range(n_planes):
        packed[p, : count[p]] = w[p, start[p]: stop[p]]
    return start.astype(np.int64), count.astype(np.int64), packed


def index_to_layout(main_axis: int, n: int, n_planes: int) -> np.ndarray:
    """4x4 from volume index coordinates to layout coordinates (A, B, Z)."""
    a_ax, b_ax = [ax for ax in range(3) if ax != main_axis]
    delta = n / n_planes
    m = np.zeros((4, 4))
    m[0, a_ax] = 1.0
    m[0, 3] = 1.0
    m[1, b_ax] = 1.0
    m[1, 3] = 1.0
    m[2, main_axis] = 1.0 / delta
    m[2, 3] = 0.5 / delta - 0.5
    m[3, 3] = 1.0
    return m


# -- builders ------------------------------------------------------------------------

@numba.njit(parallel=True, cache=True, nogil=True)
def _fill_mono(hu, start, count, w, mu_water, out):
    na, nb, nq = hu.shape
    P = out.shape[2]
    for a in numba.prange(na):
        row = np.empty(nq, np.float64)
        for b in range(nb):
            for q in range(nq):
                row[q] = max(0.0, mu_water * (1.0 + hu[a, b, q] / 1000.0))
            for p in range(P):
                s = 0.0
                for c in range(count[p]):
                    s += w[p, c] * row[start[p] + c]
                out[a + 1, b + 1, p] = s
    _pad_edges(out)


@numba.njit(parallel=True, cache=True, nogil=True)
def _pad_edges(out):
    na2, nb2, P = out.shape
    for a in numba.prange(1, na2 - 1):
        for p in range(P):
            out[a, 0, p] = out[a, 1, p]
            out[a, nb2 - 1, p] = out[a, nb2 - 2, p]
    for b in range(nb2):
        for p in range(P):
            out[0, b, p] = out[1, b, p]
            out[na2 - 1, b, p] = out[na2 - 2, b, p]


@numba.njit(cache=True, inline="always")
def _material(h, lab, use_labels, air_below, bone_from):
    if use_labels:
        return lab
    if h < air_below:
        return 0
    if h >= bone_from:
        return 2
    return 1


@numba.njit(parallel=True, cache=True, nogil=True)
def _fill_poly(hu, labels, use_labels, air_below, bone_from, slope, icpt, air_as_soft,
               start, count, w, soft, bone):
    na, nb, nq = hu.shape
    P = soft.shape[2]
    for a in numba.prange(na):
        rs = np.zeros(nq)
        rb = np.zeros(nq)
        for b in range(nb):
            for q in range(nq):
                h = float(hu[a, b, q])
                m = _material(h, labels[a, b, q] if use_labels else 0, use_labels,
                              air_below, bone_from)
                rho = max(0.0, slope[m] * h + icpt[m])
                rs[q] = rho if m == 1 else (air_as_soft * rho if m == 0 else 0.0)
                rb[q] = rho if m == 2 else 0.0
            for p in range(P):
                s = 0.0
                t = 0.0
                for c in range(count[p]):
                    s += w[p, c] * rs[start[p] + c]
                    t += w[p, c] * rb[start[p] + c]
                soft[a + 1, b + 1, p] = s
                bone[a + 1, b + 1, p] = t
    _pad_edges(soft)
    _pad_edges(bone)


@numba.njit(parallel=True, cache=True, nogil=True)
def _occupancy(field, brick_ab, brick_z, occ):
    na, nb, P = field.shape
    for a in numba.prange(na):
        for b in range(nb):
            for p in range(P):
                if field[a, b, p] != 0:
                    # a sample at A in [a-1, a+1) reads voxel a (bilinear), likewise B.
                    # Threads may set the same brick at once: they all write True.
                    for da in range(2):
                        for db in range(2):
                            aa = a - 1 + da
                            bb = b - 1 + db
                            if aa >= 0 and bb >= 0:
                                occ[aa // brick_ab, bb // brick_ab, p // brick_z] = True


def occupancy_bricks(field: np.ndarray) -> np.ndarray:
    """Bool bricks (the kernel's BRICK_AB² in-plane voxels × 2**BRICK_Z_SHIFT planes): True
    where a bilinear sample taken at a position inside the brick can see a non-zero voxel
    of ``field``."""
    from engine.drr.cpu_kernel import BRICK_AB, BRICK_Z_SHIFT

    bz = 1 << BRICK_Z_SHIFT
    na, nb, P = field.shape
    occ = np.zeros((-(-na // BRICK_AB), -(-nb // BRICK_AB), -(-P // bz)), np.bool_)
    _occupancy(field, BRICK_AB, bz, occ)
    return occ


def _moved(arr: np.ndarray, main_axis: int) -> np.ndarray:
    """View with the main axis last and the other two in natural order (no copy)."""
    return np.moveaxis(arr, main_axis, -1)


def build_mono(hu: np.ndarray, spacing: np.ndarray, main_axis: int, step_mm: float) -> Layout:
    """μ layout (float32) for rays mostly along ``main_axis``; ``hu`` indexed [i, j, k]."""
    n = hu.shape[main_axis]
    P = plane_count(n, float(spacing[main_axis]), step_mm)
    start, count, w = box_weights(n, P)
    src = _moved(hu, main_axis)
    out = np.empty((src.shape[0] + 2, src.shape[1] + 2, P), np.float32)
    _fill_mono(src, start, count, w, MU_WATER_MONO, out)
    return Layout("mono", main_axis, step_mm, (out,), index_to_layout(main_axis, n, P),
                  (src.shape[0], src.shape[1]), P, None, (float(out.max()),))


def build_poly(hu: np.ndarray, spacing: np.ndarray, main_axis: int, step_mm: float,
               materials, air_as_soft: float, labels: np.ndarray | None = None) -> Layout:
    """Density layouts (float32 g/cm³) for the polychromatic projector: soft tissue (with
    air folded in as ``air_as_soft`` × its density, see ``physics.PolyModel``)
    and bone, whose occupancy bricks let the kernel skip bone-free stretches of a ray.

    ``materials``: a :class:`engine.drr.physics.MaterialModel` (thresholds, density lines).
    ``labels``: optional label map (0 air, 1 soft tissue, 2 bone) shaped like ``hu``.
    """
    n = hu.shape[main_axis]
    P = plane_count(n, float(spacing[main_axis]), step_mm)
    start, count, w = box_weights(n, P)
    src = _moved(hu, main_axis)
    use_labels = labels is not None
    lab = _moved(labels, main_axis) if use_labels else np.zeros((1, 1, 1), np.uint8)
    slope = np.asarray(materials.density_slope, np.float64)
    icpt = np.asarray(materials.density_intercept, np.float64)
    shape = (src.shape[0] + 2, src.shape[1] + 2, P)
    soft = np.empty(shape, np.float32)
    bone = np.empty(shape, np.float32)
    _fill_poly(src, lab, use_labels, float(materials.air_below_hu),
               float(materials.bone_from_hu), slope, icpt, float(air_as_soft),
               start, count, w, soft, bone)
    return Layout("poly", main_axis, step_mm, (soft, bone), index_to_layout(main_axis, n, P),
                  (src.shape[0], src.shape[1]), P, occupancy_bricks(bone),
                  (float(soft.max()), float(bone.max())))
