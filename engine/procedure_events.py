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
    cannula, calibration phantom: what a calibration needs)."""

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
