"""Synthetic C-arm calibration shots of a tracked 4-sphere phantom, with known truth.

Shots are rendered analytically: each sphere is an attenuating ball (``mu_per_mm``), its
path length per pixel computed exactly through ``K`` and supersampled; the detector sees
``photons`` per pixel behind a uniform base plate, times a brightness gradient (heel effect
and fall-off), with Poisson noise; pixels outside the circular field of view are 0; the PNG
is 8 or 16 bit, "bright" (brighter = less attenuated, raw detector) or "dark" (an
attenuation display: the spheres bright). Poses: the C-arm of ``CArmKinematics`` at a
spread of orbital and angular settings around a phantom lying near the isocentre, moved a
little between shots, as a lab does; the tracked poses ``T_S_Cali`` and ``T_S_C`` carry
tracker noise (3D RMS ``noise_mm``, rotation RMS ``noise_deg``). Used by tests, the bench
and (later) the demo. Deterministic for a seed; any thread.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from engine.geometry import RigidTransform, intrinsics, perturbed, rotation_about

# An asymmetric, non-coplanar 4-sphere phantom (Cali frame, mm): pairwise distances 46-92 mm
# (all different), spheres 11.5 mm like passive tracker spheres with an X-ray-visible core.
CALI_SPHERES_MM = ((0.0, 0.0, 0.0), (62.0, 8.0, 0.0), (18.0, 55.0, 12.0), (-22.0, 38.0, -30.0))
CALI_SPHERE_DIAMETER_MM = 11.5
# The demo's T_C_Source: the source 900 mm below the gantry marker, 120 mm off its axis.
DEMO_T_C_SOURCE = ((1.0, 0.0, 0.0, 120.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, -900.0), (0, 0, 0, 1.0))


@dataclass(frozen=True)
class ShotStyle:
    """How a synthetic shot looks: detector dose, plate, gradient, FOV, bit depth, polarity."""

    photons: float = 20000.0          # per pixel, unattenuated (0: no noise)
    mu_per_mm: float = 0.02           # sphere material (plastic-like at ~60 keV)
    plate_mu_mm: float = 0.3          # mu * thickness of a uniform base plate
    gradient: float = 0.25            # peak-to-peak relative brightness change across the image
    fov_fraction: float = 0.97        # FOV circle diameter / image width (0: no FOV mask)
    bits: int = 16
    polarity: str = "bright"          # "bright": raw detector; "dark": attenuation display
    supersample: int = 3


@dataclass(frozen=True)
class SyntheticCalibration:
    """Shots (name, image, tracked T_S_Cali, tracked T_S_C), the truth and the phantom."""

    shots: list
    T_C_Source: RigidTransform
    K: np.ndarray
    spheres_mm: np.ndarray
    sphere_diameter_mm: float
    image_px: int
    true_poses: list = field(default_factory=list)   # (T_S_Cali, T_S_C) without noise

    def phantom_json(self) -> dict:
        return {"K": np.asarray(self.K).tolist(), "spheres_mm": np.asarray(self.spheres_mm).tolist(),
                "sphere_diameter_mm": self.sphere_diameter_mm}


def path_lengths(K, width: int, height: int, centres_src, radius_mm: float,
                 supersample: int = 3) -> np.ndarray:
    """(H, W) summed path length (mm) through balls at ``centres_src`` (Source frame, mm),
    averaged over ``supersample``^2 sub-pixel rays (exact chords, no sampling along rays)."""
    K = np.asarray(K, dtype=np.float64)
    Kinv = np.linalg.inv(K)
    out = np.zeros((height, width), np.float64)
    s = int(supersample)
    offs = (np.arange(s) + 0.5) / s - 0.5
    for c in np.atleast_2d(centres_src):
        if c[2] <= radius_mm:
            continue
        uv = K @ (c / c[2])
        r_px = K[0, 0] * radius_mm / np.sqrt(c[2] ** 2 - radius_mm ** 2) + 2
        u0, u1 = max(0, int(uv[0] - r_px)), min(width, int(uv[0] + r_px) + 2)
        v0, v1 = max(0, int(uv[1] - r_px)), min(height, int(uv[1] + r_px) + 2)
        if u0 >= u1 or v0 >= v1:
            continue
        uu = (np.arange(u0, u1)[None, :, None, None] + offs[None, None, None, :])
        vv = (np.arange(v0, v1)[:, None, None, None] + offs[None, None, :, None])
        uu, vv = np.broadcast_arrays(uu, vv)
        d = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ Kinv.T
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        b = d @ c
        disc = b * b - (c @ c - radius_mm ** 2)
        chord = np.where((disc > 0) & (b > 0), 2.0 * np.sqrt(np.maximum(disc, 0.0)), 0.0)
        out[v0:v1, u0:u1] += chord.mean(axis=(2, 3))
    return out


def render_shot(K, width: int, height: int, T_Source_Cali: RigidTransform, spheres_mm,
                diameter_mm: float, style: ShotStyle, rng: np.random.Generator) -> np.ndarray:
    """One calibration X-ray (uint8 or uint16, detector frame) of the spheres."""
    centres = T_Source_Cali @ np.asarray(spheres_mm, dtype=np.float64)
    L = path_lengths(K, width, height, centres, diameter_mm / 2.0, style.supersample)
    v, u = np.mgrid[:height, :width].astype(np.float64)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    rho2 = ((u - cx) ** 2 + (v - cy) ** 2) / (0.5 * width) ** 2
    gain = (1.0 + style.gradient * (0.8 * (u - cx) / width + 0.6 * (v - cy) / height)) * (1.0 - 0.1 * rho2)
    expected = gain * np.exp(-style.plate_mu_mm - style.mu_per_mm * L)
    if style.photons > 0:
        counts = rng.poisson(np.maximum(expected * style.photons, 0.0)) / style.photons
    else:
        counts = expected
    top = (1 << style.bits) - 1
    if style.polarity == "bright":
        img = counts / (1.25 * np.exp(-style.plate_mu_mm)) * top
    elif style.polarity == "dark":
        att = -np.log(np.maximum(counts, 1e-6))        # plate ~0.3, spheres up to ~0.55
        img = (0.15 + att) / 1.2 * top
    else:
        raise ValueError(f"polarity must be 'bright' or 'dark', not {style.polarity!r}")
    img = np.clip(np.rint(img), 1, top)
    if style.fov_fraction > 0:
        r = style.fov_fraction * width / 2.0
        img[(u - cx) ** 2 + (v - cy) ** 2 > r * r] = 0
    return img.astype(np.uint8 if style.bits == 8 else np.uint16)


def calibration_poses(n: int = 9, seed: int = 0, source_to_isocenter_mm: float = 600.0,
                      T_C_Source: RigidTransform | None = None, valid=None):
    """True (T_S_Cali, T_S_C, T_S_Source) for ``n`` shots: orbital -35..35 and angular
    -25..25 degrees spread over the shots (a 3x3 grid for 9), the phantom near the
    isocentre at room (0, 0, 1000) mm, shifted <= 15 mm and turned <= 12 degrees per shot.
    ``valid(T_Source_Cali) -> bool`` redraws the phantom's placement until it holds (as an
    operator re-places a phantom whose spheres overlap or leave the image)."""
    from engine.tracking.carm_kinematics import CArmJoints, CArmKinematics

    rng = np.random.default_rng([seed, 0xCA11])
    kin = CArmKinematics(source_to_isocenter_mm=source_to_isocenter_mm)
    T_C_Source = T_C_Source or RigidTransform(np.array(DEMO_T_C_SOURCE))
    side = int(np.ceil(np.sqrt(n)))
    grid = [(o, a) for o in np.linspace(-35, 35, side) for a in np.linspace(-25, 25, side)]
    order = rng.permutation(len(grid))[:n]
    base = RigidTransform.from_rt(np.eye(3), [-15.0, -25.0, 1000.0])  # sphere centroid near iso
    out = []
    for k in order:
        o, a = grid[k]
        j = CArmJoints(orbital=float(o + rng.uniform(-3, 3)), angular=float(a + rng.uniform(-3, 3)))
        T_S_Source = kin.source_pose(j)
        for _ in range(100):
            turn = rotation_about(rng.standard_normal(3), float(rng.uniform(0, 12)))
            T_S_Cali = RigidTransform.from_rt(turn, base.t + rng.uniform(-15, 15, 3))
            if valid is None or valid(T_S_Source.inverse() @ T_S_Cali):
                break
        out.append((T_S_Cali, T_S_Source @ T_C_Source.inverse(), T_S_Source))
    return out


def make_calibration(n_shots: int = 9, *, image_px: int = 384, seed: int = 0,
                     noise_mm: float = 0.0, noise_deg: float = 0.0, style: ShotStyle = ShotStyle(),
                     T_C_Source: RigidTransform | None = None, sdd_mm: float = 1020.0,
                     detector_mm: float = 297.98, source_to_isocenter_mm: float = 600.0,
                     spheres_mm=CALI_SPHERES_MM, diameter_mm: float = CALI_SPHERE_DIAMETER_MM,
                     poses=None) -> SyntheticCalibration:
    """A calibration data set: ``n_shots`` images of ``image_px``^2 over the whole detector
    (``K`` from SDD and detector size, as ``CArmModel.K``), tracked poses with noise."""
    T_C_Source = T_C_Source or RigidTransform(np.array(DEMO_T_C_SOURCE))
    f = sdd_mm / (detector_mm / image_px)
    K = intrinsics(f, (image_px - 1) / 2.0, (image_px - 1) / 2.0)
    rng = np.random.default_rng([seed, 0x5407])
    r_fov = style.fov_fraction * image_px / 2.0 if style.fov_fraction > 0 else image_px / 2.0

    def valid(T_Source_Cali) -> bool:      # every shadow well inside the FOV, none touching
        c = T_Source_Cali @ np.asarray(spheres_mm, dtype=np.float64)
        uv = (c @ K.T)[:, :2] / c[:, 2:3]
        r_px = f * diameter_mm / 2.0 / c[:, 2]
        d = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(c)) * 1e9
        return bool(np.all(np.hypot(*(uv - K[:2, 2]).T) + r_px < 0.9 * r_fov)
                    and d.min() > 3.0 * r_px.max())
    poses = poses or calibration_poses(n_shots, seed, source_to_isocenter_mm, T_C_Source, valid)
    shots, truth = [], []
    for i, (T_S_Cali, T_S_C, T_S_Source) in enumerate(poses, start=1):
        img = render_shot(K, image_px, image_px, T_S_Source.inverse() @ T_S_Cali, spheres_mm,
                          diameter_mm, style, rng)
        tracked_cali = perturbed(T_S_Cali, rng.standard_normal(6), noise_mm, noise_deg)
        tracked_c = perturbed(T_S_C, rng.standard_normal(6), noise_mm, noise_deg)
        shots.append((f"{i:02d}", img, tracked_cali, tracked_c))
        truth.append((T_S_Cali, T_S_C))
    return SyntheticCalibration(shots, T_C_Source, K, np.asarray(spheres_mm, float), diameter_mm,
                                image_px, truth)


def with_style(cal: SyntheticCalibration, style: ShotStyle, seed: int = 0, **kw) -> SyntheticCalibration:
    """The same poses rendered again in another style (bit depth, polarity, noise)."""
    poses = [(a, b, b @ cal.T_C_Source) for a, b in cal.true_poses]
    return make_calibration(len(poses), style=style, seed=seed, poses=poses, T_C_Source=cal.T_C_Source,
                            image_px=cal.image_px, **kw)


def write_shots_dir(folder, cal: SyntheticCalibration) -> Path:
    """Write ``NN.png`` + ``NN.json`` per shot and ``phantom.json`` (the calibrate-carm input)."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, img, T_S_Cali, T_S_C in cal.shots:
        if not cv2.imwrite(str(folder / f"{name}.png"), img):
            raise OSError(f"cannot write {folder / f'{name}.png'}")
        (folder / f"{name}.json").write_text(json.dumps({"T_S_Cali": T_S_Cali.to_list(),
                                                         "T_S_C": T_S_C.to_list()}))
    (folder / "phantom.json").write_text(json.dumps(cal.phantom_json(), indent=1))
    return folder


__all__ = ["CALI_SPHERES_MM", "CALI_SPHERE_DIAMETER_MM", "ShotStyle", "SyntheticCalibration",
           "calibration_poses", "make_calibration", "path_lengths", "render_shot",
           "with_style", "write_shots_dir"]
