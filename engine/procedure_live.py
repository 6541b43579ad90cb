"""The procedure's live part, on the engine thread: the cannula on the shots in view, the side check.

Subscribed to the engine's events. On every tracking batch it projects the live cannula onto
the shots the console shows (the active side's accepted views and the pending or last
shot: paper eqs. 5–7, patient-anchored, ``engine.augmentation``) and publishes an
:class:`OverlayEvent`; on every tool pose it judges which side of the patient's midline
the cannula tip is on and publishes a :class:`SideCheckEvent` when the verdict changes.
In the drill step the overlays carry the live assessment's verdict and colour
(``verdict_source``, ``engine.procedure_assessment``).
The procedure thread tells it which shots are in view (:meth:`set_view`). Publishing goes
to the procedure's subscribers (the Qt bridge posts, so any thread is fine).
"""

from __future__ import annotations

import threading
import time
from types import MappingProxyType
from typing import Callable, Mapping, Optional

import numpy as np

from engine.augmentation import trajectory_overlay
from engine.config import Config
from engine.events import ToolPoseEvent, TrackingEvent
from engine.geometry import RigidTransform
from engine.kinematics import Tool
from engine.procedure_events import OverlayEvent, ShotEvent, SideCheckEvent

MIDLINE_DEADBAND_MM = 10.0   # within this of the midline the cannula's side is not judged


def midline_x(ct, plans=None) -> float:
    """Patient midline (LPS x, mm): between the plans' entries (``plans`` side -> {entry,
    ...}, the plans' owner's; default the CT's), else the CT's centre."""
    if ct is None:
        return 0.0
    plans = ct.plans if plans is None else plans
    if plans and {"left", "right"} <= set(plans):
        return 0.5 * (plans["left"]["entry"][0] + plans["right"]["entry"][0])
    return float(ct.volume.center_lps()[0])


def cannula_side(tip_pre, midline: float) -> Optional[str]:
    """"left" / "right" of the patient for a tip in CT LPS (+x is the patient's left), None
    within the dead band around the midline."""
    dx = float(tip_pre[0]) - midline
    if abs(dx) <= MIDLINE_DEADBAND_MM:
        return None
    return "left" if dx > 0 else "right"


class LiveView:
    """Overlays and side check from the engine's events; construct, then subscribe
    :meth:`on_event` to the engine."""

    def __init__(self, cfg: Config, midline: float, publish: Callable, clock: Callable[[], float] = time.monotonic):
        self.cfg, self.midline, self._publish, self.clock = cfg, float(midline), publish, clock
        self.tool = Tool(cfg.tool.tip_mm, cfg.tool.n_tool)
        self._lock = threading.Lock()
        self._side: Optional[str] = None
        self._shots: Mapping[str, ShotEvent] = MappingProxyType({})
        self._verdict: tuple = (None, None, None)
        self._cannula: Optional[str] = None
        self._had_shots = True
        self.last_poses: tuple = (None, None, "lost")        # (T_S_P, T_S_T, tool state)
        # the live assessment's latest event (``LiveAssessment.latest``): the trajectory's colour
        self.verdict_source: Optional[Callable] = None

    # -- from the procedure thread ------------------------------------------------------
    def set_view(self, side: Optional[str], shots: Mapping[str, ShotEvent]) -> None:
        """The selected side and the shots now in view (shot_id -> ShotEvent)."""
        with self._lock:
            self._side, self._shots = side, MappingProxyType(dict(shots))
        self._judge_side()
        self.publish_overlays()

    def side_warning(self) -> Optional[str]:
        with self._lock:
            return self._verdict[2]

    def selected_and_cannula(self) -> tuple[Optional[str], Optional[str]]:
        with self._lock:
            return self._side, self._cannula

    # -- from the engine thread ---------------------------------------------------------
    def on_event(self, ev) -> None:
        if isinstance(ev, TrackingEvent):
            pat, tool = ev.markers.get("patient"), ev.markers.get("tool")
            T_S_P = RigidTransform(pat.T) if pat is not None and pat.T is not None else None
            T_S_T = RigidTransform(tool.T) if tool is not None and tool.T is not None else None
            with self._lock:
                self.last_poses = (T_S_P, T_S_T, tool.state if tool is not None else "lost")
            self.publish_overlays()
        elif isinstance(ev, ToolPoseEvent):
            with self._lock:
                self._cannula = cannula_side(ev.tip_pre, self.midline) if ev.tip_pre is not None else None
            self._judge_side()

    def overlay_now(self, ev: ShotEvent, display: bool = True):
        """The live cannula on one shot (None when it cannot be drawn) and why not."""
        with self._lock:
            T_S_P, T_S_T, _ = self.last_poses
        if not ev.overlay_ok or ev.T_P_source is None:
            return None, "flagged shot: " + ("; ".join(ev.reasons) or "not anchored")
        if T_S_P is None or T_S_T is None:
            return None, "cannula or patient marker not tracked"
        ov = trajectory_overlay(ev.K, ev.image.shape, RigidTransform(ev.T_P_source), T_S_T, T_S_P, self.tool,
                                display=self.cfg.display if display else None)
        return ov, ""

    def publish_overlays(self) -> None:
        with self._lock:
            shots, tool_state = self._shots, self.last_poses[2]
            if not shots and not self._had_shots:
                return                      # nothing in view, and the console knows it
            self._had_shots = bool(shots)
        overlays, hidden = {}, {}
        for sid, ev in shots.items():
            ov, why = self.overlay_now(ev)
            if ov is None:
                hidden[sid] = why
            else:
                overlays[sid] = ov
        a = self.verdict_source() if self.verdict_source is not None else None
        self._publish(OverlayEvent(self.clock(), MappingProxyType(overlays), MappingProxyType(hidden), tool_state,
                                   a.verdict if a is not None else None, a.colour if a is not None else None))

    def _judge_side(self) -> None:
        with self._lock:
            side, cannula = self._side, self._cannula
            warning = None
            if side and cannula and cannula != side:
                warning = (f"The cannula is on the patient's {cannula.upper()} side, "
                           f"but the {side.upper()} side is selected.")
            verdict = (side, cannula, warning)
            changed = verdict != self._verdict
            self._verdict = verdict
        if changed:
            self._publish(SideCheckEvent(self.clock(), side, cannula, warning))

