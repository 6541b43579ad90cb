"""Immutable events the engine thread publishes (the console's bridge re-posts them to Qt).

Every array is a read-only float64 (images: the renderer's dtype) copy, so an event can
cross threads and be kept without anyone changing it. Poses are 4x4 ``T_a_b`` (mm).
Times ``t*`` are seconds on the engine's clock unless a name says ``_tracking`` (the
tracking source's clock). Marker roles: "carm", "patient", "tool".
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, Mapping, Union

import numpy as np

PreviewStatus = Literal["live", "frozen", "no_registration", "no_renderer", "error"]


def ro(a, dtype=np.float64) -> np.ndarray | None:
    """A read-only copy (None stays None)."""
    if a is None:
        return None
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def frozen_map(d: dict) -> Mapping:
    return MappingProxyType(dict(d))


@dataclass(frozen=True, eq=False)
class MarkerView:
    """One marker as the watchdog sees it; ``T`` (``T_S_<marker>``) only when ``state == "ok"``."""

    role: str
    device: str
    state: Literal["ok", "stale", "lost"]
    T: np.ndarray | None
    age_s: float
    reason: str


@dataclass(frozen=True, eq=False)
class TrackingEvent:
    """Per-role marker states and live poses, after each batch of tracking samples.
    ``clock``: how the tracker's own clock maps onto ours (``clock_sync.ClockSyncStatus``),
    None for sources on our clock (the simulated OR, replays)."""

    t: float
    markers: Mapping[str, MarkerView]
    samples: int
    clock: object = None


@dataclass(frozen=True, eq=False)
class ToolPoseEvent:
    """The cannula now. Fields are None where their inputs are not live / known:
    ``T_S_T`` (tool ok), ``T_pre_T``/``tip_pre``/``axis_pre`` (plus patient ok and
    registration known; CT LPS mm, unit axis), ``T_T_source`` (plus C-arm ok; paper eq. 6)."""

    t: float
    live: bool
    T_S_T: np.ndarray | None
    T_pre_T: np.ndarray | None
    tip_pre: np.ndarray | None
    axis_pre: np.ndarray | None
    T_T_source: np.ndarray | None


@dataclass(frozen=True, eq=False)
class PreviewStatusEvent:
    """Whether the live DRR preview runs; published when it changes. ``frozen``: the C-arm
    or patient marker is stale/lost, so nothing is rendered (never an old pose)."""

    t: float
    status: PreviewStatus
    reason: str


@dataclass(frozen=True, eq=False)
class PreviewRequestEvent:
    """A render was handed to the renderer (it may still be superseded before it starts)."""

    request_id: int
    t: float
    t_tracking: float
    T_pre_source: np.ndarray
    still: bool


@dataclass(frozen=True, eq=False)
class PreviewFrameEvent:
    """A rendered preview and the pose it was rendered for (``T_pre_source``). ``image``:
    uint8 in the detector frame; ``shown``/``labels``/``frustum``: as displayed, the edges'
    patient directions and the view's cone in the CT (``engine.presentation``)."""

    request_id: int
    t_request: float
    t_done: float
    t_tracking: float
    T_pre_source: np.ndarray
    still: bool
    image: np.ndarray
    render_s: float
    shown: np.ndarray | None = None
    labels: Mapping[str, str] | None = None
    frustum: object = None


@dataclass(frozen=True, eq=False)
class ErrorEvent:
    """Something failed inside the engine (``where``: "source", "renderer", "engine",
    "subscriber"); the engine keeps running and says so here."""

    t: float
    where: str
    message: str
    exc_type: str


Event = Union[TrackingEvent, ToolPoseEvent, PreviewStatusEvent, PreviewRequestEvent,
              PreviewFrameEvent, ErrorEvent]
