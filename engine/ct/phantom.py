"""The built-in pelvis phantom: a procedurally generated CT (LPS mm) with S2AI ground truth.

``build_phantom`` makes the CT (HU int16, axis-aligned: i -> +x patient left, j -> +y
posterior, k -> +z superior; x symmetric about 0) and the plans of ``CT.plans.json``
(DESIGN.md); the CT carries the patient reference frame (its four 11.5 mm spheres on a
star on a pin over the left iliac wing, ``engine.calibration.marker_ct``) at
``REFERENCE_FRAME_POSE`` (``T_Pre_P``), as the paper's CT was taken with the patient marker
attached, so ``register-markers`` finds ``T_P_Pre``; ``write_phantom`` writes them with 3D Slicer line markups;
``load_or_build_phantom`` keeps a built copy in a cache folder. Landmarks and view axes
are for tests and the autopilot (which aims the AP, inlet and teardrop views).
Deterministic: the same voxel size gives bit-identical volumes. Any thread may call
these. Building takes ~3-5 s at 1 mm (401 x 296 x 261, 62 MB int16; ~0.5 GB peak while
building) and ~0.3 s at 2 mm, plus ~1 s once per process for the plans. The frame breaks the
mirror symmetry only inside ``frame_box()``.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from engine.calibration.marker_ct import PATIENT_MARKER, add_reference_frame
from engine.ct import phantom_frame as pf
from engine.ct.phantom_build import assemble
from engine.ct.phantom_plans import ground_truth_plans, trajectory_angles
from engine.ct.volume import Volume
from engine.geometry import RigidTransform
from engine.markups import line_markup, write_json, write_json_atomic

__all__ = ["PHANTOM_LANDMARKS", "PHANTOM_VERSION", "REFERENCE_FRAME_POSE", "build_count", "build_phantom",
           "frame_box",
           "corridor_direction", "load_or_build_phantom", "s2ai_entry_seed", "trajectory_angles",
           "view_direction", "view_target", "write_phantom", "phantom_paths", "ground_truth_plans"]

log = logging.getLogger(__name__)

# Bump whenever the geometry or HU change: cached copies with another version are rebuilt.
PHANTOM_VERSION = "pelvis-2"        # 2: the patient reference frame in the CT
VOXEL_MM_RANGE = (0.5, 4.0)


def _both(name: str, p) -> dict[str, np.ndarray]:
    return {f"{name}_left": np.asarray(p, float), f"{name}_right": pf.mirror(p)}


# Where the phantom's anatomy was built (LPS mm); surface points unless named centre.
PHANTOM_LANDMARKS: dict[str, np.ndarray] = {
    **_both("asis", pf.MEAN_ASIS),
    **_both("aiis", pf.MEAN_AIIS),
    **_both("sciatic_notch", pf.FRAME.to_lps((66.0, -pf.CORRIDOR_RADIUS, 0.0))),
    **_both("ischial_spine", pf.MEAN_ISCHIAL_SPINE),
    **_both("ischial_tuberosity", pf.MEAN_ISCHIAL_TUB),
    **_both("psis", pf.FRAME.to_lps((-3.0, 13.0, 18.0))),
    **_both("hip_centre", pf.HIP_CENTRE),
    "pubic_symphysis": np.array([0.0, *pf.MEAN_SYMPHYSIS_SUP[1:]]),
    "s1_endplate_centre": np.array([0.0, -5.5, 47.5]),
    "s1_promontory": np.array([0.0, -21.0, 38.0]),
    "s1_centre": np.array([0.0, -2.0, 40.0]),
    "s2_centre": np.array([0.0, 21.25, 28.75]),
}
for _p in PHANTOM_LANDMARKS.values():
    _p.setflags(write=False)

# Inlet tilt that lines up the anterior cortices of S1 and S2 (the phantom's anterior
# sacral surface from the promontory to S2 descends this much posteriorly; DESIGN ~25).
INLET_TILT_DEG = float(np.degrees(np.arctan2(38.0 - 21.0, 20.0 + 21.0)))

# The patient reference frame (marker_ct.PATIENT_MARKER) as the CT shows it (T_Pre_P): the
# star 135 mm posterior (toward the tracker), facing posterior, over the left iliac wing,
# spheres at LPS (58, 135, 46), (99, 135, 17), (146, 135, 46), (98.5, 135, 90). Placed by
# projecting it into the autopilot's views: every part of it stays >= 0.68 of the field-of-
# view radius from the image centre in the AP and inlet views and >= 0.42 in both teardrop
# views (marker_ct.default_frame_pose, 37 mm more medial, comes within 0.13 of the right
# teardrop's centre: over the teardrop). Its titanium pin stops in the soft tissue 11 mm
# above the wing (bone at y = -11 under the hub) so that in a bone mask (HU >= 150) the frame
# is an object of its own, not part of the pelvis (a pin drilled in would join them).
REFERENCE_FRAME_POSE = RigidTransform.from_rt(
    np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), [58.0, 135.0, 46.0])
FRAME_PIN_LENGTH_MM = 135.0

_builds = 0


def build_count() -> int:
    """How many times this process has voxelised the phantom (for cache tests)."""
    return _builds


def _check_voxel(voxel_mm: float) -> float:
    v = float(voxel_mm)
    if not (VOXEL_MM_RANGE[0] <= v <= VOXEL_MM_RANGE[1]):
        raise ValueError(f"voxel_mm must be within {VOXEL_MM_RANGE} mm, not {voxel_mm}")
    return v


def build_phantom(voxel_mm: float = 1.0) -> tuple[Volume, dict]:
    """The phantom CT at ``voxel_mm`` isotropic spacing and its ground-truth S2AI plans."""
    global _builds
    v = _check_voxel(voxel_mm)
    hu, affine = assemble(v)
    _builds += 1
    vol = add_reference_frame(Volume(hu, affine), REFERENCE_FRAME_POSE, pin_length_mm=FRAME_PIN_LENGTH_MM)
    return Volume(vol.hu, affine, _meta(v)), ground_truth_plans()


def _meta(voxel_mm: float, **extra) -> dict:
    return {"format": "phantom", "phantom_version": PHANTOM_VERSION, "voxel_mm": voxel_mm,
            "reference_frame": {"T_Pre_P": REFERENCE_FRAME_POSE.to_list(), "marker": PATIENT_MARKER}, **extra}


def frame_box(margin_mm: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """LPS box (lo, hi) holding the reference frame (spheres, posts, pin) with ``margin_mm``."""
    sph = REFERENCE_FRAME_POSE @ np.asarray(PATIENT_MARKER["spheres_mm"], float)
    hub = sph.mean(axis=0)
    tip = hub - FRAME_PIN_LENGTH_MM * REFERENCE_FRAME_POSE.apply_vector([1.0, 0.0, 0.0])
    pts = np.vstack([sph, tip])
    r = PATIENT_MARKER["sphere_diameter_mm"] / 2.0 + margin_mm
    return pts.min(axis=0) - r, pts.max(axis=0) + r


def _stem(path: Path) -> Path:
    name = path.name
    for ext in (".nii.gz", ".nii"):
        if name.lower().endswith(ext):
            return path.with_name(name[: -len(ext)])
    raise ValueError(f"phantom CT path must end in .nii or .nii.gz, not {path.name}")


def phantom_paths(out_path) -> dict[str, Path]:
    """Where ``write_phantom`` writes: ``{"ct", "plans", "left", "right", "marker"}`` -> paths
    (``marker``: the reference frame's MARKER.json, for ``register-markers``)."""
    out = Path(out_path)
    stem = _stem(out)
    return {"ct": out, "plans": Path(f"{stem}.plans.json"),
            "left": Path(f"{stem}.left.mrk.json"), "right": Path(f"{stem}.right.mrk.json"),
            "marker": Path(f"{stem}.marker.json")}


def write_phantom(out_path, voxel_mm: float = 1.0) -> dict[str, Path]:
    """Write the CT (NIfTI), ``<stem>.plans.json``, ``<stem>.{left,right}.mrk.json`` and the
    reference frame's ``<stem>.marker.json`` (``register-markers --marker``).

    All five or none: each is written to a temporary beside it and renamed only when all
    are written. Returns ``phantom_paths(out_path)``. Parent folders are created.
    """
    from engine.ct.io import save_nifti
    from engine.staged_files import StagedFiles

    paths = phantom_paths(out_path)
    paths["ct"].parent.mkdir(parents=True, exist_ok=True)
    vol, plans = build_phantom(voxel_mm)
    with StagedFiles(mode=None) as staged:
        save_nifti(vol, staged.temp(paths["ct"]))
        write_json(staged.temp(paths["plans"]), plans)
        for side in ("left", "right"):
            mrk = line_markup(f"S2AI {side}", plans[side]["entry"], plans[side]["target"])
            write_json(staged.temp(paths[side]), mrk)
        write_json(staged.temp(paths["marker"]), PATIENT_MARKER)
        staged.commit()
    return paths


def _cache_file(cache_dir: Path, voxel_mm: float) -> Path:
    return cache_dir / f"phantom-{PHANTOM_VERSION}-{voxel_mm:g}mm.npz"


def load_or_build_phantom(cache_dir, voxel_mm: float = 1.0) -> tuple[Volume, dict]:
    """The phantom from ``cache_dir`` if a copy of this version and voxel size is there,
    else built and stored (temporary file + rename, so a crash leaves no partial file)."""
    v = _check_voxel(voxel_mm)
    cache_dir = Path(cache_dir)
    path = _cache_file(cache_dir, v)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["version"]) == PHANTOM_VERSION:
                    return (Volume(z["hu"], z["affine"], _meta(v, path=str(path))),
                            json.loads(str(z["plans"])))
        except (OSError, ValueError, KeyError) as exc:  # unreadable cache: rebuild it
            log.warning("phantom cache %s unreadable (%s); rebuilding", path, exc)
    vol, plans = build_phantom(v)
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    with open(tmp, "wb") as f:
        np.savez(f, hu=vol.hu, affine=vol.affine, plans=json.dumps(plans),
                 version=PHANTOM_VERSION)
    os.replace(tmp, path)
    return vol, plans


def corridor_direction(side: str) -> np.ndarray:
    """Unit vector entry -> target of the ground-truth S2AI plan on ``side``."""
    p = ground_truth_plans()[_side(side)]
    d = np.subtract(p["target"], p["entry"])
    return d / np.linalg.norm(d)


def _side(side) -> str:
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    return side


def view_direction(view: str, side: str | None = None) -> np.ndarray:
    """Principal ray (source -> detector, LPS unit vector) of a standard view of the phantom
    (``engine.views.view_direction`` with the phantom's inlet tilt ``INLET_TILT_DEG`` and its
    ground-truth plan of ``side`` for the teardrop)."""
    from engine.views import view_direction as generic

    plan = ground_truth_plans()[_side(side)] if view == "teardrop" else None
    return generic(view, plan, inlet_tilt_deg=INLET_TILT_DEG)


def view_target(view: str, side: str | None = None) -> np.ndarray:
    """A point (LPS mm) to put at the isocentre for ``view`` (``side`` for the teardrop)."""
    if view == "ap":
        return (PHANTOM_LANDMARKS["hip_centre_left"] + PHANTOM_LANDMARKS["hip_centre_right"]
                + 2 * PHANTOM_LANDMARKS["s1_centre"]) / 4
    if view == "inlet":
        return PHANTOM_LANDMARKS["s1_centre"].copy()
    if view == "teardrop":
        p = ground_truth_plans()[_side(side)]
        return (np.asarray(p["entry"]) + np.asarray(p["target"])) / 2
    raise ValueError(f"view must be 'ap', 'inlet' or 'teardrop', not {view!r}")


def s2ai_entry_seed(side: str) -> np.ndarray:
    """Where to start looking for the S2AI entry (LPS mm): beside the dorsal sacrum, midway
    between the S1 and S2 dorsal foramina and 3 mm lateral to their lateral edges.

    From the foramina's design (not from the ground-truth plan), so an automatic planner
    seeded here finds the corridor on its own. The point lies a few mm dorsal of the bone.
    """
    from engine.ct.phantom_bones import FORAMINA_DORSAL

    (_, s1, r1), (_, s2, r2) = FORAMINA_DORSAL[:2]
    p = np.array([(s1[0] + r1 + s2[0] + r2) / 2 + 3.0, (s1[1] + s2[1]) / 2, (s1[2] + s2[2]) / 2])
    return p if _side(side) == "left" else pf.mirror(p)
