"""The vocabulary of the S2AI workflow: sides, steps, shot tags, shot records, events, errors.

Plain data shared by :mod:`engine.workflow` (the state machine), :mod:`engine.workflow_counts`
(counts and timers), the session journal and the report. Times are seconds on the workflow's
clock (monotonic, session-relative). Not thread-safe: owned by the procedure thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Optional

SIDES = ("left", "right")
VIEWS = ("ap", "inlet", "teardrop")                     # imaging views, in procedure order
STEPS = VIEWS + ("drill", "verify", "done")
PURPOSES = ("hunting", "verification", "calibration")
BILATERAL_VIEWS = ("ap", "inlet")                        # views that show both sides
PHASES = tuple(f"hunting_{v}" for v in VIEWS) + ("alignment", "drilling", "verification")
VIEW_NAMES = {"ap": "AP", "inlet": "Inlet", "teardrop": "Teardrop", "drill": "Drill",
              "verify": "Verify", "done": "Done"}

# A shot's status for one side it counts under.
PENDING, ACCEPTED, REJECTED, RETAKEN, RECORDED = "pending", "accepted", "rejected", "retaken", "recorded"


class WorkflowError(Exception):
    """An action the workflow refuses now; ``reason`` is one line for the operator."""

    def __init__(self, action: str, reason: str):
        self.action = action
        self.reason = reason
        super().__init__(f"{action}: {reason}")


class Allowed(NamedTuple):
    """Whether an action is allowed now, and why not (``reason`` is "" when it is)."""

    ok: bool
    reason: str = ""


class NamedActions:
    """``accept()``, ``retake(view)``, ... as named forms of ``self.do(action, arg)``; each
    raises WorkflowError(action, reason) when refused. Mixed into Workflow and Session."""

    def do(self, action: str, arg: Optional[str] = None) -> None:
        raise NotImplementedError

    def accept(self):
        self.do("accept")

    def reject(self):
        self.do("reject")

    def retake(self, view: Optional[str] = None):
        """Drop the accepted shot of ``view`` (default: the step's) and hunt it again."""
        self.do("retake", view)

    def back(self):
        self.do("back")

    def next(self):
        self.do("next")

    def start_drilling(self):
        self.do("start_drilling")

    def drilling_done(self):
        self.do("drilling_done")

    def select_side(self, side: str):
        self.do("select_side", side)

    def abandon_side(self, side: Optional[str] = None):
        """Give up a side (default: the active one); its pending shot is rejected."""
        self.do("abandon_side", side)

    def select_view(self, view: str):
        """The C-arm view that verification shots are tagged with (drill/verify/done)."""
        self.do("select_view", view)


@dataclass(frozen=True)
class ShotTag:
    """What an exposure was: the side it was taken for (None: calibration, or no side
    selected), the view (``ap``/``inlet``/``teardrop``; None for calibration) and its purpose
    (``hunting``: acquiring a view; ``verification``: checking the drill; ``calibration``)."""

    side: Optional[str]
    view: Optional[str]
    purpose: str

    def __post_init__(self):
        if self.side not in SIDES + (None,):
            raise ValueError(f"shot side must be one of {SIDES} or None, not {self.side!r}")
        if self.view not in VIEWS + (None,):
            raise ValueError(f"shot view must be one of {VIEWS} or None, not {self.view!r}")
        if self.purpose not in PURPOSES:
            raise ValueError(f"shot purpose must be one of {PURPOSES}, not {self.purpose!r}")

    def to_dict(self) -> dict:
        return {"side": self.side, "view": self.view, "purpose": self.purpose}

    @classmethod
    def from_dict(cls, d: dict) -> "ShotTag":
        return cls(d.get("side"), d.get("view"), d.get("purpose", "hunting"))


@dataclass
class ShotRecord:
    """One exposure as the workflow knows it. ``status`` maps each side the shot counts under
    to its status there (a shared AP/inlet shot counts under both); side-less shots use the
    key None. ``superseded``: rejected because a new exposure came while it was pending."""

    shot_id: str
    tag: ShotTag
    t: float
    exposure_s: float
    step: Optional[str] = None          # the tagged side's step at capture
    status: dict = field(default_factory=dict)
    shared: bool = False
    superseded: bool = False

    @property
    def side_label(self) -> Optional[str]:
        """"left", "right", "both" (a shared shot) or None."""
        sides = [s for s in self.status if s is not None]
        return "both" if len(sides) > 1 else (sides[0] if sides else None)


@dataclass
class SideState:
    """Where one side stands. ``accepted``: view -> shot id; ``pending``: the shot awaiting a
    decision; ``drill``: ``aligning`` | ``drilling``; ``drilled``: a drilling was completed;
    ``carm_view``: the view verification shots are tagged with in drill/verify/done."""

    step: str = "ap"
    accepted: dict = field(default_factory=dict)
    pending: Optional[str] = None
    drill: str = "aligning"
    drilled: bool = False
    carm_view: str = "teardrop"
    started: bool = False
    abandoned: bool = False
    phase_s: dict = field(default_factory=lambda: dict.fromkeys(PHASES, 0.0))

    def first_unaccepted(self) -> str:
        """The first imaging view not accepted yet, else ``drill``."""
        return next((v for v in VIEWS if v not in self.accepted), "drill")

    @property
    def status(self) -> str:
        """``not_started`` | ``in_progress`` | ``done`` | ``abandoned``."""
        if self.abandoned:
            return "abandoned"
        if not self.started:
            return "not_started"
        return "done" if self.step == "done" else "in_progress"


@dataclass(frozen=True)
class WorkflowEvent:
    """A transition. ``kind``: side_selected, shot_captured, shot_superseded, shot_accepted,
    shot_rejected, shot_shared, view_retaken, step_changed, drilling_started, drilling_done,
    side_abandoned, carm_view_selected. ``t``: workflow clock (s)."""

    kind: str
    t: float
    side: Optional[str] = None
    view: Optional[str] = None
    shot_id: Optional[str] = None
    detail: str = ""
