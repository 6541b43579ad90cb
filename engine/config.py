"""Typed, validated settings. Parsed once (``load_config``) in ``main.py`` and passed down.

Units: mm, degrees, seconds. Every 4x4 is ``T_a_b`` (maps b to a). Defaults are the demo's
(Siemens Cios Fusion class C-arm, DESIGN.md "Clinical and device figures").
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np

from engine.configschema import ConfigError, Mat4, Range, Vec3, parse_section, read_yaml_file
from engine.calibration.files import CalibrationRef, check_K_detector, apply_calibration_files
from engine.geometry import RigidTransform, intrinsics, scale_intrinsics

Pos = Annotated[float, Range(0, lo_open=True)]
NonNeg = Annotated[float, Range(0)]


@dataclass(frozen=True)
class CArmModel:
    """Pinhole model of the C-arm: source-to-detector distance, flat detector geometry."""

    name: str = "Siemens Cios Fusion (class)"
    sdd_mm: Annotated[float, Range(100, 2000)] = 1020.0
    source_to_isocenter_mm: Annotated[float, Range(100, 2000)] = 600.0
    detector_px: Annotated[int, Range(16, 8192)] = 1536
    pixel_spacing_mm: Annotated[float, Range(0.01, 5.0)] = 0.194
    fov_diameter_mm: Annotated[float, Range(10, 1000)] = 298.0
    T_C_Source: Mat4 = field(default_factory=RigidTransform.identity)
    # intrinsics of a detector_px-square image of the whole detector, when a calibration
    # measured them (calibrate-carm --refine-k); None: from sdd_mm and pixel_spacing_mm
    K_detector: Optional[list[list[float]]] = None
    calibration_file: Optional[str] = None    # SOURCE.yaml (calibrate-carm): replaces the above

    def validate(self) -> str | None:
        if self.source_to_isocenter_mm >= self.sdd_mm:
            return "source_to_isocenter_mm: must be smaller than sdd_mm"
        return check_K_detector(self.K_detector)

    @property
    def detector_mm(self) -> float:
        return self.detector_px * self.pixel_spacing_mm

    def K(self, width_px: int | None = None) -> np.ndarray:
        """Intrinsics for a square image of ``width_px`` pixels covering the whole detector."""
        n = width_px or self.detector_px
        if self.K_detector is not None:
            return scale_intrinsics(np.asarray(self.K_detector, dtype=np.float64), n / self.detector_px)
        f = self.sdd_mm / (self.detector_mm / n)
        return intrinsics(f, (n - 1) / 2.0, (n - 1) / 2.0)


@dataclass(frozen=True)
class ImageTransform:
    """Flip / rotate (multiples of 90°, counter-clockwise as displayed) / crop / scale of an image."""

    flip_horizontal: bool = False
    flip_vertical: bool = False
    rotate_deg: Literal[0, 90, 180, 270] = 0
    crop: Optional[list[Annotated[int, Range(0)]]] = None  # [x, y, width, height] pixels
    scale: Annotated[float, Range(0.05, 8.0)] = 1.0

    def validate(self) -> str | None:
        if self.crop is not None and (len(self.crop) != 4 or self.crop[2] == 0 or self.crop[3] == 0):
            return "crop: must be [x, y, width, height] with non-zero size"
        return None


@dataclass(frozen=True)
class ToolConfig:
    """Cannula from pivot/spin calibration: tip (tool frame, mm) and unit drilling axis."""

    name: str = "cannula"
    tip_mm: Vec3 = (0.0, 0.0, 0.0)
    n_tool: Vec3 = (0.0, 0.0, 1.0)
    calibration_file: Optional[str] = None    # TOOL.yaml (calibrate-pivot): replaces tip (and axis)

    def validate(self) -> str | None:
        n = float(np.linalg.norm(self.n_tool))
        if abs(n - 1.0) > 1e-3:
            return f"n_tool: must be a unit vector (|n| = {n:.4f})"
        return None


@dataclass(frozen=True)
class Markers:
    """Tracker device names of the markers (PLUS style ``<Marker>ToTracker``)."""

    carm: str = "CarmToTracker"
    patient: str = "PatientToTracker"
    tool: str = "CannulaToTracker"
    calibration: str = "CaliToTracker"


@dataclass(frozen=True)
class SimTracking:
    """The simulated OR's tracker: noise (RMS of the 3D error), latency, dropouts, table placement."""

    noise_mm: NonNeg = 0.15
    noise_deg: NonNeg = 0.05
    latency_s: Annotated[float, Range(0, 1.0)] = 0.02
    rate_hz: Annotated[float, Range(1, 1000)] = 60.0
    dropout_per_s: NonNeg = 0.0
    dropout_s: NonNeg = 0.3
    seed: int = 0
    # Table placement: the patient lies prone, head toward room +x, posterior up (+z); this
    # room point (tracker frame S, mm) is where the CT's centre lies (engine/tracking/sim_or.py).
    ct_center_in_room_mm: Vec3 = (0.0, 0.0, 1000.0)


@dataclass(frozen=True)
class IgtlTracking:
    """OpenIGTLink client limits: message sizes, queue, timeouts, reconnect back-off."""

    max_body_bytes: Annotated[int, Range(64, 1 << 30)] = 64 << 20   # bulk types (IMAGE, ...)
    max_transform_body_bytes: Annotated[int, Range(48, 1 << 20)] = 65536  # all other types
    queue_size: Annotated[int, Range(16, 1_000_000)] = 10000
    connect_timeout_s: Annotated[float, Range(0.01, 60)] = 2.0
    read_timeout_s: Annotated[float, Range(0.01, 60)] = 2.0      # a started message must finish
    reconnect_min_s: Annotated[float, Range(0.001, 60)] = 0.1
    reconnect_max_s: Annotated[float, Range(0.001, 600)] = 5.0

    def validate(self) -> str | None:
        if self.reconnect_max_s < self.reconnect_min_s:
            return "reconnect_max_s: must be >= reconnect_min_s"
        return None


@dataclass(frozen=True)
class Tracking:
    """Where poses come from: ``sim``, ``igtl://HOST:PORT`` or ``replay:FILE``."""

    source: str = "sim"
    stale_after_s: Annotated[float, Range(0.01, 10)] = 0.5
    rigid_tol: Annotated[float, Range(1e-9, 0.1)] = 1e-3   # |R^T R - I|, |det R - 1| accepted
    sim: SimTracking = field(default_factory=SimTracking)
    igtl: IgtlTracking = field(default_factory=IgtlTracking)

    def validate(self) -> str | None:
        s = self.source
        if not (s == "sim" or s.startswith("igtl://") or s.startswith("replay:")):
            return f"source: must be 'sim', 'igtl://HOST:PORT' or 'replay:FILE', got {s!r}"
        return None


@dataclass(frozen=True)
class XRayDicom:
    """DICOM input (engine/xray/dicom_source.py): the C-arm's export folder, watched by polling.

    A file is read once its size and mtime have held still for ``settle_s``; files already
    in the folder when watching starts are old exports and are left alone. Geometry comes
    from the file (engine/xray/dicom_read.py): ``intrinsics`` "file" (Imager Pixel Spacing
    and SDD) or "carm" (the configured, calibrated C-arm); ``polarity`` "auto" (the file's
    tags), "attenuation" (larger = more attenuation) or "intensity" (inverted);
    ``multiframe`` "last" (last-image hold) or "each" (every frame a shot);
    ``positioner_tolerance_deg``: warn when the file's positioner angles and the tracked
    C-arm disagree about the rotation between shots by more.
    """

    folder: str = ""                                       # "" = none watched (files imported on demand)
    settle_s: Annotated[float, Range(0, 600)] = 1.0
    scan_interval_s: Annotated[float, Range(0, 60)] = 0.25
    max_file_bytes: Annotated[int, Range(1024, 1 << 34)] = 512 << 20
    intrinsics: Literal["file", "carm"] = "file"
    polarity: Literal["auto", "attenuation", "intensity"] = "auto"
    multiframe: Literal["last", "each"] = "last"
    positioner_tolerance_deg: Annotated[float, Range(0, 180)] = 5.0


@dataclass(frozen=True)
class XRayGrabber:
    """Frame-grabber input (engine/xray/grabber.py): the C-arm monitor's video signal.

    ``roi``: [x, y, width, height] of the X-ray image on the screen (None: the whole frame);
    ``fov_circle``: [cx, cy, r] of the detector's circular field of view in ROI pixels (None:
    the circle inscribed in the ROI). Everything outside it is blacked out (burnt-in text);
    it spans ``carm.fov_diameter_mm``, which sets the image's scale. A new X-ray: the mean
    |difference| inside the circle from the last one exceeds ``change_threshold`` (grey
    levels), then the image holds still (< ``still_threshold``) for ``settle_frames`` frames
    and ``settle_s`` seconds.
    """

    device: str = "0"                                      # capture device index, or a video file path
    roi: Optional[list[Annotated[int, Range(0)]]] = None
    fov_circle: Optional[list[Annotated[float, Range(0)]]] = None
    change_threshold: Annotated[float, Range(0.1, 255)] = 6.0
    still_threshold: Annotated[float, Range(0.01, 255)] = 1.5
    settle_frames: Annotated[int, Range(1, 1000)] = 5
    settle_s: Annotated[float, Range(0, 60)] = 0.2
    bone_dark: bool = True                                 # the monitor shows bone dark (inverted on capture)

    def validate(self) -> str | None:
        if self.roi is not None and (len(self.roi) != 4 or self.roi[2] == 0 or self.roi[3] == 0):
            return "roi: must be [x, y, width, height] with non-zero size"
        if self.fov_circle is not None and (len(self.fov_circle) != 3 or self.fov_circle[2] <= 0):
            return "fov_circle: must be [cx, cy, r] with r > 0"
        if self.still_threshold >= self.change_threshold:
            return "still_threshold: must be below change_threshold"
        return None


@dataclass(frozen=True)
class XRayIgtl:
    """OpenIGTLink IMAGE input (engine/xray/igtl_image.py); limits are ``tracking.igtl``'s."""

    server: str = "igtl://127.0.0.1:18944"
    device: str = ""                                       # IMAGE device name to take; "" = any

    def validate(self) -> str | None:
        host, sep, port = self.server.removeprefix("igtl://").rpartition(":")
        if not self.server.startswith("igtl://") or not sep or not host or not port.isdigit() \
                or not 0 < int(port) < 65536:
            return f"server: expected igtl://HOST:PORT, got {self.server!r}"
        return None


@dataclass(frozen=True)
class XRay:
    """X-ray input: which source, its ``image_to_detector`` step, and exposure figures."""

    source: Literal["sim", "dicom", "grabber", "igtl"] = "sim"
    image_to_detector: ImageTransform = field(default_factory=ImageTransform)
    exposure_s: Annotated[float, Range(0.001, 10)] = 0.1
    latency_s: Annotated[float, Range(0, 5)] = 0.0
    image_px: Annotated[int, Range(64, 4096)] = 768
    calibration_error_mm: NonNeg = 1.7
    photons_per_pixel: Pos = 20000.0
    geometry_tolerance: Annotated[float, Range(0, 1)] = 0.01   # an image's SDD / pixel spacing vs carm: warn above
    dicom: XRayDicom = field(default_factory=XRayDicom)
    grabber: XRayGrabber = field(default_factory=XRayGrabber)
    igtl: XRayIgtl = field(default_factory=XRayIgtl)

    def validate(self) -> str | None:
        tf = self.image_to_detector
        if self.source == "sim" and (tf.crop is not None or tf.scale != 1.0):
            return "image_to_detector: the simulated C-arm supports flips and rotations only"
        return None


@dataclass(frozen=True)
class CTConfig:
    """The pre-operative CT: ``phantom`` (the built-in demo pelvis) or a NIfTI/NRRD/DICOM path."""

    path: str = "phantom"
    cache_folder: str = "~/.cache/xguidear"
    phantom_voxel_mm: Annotated[float, Range(0.5, 4.0)] = 1.0
    nrrd_space: Optional[Literal["LPS", "RAS", "LAS"]] = None
    # true: load a volume that fails the CT plausibility rules (engine/ct/plausibility.py),
    # e.g. a synthetic CT from MR or a cropped research volume; NaN, bad geometry and
    # truncated files are refused regardless.
    allow_non_ct: bool = False


@dataclass(frozen=True)
class Registration:
    """CT-to-patient-marker registration ``T_P_Pre``: ``known`` (``T_P_Pre`` or ``file``),
    ``unknown`` (made at run time), or ``markers``: found when the CT is loaded from the
    patient reference frame's spheres in it (``register-markers``; ``marker_file`` is its
    MARKER.json, relative to the config, or none for the demo's built-in frame,
    ``engine/calibration/marker_ct.py``). Under ``markers`` an inline ``T_P_Pre`` is unused."""

    state: Literal["known", "unknown", "markers"] = "known"
    T_P_Pre: Optional[Mat4] = None
    file: Optional[str] = None                # REG.yaml (register-markers): replaces state and T_P_Pre
    marker_file: Optional[str] = None         # MARKER.json for state markers (none: the built-in frame)

    def validate(self) -> str | None:
        if self.state == "known" and self.T_P_Pre is None and not self.file:
            return "T_P_Pre: required when state is 'known'"
        if self.marker_file and self.state != "markers":
            return "marker_file: only used with state 'markers'"
        return None


@dataclass(frozen=True)
class XrayRegLevel:
    """One resolution of the 2D/3D registration: images ``size_px`` on their longer side,
    DRR step ``step_mm``, both images blurred by ``blur_px``; ``optimiser`` "cmaes" (global,
    initial step ``sigma`` in mm and degrees) or "powell" (local refinement, initial step
    ``sigma``); at most ``max_evals`` cost evaluations (each renders every shot once).
    Similarity ``(1 - gradient_weight) NCC + gradient_weight GC``."""

    size_px: Annotated[int, Range(16, 2048)] = 64
    step_mm: Annotated[float, Range(0.25, 10)] = 4.0
    blur_px: Annotated[float, Range(0, 10)] = 1.0
    optimiser: Literal["cmaes", "powell"] = "cmaes"
    sigma: Annotated[float, Range(0.01, 50)] = 6.0
    max_evals: Annotated[int, Range(10, 100_000)] = 800
    gradient_weight: Annotated[float, Range(0, 1)] = 0.5


def _xray_levels() -> list:
    return [XrayRegLevel(size_px=64, step_mm=4.0, optimiser="cmaes", sigma=6.0, max_evals=800),
            XrayRegLevel(size_px=128, step_mm=3.0, optimiser="powell", sigma=0.5, max_evals=150)]


@dataclass(frozen=True)
class RegistrationXray:
    """2D/3D registration of the CT from X-rays (``register-xray``, engine/registration_xray).

    Search: within ``search_mm`` / ``search_deg`` of the start, rotations about the
    anatomy's centre (centroid of HU >= ``bone_threshold_hu``). Refusals: a shot's
    similarity below ``min_similarity`` or more than ``max_similarity_gap`` below the best
    shot's; one shot, or beams spanning less than ``min_beam_angle_deg`` (depth along the
    beam undetermined); a shot that, registered alone from the joint result
    (``check_evals`` evaluations at the last level), moves the anatomy more than
    ``max_disagreement_mm`` in its own image (mm at the anatomy).
    """

    levels: list[XrayRegLevel] = field(default_factory=_xray_levels)
    popsize: Annotated[int, Range(4, 200)] = 12
    search_mm: Annotated[float, Range(1, 200)] = 40.0
    search_deg: Annotated[float, Range(1, 90)] = 30.0
    bone_threshold_hu: float = 150.0
    min_similarity: Annotated[float, Range(-1, 1)] = 0.8
    max_similarity_gap: Annotated[float, Range(0, 2)] = 0.15
    max_disagreement_mm: Annotated[float, Range(0.01, 100)] = 2.0
    check_evals: Annotated[int, Range(0, 100_000)] = 60
    min_beam_angle_deg: Annotated[float, Range(0, 90)] = 15.0
    seed: Annotated[int, Range(0)] = 0

    def validate(self) -> str | None:
        if not self.levels:
            return "levels: at least one level is needed"
        return None


@dataclass(frozen=True)
class DRRConfig:
    """DRR rendering: backend, physics, preview sizes, progressive refinement."""

    backend: Literal["auto", "cpu", "torch"] = "auto"
    mode: Literal["poly", "mono"] = "poly"
    step_mm: Annotated[float, Range(0.05, 10)] = 1.0
    preview_px: Annotated[int, Range(32, 2048)] = 256
    coarse_scale: Annotated[float, Range(0.1, 1.0)] = 0.5
    coarse_step_mm: Annotated[float, Range(0.05, 10)] = 2.0
    still_s: Annotated[float, Range(0, 5)] = 0.25
    kvp: Literal[60, 90, 120] = 90
    air_threshold_hu: float = -800.0
    bone_threshold_hu: float = 200.0
    bone_dark: bool = True

    def validate(self) -> str | None:
        if self.air_threshold_hu >= self.bone_threshold_hu:
            return "bone_threshold_hu: must be above air_threshold_hu"
        return None


@dataclass(frozen=True)
class AssessmentConfig:
    """Safe screw diameter (engine/assessment): the bone mask, the cortical wall, the sampling.

    The mask: HU >= ``bone_hu``; connected components (26-connected) of at least
    ``component_fraction`` of the largest are kept; a closing with a ball of ``closing_mm``
    (mm, radius) shuts the sacroiliac joint (gaps narrower than twice it close: the hip
    joint too when it is that narrow); holes are filled in 3D and, up to
    ``slice_fill_max_mm2`` each, per axial slice (larger ones -- the sacral canal, the
    pelvic cavity -- stay open). The distance map is cached in ``cache_folder``.
    """

    bone_hu: Annotated[float, Range(-500, 3000)] = 150.0
    component_fraction: Annotated[float, Range(0, 1, lo_open=True)] = 0.05
    closing_mm: Annotated[float, Range(0, 10)] = 2.0
    slice_fill_max_mm2: Annotated[float, Range(0, 10000)] = 25.0
    cortex_mm: Annotated[float, Range(0, 10)] = 2.0
    exclude_mm: Annotated[float, Range(0, 100)] = 20.0        # first mm of the screw not assessed (paper 3.4)
    step_mm: Annotated[float, Range(0.01, 0.25)] = 0.25
    lengths_mm: list[Annotated[float, Range(1, 300)]] = field(default_factory=lambda: [60.0, 90.0])
    entry_search_mm: Annotated[float, Range(1, 500)] = 150.0  # live axis: how far ahead of the tip bone is sought
    cache_folder: str = "~/.cache/xguidear/distance-maps"
    # the live verdict (engine/assessment/verdict.py): "breach" when the planned screw's
    # axis enters the wall, "tight" below the planned diameter + ``tight_margin_mm``, else
    # "ok"; for the screw of ``planned_screw_length_mm`` (one of lengths_mm). DESIGN.md's
    # S2AI priors: 60-90 mm long, 7.5-9.5 mm in diameter.
    planned_screw_diameter_mm: Annotated[float, Range(1, 20)] = 7.5
    planned_screw_length_mm: Annotated[float, Range(1, 300)] = 90.0
    tight_margin_mm: Annotated[float, Range(0, 10)] = 1.0

    def validate(self) -> str | None:
        if not self.lengths_mm:
            return "lengths_mm: must name at least one screw length"
        short = [L for L in self.lengths_mm if L <= self.exclude_mm]
        if short:
            return f"lengths_mm: {short[0]:g} mm is not longer than exclude_mm ({self.exclude_mm:g} mm)"
        if self.planned_screw_length_mm not in self.lengths_mm:
            return (f"planned_screw_length_mm: {self.planned_screw_length_mm:g} mm is not one of lengths_mm "
                    f"({', '.join(f'{v:g}' for v in self.lengths_mm)})")
        return None


@dataclass(frozen=True)
class GuidanceConfig:
    """Guidance to the standard views (engine/guidance.py): target C-arm poses and the move left.

    ``inlet_tilt_deg``: the inlet's caudal tilt from AP (DESIGN.md: ~25 deg, clinical
    12-38); ``posterior_pre`` / ``superior_pre``: the pelvis's axes in the CT (LPS; the
    defaults are the CT's own axes, right for a pelvis scanned square). A view is reached
    when orbital and angular are within ``tolerance_deg`` and lift, in/out and the wig-wag's
    isocentre travel within ``tolerance_mm``. ``T_S_Base``: the C-arm kinematic model's
    base in the tracker frame (engine/tracking/carm_kinematics.py); None: the simulated
    OR's (its room is the tracker frame) when ``tracking.source`` is ``sim``, otherwise
    unknown until set from a reference pose (``Procedure.do("carm_reference", joints)``).
    """

    inlet_tilt_deg: Annotated[float, Range(0, 60)] = 25.0
    posterior_pre: Vec3 = (0.0, 1.0, 0.0)
    superior_pre: Vec3 = (0.0, 0.0, 1.0)
    tolerance_deg: Annotated[float, Range(0.01, 30)] = 1.0
    tolerance_mm: Annotated[float, Range(0.1, 200)] = 5.0
    T_S_Base: Optional[Mat4] = None
    target_view_drr: bool = True                      # render the target view's DRR once per step

    def validate(self) -> str | None:
        p, s = np.asarray(self.posterior_pre, float), np.asarray(self.superior_pre, float)
        if np.linalg.norm(p) < 1e-6 or np.linalg.norm(s) < 1e-6:
            return "posterior_pre: the pelvis axes must be non-zero vectors"
        if np.linalg.norm(np.cross(p, s)) < 0.5 * np.linalg.norm(p) * np.linalg.norm(s):
            return "superior_pre: must be within 60 degrees of perpendicular to posterior_pre"
        return None


@dataclass(frozen=True)
class Threads:
    """Thread budget: the two cores are shared by numba/torch, the GUI and software OpenGL."""

    numba: Annotated[int, Range(1, 256)] = 2
    torch: Annotated[int, Range(1, 256)] = 1
    # render, assessment, planning and registration workers run this much nicer than the GUI
    # and tracking threads (Linux; engine/thread_priority.py); 0 keeps them equal
    background_nice: Annotated[int, Range(0, 19)] = 15


@dataclass(frozen=True)
class UIConfig:
    """Console drawing budget: software OpenGL (no GPU) takes ~50-150 ms per 3D frame."""

    view3d_max_hz: Annotated[float, Range(0.2, 60)] = 3.0
    view3d_multisamples: Annotated[int, Range(0, 16)] = 0   # MSAA triples llvmpipe's frame time
    bone_mesh_triangles: Annotated[int, Range(2000, 2_000_000)] = 40_000


@dataclass(frozen=True)
class SessionConfig:
    """Where sessions are written and what the workflow counts."""

    folder: str = "~/xguidear-sessions"
    min_free_gb: NonNeg = 2.0
    share_bilateral_views: bool = True


@dataclass(frozen=True)
class ReportConfig:
    include_patient_identity: bool = False


@dataclass(frozen=True)
class Config:
    """All settings; ``source_path`` and ``sha256`` identify the file they came from."""

    carm: CArmModel = field(default_factory=CArmModel)
    xray: XRay = field(default_factory=XRay)
    display: ImageTransform = field(default_factory=ImageTransform)
    tool: ToolConfig = field(default_factory=ToolConfig)
    markers: Markers = field(default_factory=Markers)
    tracking: Tracking = field(default_factory=Tracking)
    ct: CTConfig = field(default_factory=CTConfig)
    registration: Registration = field(default_factory=lambda: Registration(state="unknown"))
    registration_xray: RegistrationXray = field(default_factory=RegistrationXray)
    drr: DRRConfig = field(default_factory=DRRConfig)
    assessment: AssessmentConfig = field(default_factory=AssessmentConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    threads: Threads = field(default_factory=Threads)
    ui: UIConfig = field(default_factory=UIConfig)
    session: SessionConfig = field(default_factory=SessionConfig)
    report: ReportConfig = field(default_factory=ReportConfig)
    source_path: str = ""
    sha256: str = ""
    base_dir: str = "."
    calibrations: tuple[CalibrationRef, ...] = ()   # the calibration files loaded (files.py)

    def resolve(self, p: str) -> Path:
        """A path from the config, relative to the config file's folder; ``~`` expanded."""
        q = Path(p).expanduser()
        return q if q.is_absolute() else (Path(self.base_dir) / q)

    @property
    def calibration_paths(self) -> list[str]:
        """The calibration files in use (for the session's provenance hashes)."""
        return [c.path for c in self.calibrations]


_META = ("source_path", "sha256", "base_dir", "calibrations")


def parse_config(data, file="<config>") -> Config:
    """Validate a parsed YAML document into a :class:`Config` (raises ConfigError). The
    calibration files it names are read by :func:`load_config` (paths are relative to the
    file), not here."""
    if isinstance(data, dict):
        for k in _META:
            if k in data:
                raise ConfigError(file, k, "unknown key")
    return parse_section(data, Config, "", file)


def _check_input_files(cfg: Config, file) -> None:
    """Inputs the config names must exist now (outputs and watched folders may not yet)."""
    if cfg.ct.path != "phantom" and not cfg.resolve(cfg.ct.path).exists():
        raise ConfigError(file, "ct.path", f"not found: {cfg.resolve(cfg.ct.path)}")
    mf = cfg.registration.marker_file
    if mf and not cfg.resolve(mf).is_file():
        raise ConfigError(file, "registration.marker_file", f"not found: {cfg.resolve(mf)}")
    src = cfg.tracking.source
    if src.startswith("replay:") and not cfg.resolve(src[len("replay:"):]).is_file():
        raise ConfigError(file, "tracking.source", f"recording not found: "
                                                   f"{cfg.resolve(src[len('replay:'):])}")


def load_config(path) -> Config:
    """Read and validate a YAML config file. Raises ConfigError with file, key and reason:
    YAML syntax, a duplicate key, an unknown key, a wrong type or range, or an input file
    it names (``ct.path``, a ``replay:`` recording) that does not exist."""
    p = Path(path)
    raw, data = read_yaml_file(p)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(p, "", "top level must be a mapping of sections")
    cfg = dataclasses.replace(parse_config(data, p), source_path=str(p),
                              sha256=hashlib.sha256(raw).hexdigest(), base_dir=str(p.resolve().parent))
    _check_input_files(cfg, p)
    return apply_calibration_files(cfg)
