"""Immutable events the procedure publishes; the console paints them and decides nothing.

Images are read-only arrays, poses 4x4 ``T_a_b`` (mm), pixels (u, v) of the *displayed*
image where a name says ``shown``/overlay, else of the detector-frame image. Times are
seconds on the stack's clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional

import numpy as np

from engine.augmentation import TrajectoryOverlay
from engine.presentation import Frustum

# the verdict's colour on the shot panels and in 3D (issue 12: red breach, amber tight, green ok)
VERDICT_COLOURS = {"ok": "green", "tight": "amber", "breach": "red"}


@dataclass(frozen=True)
class ConfirmRequest:
    """A question the operator must answer before the procedure goes on (never modal):
    ``kind`` "side_mismatch" | "choose_side"; ``options``: (answer, button label) pairs,
    answered with ``do("confirm", {"id": id, "answer": answer})``."""

    id: int
    kind: str
    text: str
    options: tuple


@dataclass(frozen=True, eq=False)
class ProcedureState:
    """What the console shows and enables: the active side, its step and view state, what is
    allowed (action -> (ok, reason)), shots per step, each side's accepted shot ids, the
    question waiting for an answer (``confirm``), each finished side's summary
    (``summaries``: side -> workflow summary), the active side's running one
    (``side_summary``: X-rays, phase times), the next thing to do (``prompt``) and which
    images go large (``focus``: "hunting" | "views", ``engine.procedure_prompt``)."""

    t: float
    side: Optional[str]
    step: Optional[str]
    view_state: Optional[str]
    allowed: Mapping[str, tuple]
    step_counts: Mapping[str, int]
    accepted: Mapping[str, Mapping[str, str]]
    pending: Optional[str]
    drilling: bool
    capture_stopped: Optional[str]
    confirm: Optional[ConfirmRequest] = None
    summaries: Mapping[str, Mapping] = None
    prompt: str = ""
    focus: str = "hunting"
    side_summary: Optional[Mapping] = None
    # side -> {"predicted": {"60": mm, "90": mm} or None, "achieved": ... or None}: the safe
    # diameters journaled at Start drilling (the cannula's axis then) and Drilling done
    safe_diameters: Mapping[str, Mapping] = None
    # the view whose accepted pose guidance is returning to ("Return to AP"), else None
    returning_to: Optional[str] = None


@dataclass(frozen=True, eq=False)
class ShotsReleasedEvent:
    """Shots nothing shows or computes with any more (``Workflow.shots_in_use``: rejected,
    superseded, retaken): the procedure let go of their images and the console does too.
    They stay on disk, in the journal and in the counts. Delivered in order with the
    ShotEvents (never coalesced), so a release never overtakes the shot it names."""

    t: float
    shot_ids: tuple


@dataclass(frozen=True, eq=False)
class ShotEvent:
    """A recorded exposure. ``image``: detector frame, larger = more attenuation;
    ``display``: uint8 detector frame as the monitor shows it (polarity per config; the 3D
    view's texture); ``shown``: ``display`` through the display transform (the 2D panels);
    ``labels``: patient directions of ``shown``'s edges; ``frustum``: for the 3D view;
    ``T_P_source``/``T_pre_source`` (4x4) None when not anchored / not registered;
    ``overlay_ok`` False for flagged shots (``reasons``); ``warnings``: the source's and
    the procedure's checks (geometry tags, positioner angles, patient identity);
    ``tracker``: device name -> 4x4 ``T_S_<marker>`` at the exposure (C-arm, patient,
    cannula, calibration phantom: what a calibration needs); ``fov_circle_px`` (u, v, r) the
    detector's round field of view in ``image`` (None: not recorded); ``refreshed`` True for
    a shot published again because the registration changed (its ``T_pre_source``, labels
    and frustum follow it): not a new exposure."""

    shot_id: str
    side: Optional[str]
    view: Optional[str]
    purpose: str
    image: np.ndarray
    display: np.ndarray
    K: np.ndarray
    T_P_source: Optional[np.ndarray]
    T_pre_source: Optional[np.ndarray]
    overlay_ok: bool
    reasons: tuple
    t_exposure: float
    shown: Optional[np.ndarray] = None
    labels: Optional[Mapping[str, str]] = None
    frustum: Optional[Frustum] = None
    warnings: tuple = ()
    tracker: Mapping[str, np.ndarray] = None
    fov_circle_px: Optional[tuple] = None
    refreshed: bool = False


@dataclass(frozen=True, eq=False)
class MessageEvent:
    """A one-line message for the operator: ``level`` info | warn | error."""

    t: float
    level: str
    text: str


@dataclass(frozen=True, eq=False)
class OverlayEvent:
    """The live cannula on the shots in view: ``overlays`` shot_id -> TrajectoryOverlay
    (pixels of the shown image); ``hidden`` shot_id -> why it is not drawn (a flagged shot,
    the cannula or patient marker not tracked); ``tool_state`` the cannula's watchdog state
    (ok / stale / lost: a stale or lost cannula is drawn as lost, never as live)."""

    t: float
    overlays: Mapping[str, TrajectoryOverlay]
    hidden: Mapping[str, str]
    tool_state: str
    # the trajectory's colour in the drill step: the live assessment's verdict ("ok" |
    # "tight" | "breach") and its colour ("green" | "amber" | "red"); None: not assessed
    verdict: Optional[str] = None
    colour: Optional[str] = None


@dataclass(frozen=True, eq=False)
class SideCheckEvent:
    """Which side the cannula is on against the selected side; ``warning`` when they differ
    (None otherwise, or when it cannot be judged: near the midline, not tracked, no CT)."""

    t: float
    selected: Optional[str]
    cannula_side: Optional[str]
    warning: Optional[str]


@dataclass(frozen=True, eq=False)
class RegistrationEvent:
    """The CT-to-patient registration changed (or is announced at start): ``known``,
    ``T_P_Pre`` (4x4 or None) and its inverse ``T_pre_P`` (the patient marker in the CT,
    for the 3D view), ``method`` and its facts (FRE, similarity, ...)."""

    t: float
    known: bool
    T_P_Pre: Optional[np.ndarray]
    method: str
    details: Mapping
    T_pre_P: Optional[np.ndarray] = None


@dataclass(frozen=True, eq=False)
class AssessmentEvent:
    """The safe screw diameter of the cannula's trajectory (``engine.procedure_assessment``).

    ``kind``: "live" (the drill step, at the tracker's rate), "predicted" (journaled at
    Start drilling) or "achieved" (journaled at Drilling done). ``status``: "ok" (assessed),
    "no_bone" (the axis meets no bone within ``assessment.entry_search_mm``), "not_tracked"
    (cannula or patient marker not ok, or no registration), "not_ready" (the distance map
    is still being built), "error". When ``status`` is "ok": ``results`` one
    ``engine.assessment.LengthResult`` per screw length (``max_safe_diameter_mm``,
    ``narrowest_at_mm`` from the entry, ``narrowest_point``, ``breach``, ``beyond_ct``);
    ``diameters_mm`` {"60": d, "90": d}; ``narrowest_depth_mm`` likewise; ``entry_pre``
    where the axis meets the bone surface and ``direction_pre`` (CT LPS mm, unit);
    ``verdict`` for the planned screw (``verdict_length_mm``, ``planned_diameter_mm``):
    "breach" (red: its axis enters the cortical wall), "tight" (amber: below the planned
    diameter + ``tight_margin_mm``) or "ok" (green); ``colour`` its colour name.
    ``t_pose``: when the assessed tool pose was published; ``compute_ms``: the query's time.
    """

    t: float
    side: Optional[str]
    kind: str
    status: str
    reason: str = ""
    verdict: Optional[str] = None
    colour: Optional[str] = None
    diameters_mm: Mapping[str, float] = None
    narrowest_depth_mm: Mapping[str, float] = None
    results: tuple = ()
    entry_pre: Optional[np.ndarray] = None
    direction_pre: Optional[np.ndarray] = None
    tip_pre: Optional[np.ndarray] = None
    planned_diameter_mm: float = 0.0
    tight_margin_mm: float = 0.0
    verdict_length_mm: float = 0.0
    t_pose: float = 0.0
    compute_ms: float = 0.0
    # the axis against the side's plan (``engine.plan_state``): the angle between them (deg)
    # and the distance between their entries (mm); None without a plan
    plan_angle_deg: Optional[float] = None
    plan_entry_mm: Optional[float] = None


@dataclass(frozen=True, eq=False)
class JointDelta:
    """One C-arm joint's move left to the target view: ``delta`` (target − now) in ``unit``
    ("deg" for orbital and angular; "mm" for lift, in/out and the wig-wag, given as the
    isocentre's travel of the swivel); ``reached`` when ``|delta| <= tolerance``; ``label``
    the joint's name as printed; ``hint`` what the delta's sign asks for ("cranial", "up")."""

    joint: str
    label: str
    delta: float
    unit: str
    tolerance: float
    reached: bool
    hint: str


@dataclass(frozen=True, eq=False)
class GuidanceEvent:
    """Guidance to a view (``engine.guidance``), on every tracking batch while a target is set.

    ``view`` and ``mode``: "standard" (the step's view while hunting), "return" (the stored
    pose of accepted shot ``shot_id``: "Return to AP") or "off" (no target: nothing to
    show). ``status``: "ok", "not_tracked" (C-arm or patient marker not ok), "no_base" (the
    C-arm's base frame is not known), "no_registration", "no_plan", "unreachable" (the view
    is outside the C-arm's limits; ``reason`` says which joint). With "ok": ``deltas`` one
    :class:`JointDelta` per joint (orbital, angular, lift, wigwag, inout), ``reached`` when
    all are within tolerance, the joints now / of the target / their difference
    (``CArmJoints``, wig-wag in degrees), ``T_pre_source_target`` (4x4, CT) the target
    source pose and ``model_residual_deg`` how far the tracked pose is off the kinematic
    model (a moved C-arm base shows here)."""

    t: float
    side: Optional[str]
    view: Optional[str]
    mode: str
    status: str
    reason: str
    deltas: tuple
    reached: bool
    joints_now: object
    joints_target: object
    joints_delta: object
    shot_id: Optional[str] = None
    T_pre_source_target: Optional[np.ndarray] = None
    model_residual_deg: float = 0.0


@dataclass(frozen=True, eq=False)
class TargetViewEvent:
    """The DRR of the target view, for a panel beside the live preview: rendered once per
    step (the step's standard view at its target pose). ``image`` uint8 in the detector
    frame, ``shown``/``labels`` as displayed (``engine.presentation``), ``K`` its
    intrinsics, ``T_pre_source`` (4x4). ``image`` None with ``reason`` when it could not be
    rendered (no registration, patient not tracked, view out of reach); ``view`` None:
    no target view now (clear the panel)."""

    t: float
    side: Optional[str]
    view: Optional[str]
    T_pre_source: Optional[np.ndarray]
    image: Optional[np.ndarray]
    shown: Optional[np.ndarray] = None
    labels: Optional[Mapping[str, str]] = None
    K: Optional[np.ndarray] = None
    reason: str = ""


@dataclass(frozen=True, eq=False)
class StoredViewEvent:
    """"Return to <view>": the accepted shot guidance now returns to, to show beside the
    live preview (``shot``: its ShotEvent, also published before); ``shot`` None and
    ``view`` None when the return ends."""

    t: float
    side: Optional[str]
    view: Optional[str]
    shot_id: Optional[str]
    shot: Optional[ShotEvent]
