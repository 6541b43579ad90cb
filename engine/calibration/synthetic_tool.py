"""Synthetic tracked cannula poses with known truth: pivoting in a divot, spinning about the
shaft, touching a check divot. Tracker noise as :func:`engine.geometry.perturbed` models it
(3D RMS ``noise_mm``, RMS angle ``noise_deg``). For tests and the bench; any thread.
"""

from __future__ import annotations

import numpy as np

from engine.geometry import RigidTransform, perturbed, rotation_about

# A cannula marker ~250 mm behind the tip, its origin 30 mm off the shaft (as in the demo's
# StraightTrack-like tool): tip and axis in the tool frame T.
TIP_MM = (30.0, 5.0, 250.0)
N_TOOL = (0.0, 0.0, 1.0)


def _frame_with_shaft(direction_S, spin_deg: float) -> np.ndarray:
    """Rotation taking the tool's z (shaft) to ``direction_S``, turned ``spin_deg`` about it."""
    d = np.asarray(direction_S, dtype=np.float64)
    d /= np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s = np.linalg.norm(axis)
    R = np.eye(3) if s < 1e-12 else rotation_about(axis, float(np.degrees(np.arctan2(s, z @ d))))
    return R @ rotation_about(z, spin_deg)


def pivot_poses(n: int = 100, *, tip_mm=TIP_MM, pivot_S=(100.0, -50.0, 900.0), cone_deg: float = 30.0,
                noise_mm: float = 0.0, noise_deg: float = 0.0, seed: int = 0,
                spin_range_deg: float = 60.0, n_tool=N_TOOL) -> list[RigidTransform]:
    """Poses ``T_S_T`` with the tip at ``pivot_S``: the shaft within ``cone_deg`` of straight
    down (tracker -z), turned up to ``spin_range_deg`` about itself, as a hand does."""
    rng = np.random.default_rng([seed, 0x9170])
    tip = np.asarray(tip_mm, float)
    align = _frame_with_shaft(n_tool, 0.0).T          # tool's n_tool -> its z
    out = []
    down = _frame_with_shaft((0.0, 0.0, -1.0), 0.0)
    for _ in range(n):
        tilt = cone_deg * np.sqrt(rng.uniform())
        az = rng.uniform(0, 2 * np.pi)
        R = rotation_about([np.cos(az), np.sin(az), 0.0], tilt) @ down \
            @ rotation_about([0.0, 0.0, 1.0], rng.uniform(-0.5, 0.5) * spin_range_deg) @ align
        T = RigidTransform.from_rt(R, np.asarray(pivot_S, float) - R @ tip)
        out.append(perturbed(T, rng.standard_normal(6), noise_mm, noise_deg))
    return out


def spin_poses(n: int = 60, *, tip_mm=TIP_MM, n_tool=N_TOOL, pivot_S=(100.0, -50.0, 900.0),
               shaft_S=(0.2, 0.1, -1.0), spin_deg: float = 180.0, noise_mm: float = 0.0,
               noise_deg: float = 0.0, seed: int = 0) -> list[RigidTransform]:
    """Poses turning ``spin_deg`` about the shaft (tool axis ``n_tool`` held along ``shaft_S``)
    with the tip at ``pivot_S``."""
    rng = np.random.default_rng([seed, 0x5919])
    tip = np.asarray(tip_mm, float)
    align = _frame_with_shaft(n_tool, 0.0).T
    out = []
    for a in np.linspace(-spin_deg / 2, spin_deg / 2, n):
        R = _frame_with_shaft(shaft_S, a) @ align
        T = RigidTransform.from_rt(R, np.asarray(pivot_S, float) - R @ tip)
        out.append(perturbed(T, rng.standard_normal(6), noise_mm, noise_deg))
    return out
