"""Instruments in a simulated X-ray: what is in the beam besides the patient, DeepDRR-style.

The simulated C-arm's shots show the cannula (3D-printed PLA), the K-wire / drill bit
(steel, Ø 2.8 mm, taken as iron) and the drilled channel (tissue removed) at their *true*
poses, so a verification shot can disagree with the overlay as it can in the OR. Each is an
analytic finite cylinder (hollow for the cannula) in the CT frame (LPS mm): per detector
ray the chord length through it is exact (:func:`chord_mm`). The C-arm calibration
phantom's spheres are analytic balls (:class:`Ball`; chords averaged over sub-pixel rays by
``engine.calibration.synthetic.path_lengths``, the calibration tests' own renderer). A scene
without the patient (``patient`` False: the table cleared for a calibration) is the
instruments in air. The patient's own soft-tissue
and bone masses per ray come from the polychromatic projector (``DrrImage.paths_g_cm2``);
a channel removes the tissue along its chord (sampled from the CT at the chord's points);
then, only on the rays an instrument touches, −ln(I/I0) is summed exactly over the
spectrum with every material's μ/ρ (``engine.drr.physics``) — elsewhere the projector's
own value stands. Pure numpy; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from engine.drr.physics import mass_attenuation
from engine.geometry import RigidTransform

STEEL_DENSITY = 7.9          # g/cm³ (stainless steel; its attenuation taken as iron's)
PLA_DENSITY = 1.24           # g/cm³ (polylactic acid, 3D printed)
WIRE_DIAMETER_MM = 2.8
MATERIAL_TABLE = {"steel": "iron", "pla": "pla", "aluminium": "aluminium"}
BALL_SUPERSAMPLE = 3


@dataclass(frozen=True)
class Rod:
    """A cylinder from ``p0`` to ``p1`` (CT mm) of outer radius ``r_out`` (hollow inside
    ``r_in``) made of ``material`` ("steel" | "pla") at ``density`` g/cm³."""

    p0: tuple
    p1: tuple
    r_out: float
    material: str
    density: float
    r_in: float = 0.0


@dataclass(frozen=True)
class Channel:
    """A drilled channel: tissue removed inside a cylinder from ``p0`` to ``p1`` (CT mm)."""

    p0: tuple
    p1: tuple
    radius: float


@dataclass(frozen=True)
class Ball:
    """A solid sphere at ``centre`` (CT mm) of ``radius`` mm, ``material`` at ``density`` g/cm³."""

    centre: tuple
    radius: float
    material: str
    density: float


@dataclass(frozen=True)
class InstrumentScene:
    """Everything in the beam besides the CT: rods, channels and balls (CT frame); ``patient``
    False when the patient is not in the beam (only the instruments are then imaged)."""

    rods: tuple = ()
    channels: tuple = ()
    balls: tuple = ()
    patient: bool = True

    @property
    def empty(self) -> bool:
        return not self.rods and not self.channels and not self.balls


def tool_rods(tip, axis, wire_back_mm: float = 220.0, cannula_gap_mm: float = 12.0,
              cannula_len_mm: float = 150.0, cannula_r_out: float = 4.0, cannula_r_in: float = 1.6) -> tuple:
    """The cannulated guide with its K-wire, tip at ``tip`` pointing along ``axis`` (unit,
    the drilling direction): the wire runs back from the tip through the cannula; the PLA
    cannula starts ``cannula_gap_mm`` behind the tip (the wire protrudes)."""
    tip, a = np.asarray(tip, float), np.asarray(axis, float) / np.linalg.norm(axis)
    wire = Rod(tuple(tip), tuple(tip - wire_back_mm * a), WIRE_DIAMETER_MM / 2, "steel", STEEL_DENSITY)
    c0 = tip - cannula_gap_mm * a
    cannula = Rod(tuple(c0), tuple(c0 - cannula_len_mm * a), cannula_r_out, "pla", PLA_DENSITY, cannula_r_in)
    return (wire, cannula)


def chord_mm(origin, dirs, p0, p1, radius: float) -> np.ndarray:
    """Length (mm) of each ray ``origin + t·dir`` (dirs (N, 3) unit, t > 0) inside the finite
    solid cylinder from ``p0`` to ``p1`` of ``radius``: the exact chord."""
    o, d = np.asarray(origin, float), np.asarray(dirs, float)
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = float(np.linalg.norm(p1 - p0))
    if L == 0 or radius <= 0:
        return np.zeros(len(d))
    a = (p1 - p0) / L
    w = o - p0
    da = d @ a
    wa = float(w @ a)
    dp = d - np.outer(da, a)                       # ray direction across the axis
    wp = w - wa * a
    A = np.einsum("ij,ij->i", dp, dp)
    B = 2.0 * dp @ wp
    C = float(wp @ wp) - radius * radius
    disc = B * B - 4 * A * C
    hit = disc > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.where(hit, disc, 0.0))
        t1 = np.where(A > 1e-12, (-B - sq) / (2 * A), -np.inf)
        t2 = np.where(A > 1e-12, (-B + sq) / (2 * A), np.inf)
        # a ray parallel to the axis is inside for all t when C < 0
        par = A <= 1e-12
        t1 = np.where(par & (C < 0), -np.inf, t1)
        t2 = np.where(par & (C < 0), np.inf, t2)
        hit = hit | (par & (C < 0))
        # the caps: 0 <= wa + t·da <= L (a ray across the axis is within them or never)
        moving = np.abs(da) > 1e-12
        s0, s1 = (0.0 - wa) / np.where(moving, da, 1.0), (L - wa) / np.where(moving, da, 1.0)
        inside = 0.0 <= wa <= L
        smin = np.where(moving, np.minimum(s0, s1), -np.inf if inside else np.inf)
        smax = np.where(moving, np.maximum(s0, s1), np.inf if inside else -np.inf)
    lo = np.maximum(np.maximum(t1, smin), 0.0)
    hi = np.minimum(t2, smax)
    return np.where(hit, np.clip(hi - lo, 0.0, None), 0.0)


def rod_chord_mm(origin, dirs, rod: Rod) -> np.ndarray:
    c = chord_mm(origin, dirs, rod.p0, rod.p1, rod.r_out)
    if rod.r_in > 0:
        c = c - chord_mm(origin, dirs, rod.p0, rod.p1, rod.r_in)
    return np.clip(c, 0.0, None)


def ray_directions(T_pre_source: RigidTransform, K, width: int, height: int) -> np.ndarray:
    """(H·W, 3) unit directions (CT frame) of the rays through the pixel centres."""
    v, u = np.mgrid[:height, :width]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1).astype(np.float64)
    d = pix @ np.linalg.inv(np.asarray(K, float)).T @ T_pre_source.R.T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _tissue_density(volume, materials, air_as_soft: float, points) -> np.ndarray:
    """(N, 2) soft-tissue-equivalent and bone density (g/cm³) at CT points (LPS mm)."""
    from scipy.ndimage import map_coordinates

    ijk = (np.column_stack([points, np.ones(len(points))]) @ np.linalg.inv(volume.affine).T)[:, :3]
    hu = map_coordinates(np.asarray(volume.hu, np.float32), ijk.T, order=1, mode="nearest")
    dens = materials.densities(hu)              # (3, N): air, soft, bone (g/cm³)
    return np.column_stack([dens[0] * air_as_soft + dens[1], dens[2]])   # air folded into soft, as the projector does


def add_instruments(raw: np.ndarray, paths_g_cm2: np.ndarray, T_pre_source: RigidTransform, K,
                    scene: InstrumentScene, poly, volume=None, materials=None, samples: int = 5) -> np.ndarray:
    """``raw`` (H, W) −ln(I/I0) of the patient with the scene's instruments added: exact
    polychromatic sums on the rays they touch. ``paths_g_cm2`` (2, H, W) the projector's
    soft/bone masses; ``poly`` its PolyModel; ``volume``/``materials`` for channels."""
    if scene.empty:
        return raw
    H, W = raw.shape
    o = T_pre_source.t
    d = ray_directions(T_pre_source, K, W, H)
    soft = paths_g_cm2[0].reshape(-1).astype(np.float64).copy()
    bone = paths_g_cm2[1].reshape(-1).astype(np.float64).copy()
    extra = {m: np.zeros(H * W) for m in MATERIAL_TABLE}
    touched = np.zeros(H * W, bool)
    for ch in scene.channels:
        c = chord_mm(o, d, ch.p0, ch.p1, ch.radius)
        idx = np.nonzero(c > 0)[0]
        if idx.size and volume is not None:
            # where the ray crosses the channel: sample the tissue along the chord and remove it
            pts = _chord_points(o, d[idx], ch.p0, ch.p1, ch.radius, samples)
            rho = _tissue_density(volume, materials, poly.air_as_soft, pts.reshape(-1, 3))
            per_cm = rho.reshape(idx.size, samples, 2).mean(1)
            soft[idx] = np.maximum(0.0, soft[idx] - per_cm[:, 0] * c[idx] / 10.0)
            bone[idx] = np.maximum(0.0, bone[idx] - per_cm[:, 1] * c[idx] / 10.0)
            touched[idx] = True
    for rod in scene.rods:
        c = rod_chord_mm(o, d, rod)
        extra[rod.material] += c / 10.0 * rod.density
        touched |= c > 0
    for ball in scene.balls:
        c = ball_chord_mm(T_pre_source, K, W, H, ball).reshape(-1)
        extra[ball.material] += c / 10.0 * ball.density
        touched |= c > 0
    idx = np.nonzero(touched)[0]
    if idx.size == 0:
        return raw
    e = poly.spectrum.energies_kev
    mu = {"soft": poly.mu_rho[1], "bone": poly.mu_rho[2],
          **{m: mass_attenuation(t, e) for m, t in MATERIAL_TABLE.items()}}
    att = (np.outer(soft[idx], mu["soft"]) + np.outer(bone[idx], mu["bone"])
           + sum(np.outer(extra[m][idx], mu[m]) for m in MATERIAL_TABLE))
    intensity = np.exp(-att) @ poly.weights / poly.weights.sum()
    out = raw.reshape(-1).copy()
    out[idx] = -np.log(np.maximum(intensity, 1e-300))
    return out.reshape(H, W).astype(raw.dtype)


def ball_chord_mm(T_pre_source: RigidTransform, K, width: int, height: int, ball: Ball) -> np.ndarray:
    """(H, W) mean chord (mm) of each pixel's sub-pixel rays through ``ball``: exact per ray."""
    from engine.calibration.synthetic import path_lengths

    c_src = T_pre_source.inverse() @ np.asarray(ball.centre, dtype=np.float64)
    return path_lengths(K, width, height, c_src[None], float(ball.radius), BALL_SUPERSAMPLE)


def _chord_points(o, dirs, p0, p1, radius, n) -> np.ndarray:
    """(M, n, 3) points spread along each ray's chord through the cylinder."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = np.linalg.norm(p1 - p0)
    a = (p1 - p0) / L
    # the ray's closest approach to the axis, then ± half the chord around it
    w = o - p0
    da = dirs @ a
    dp = dirs - np.outer(da, a)
    wp = w - (w @ a) * a
    A = np.maximum(np.einsum("ij,ij->i", dp, dp), 1e-12)
    t_mid = -(dp @ wp) / A
    dist2 = float(wp @ wp) - (dp @ wp) ** 2 / A            # squared closest distance to the axis
    half = np.sqrt(np.maximum(radius ** 2 - dist2, 0.0) / A)
    f = np.linspace(-0.8, 0.8, n)
    t = t_mid[:, None] + half[:, None] * f[None]
    return o + t[..., None] * dirs[:, None, :]


def scene_in_ct(rods: Sequence[Rod], channels: Sequence[Channel]) -> InstrumentScene:
    return InstrumentScene(tuple(rods), tuple(channels))
