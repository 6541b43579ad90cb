"""Immutable events of "Register from X-rays" (``engine.procedure_xray_registration``); the
console paints them and decides nothing.

:class:`XrayRegistrationProgress` while a run searches (at most 10 a second: the stage, the
fraction of the evaluation budget spent, the best similarity so far); one
:class:`XrayRegistrationEvent` whenever a run changes status, the result with, per shot, the
images the surgeon judges it by (:class:`XrayShotReview`). Images are uint8, as displayed
(the display transform and the C-arm's polarity applied, like a ``ShotEvent.shown``). Times
are seconds on the stack's clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np

# a run's statuses: searching; done (a result to accept or reject); and how it ended
STATUSES = ("running", "done", "accepted", "rejected", "cancelled", "failed")


@dataclass(frozen=True, eq=False)
class XrayShotReview:
    """One shot of a result: ``shot`` the X-ray as displayed, ``edges`` (H, W, 3) RGB: the
    X-ray with the bone edges of the DRR at the result drawn over it, ``checkerboard`` the
    X-ray and the DRR in alternating squares (edges that run on across the squares:
    aligned), all at the same size; ``similarity`` at the result (-1..1, the registration's
    measure), ``disagreement_mm`` how far this shot registered alone moves the anatomy in
    its image (None: not checked); ``labels`` the patient directions of the edges."""

    shot_id: str
    view: Optional[str]
    similarity: float
    disagreement_mm: Optional[float]
    shot: np.ndarray
    edges: np.ndarray
    checkerboard: np.ndarray
    labels: Optional[Mapping[str, str]] = None


@dataclass(frozen=True, eq=False)
class XrayRegistrationProgress:
    """A run searching: ``stage`` one line ("level 1/2: 64 px, cmaes", "checking shot ..."),
    ``fraction`` of its evaluation budget spent (0..1), ``similarity`` the best so far."""

    t: float
    run: int
    stage: str
    fraction: float
    similarity: float
    evaluations: int


@dataclass(frozen=True, eq=False)
class XrayRegistrationEvent:
    """A run's status (``STATUSES``) and, once "done", its result.

    ``shot_ids``: the shots it registers with; ``start``: where it started ("current",
    "session", "standard views") and ``start_text`` the line for the operator. With a result:
    ``trusted`` (the trust checks passed) and ``reasons`` (why not), ``similarity`` (mean),
    ``seconds`` of computing, ``moved_mm`` (how far the result is from the start, at the
    anatomy), ``T_P_Pre`` (4x4), ``reviews`` one :class:`XrayShotReview` per shot.
    ``message``: what happened in words (a failure's reason, "accepted", ...). Whether it
    may be accepted is in ``ProcedureState.allowed["accept_xray_registration"]``."""

    t: float
    run: int
    status: str
    shot_ids: tuple = ()
    start: str = ""
    start_text: str = ""
    trusted: bool = False
    reasons: tuple = ()
    similarity: Optional[float] = None
    seconds: Optional[float] = None
    moved_mm: Optional[float] = None
    T_P_Pre: Optional[np.ndarray] = None
    reviews: tuple = ()
    message: str = ""
    details: Mapping = field(default_factory=dict)
