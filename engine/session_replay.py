"""Reading a session back: its header, the journal replayed through a fresh workflow, and
every shot on disk counted.

:class:`RecordedSession` is the read side that :class:`engine.session.Session` builds on
(reports use it read-only through ``Session.open(folder, readonly=True)``). Replay rules:
- each journal record is applied at its journaled time, so timers come out as they ran;
- a record that cannot be applied (a corrupted line before it was skipped, say) is
  reported in ``problems`` and skipped, never fatal;
- a shot folder the journal does not mention (a crash between writing the shot and
  journaling it) is counted from its own metadata and enters the workflow as the capture
  it was; a journaled shot missing on disk is reported and still counted.
So the distinct shots counted always include every shot on disk. One thread.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Optional

from engine.session_store import SESSION_FILE, SHOTS_DIR, SessionError, list_shot_ids, read_meta
from engine.workflow import Workflow
from engine.workflow_model import ShotTag, WorkflowError

SCHEMA = "session/1"
ASSESSMENT_KINDS = ("achieved", "predicted")     # the drilled trajectory; the cannula at Start drilling


def read_header(folder: Path) -> dict:
    """The session header (``session.json``); SessionError when ``folder`` is not a session."""
    if not folder.is_dir():
        raise SessionError(folder, "no such session folder")
    try:
        header = json.loads((folder / SESSION_FILE).read_bytes())
    except FileNotFoundError:
        try:
            inner = sorted(p for p in folder.iterdir() if (p / SESSION_FILE).is_file())[:3]
        except OSError:
            inner = []
        hint = f"; the session in it: {', '.join(map(str, inner))}" if inner else ""   # an autopilot's DIR
        raise SessionError(folder, f"not a session folder (no {SESSION_FILE}){hint}") from None
    except (OSError, ValueError) as exc:
        raise SessionError(folder, f"{SESSION_FILE} unreadable ({exc})") from None
    if not isinstance(header, dict) or header.get("schema") != SCHEMA:
        raise SessionError(folder, f"{SESSION_FILE} is not a session header ({SCHEMA})")
    _check_workflow_settings(folder, header.get("workflow", {}))
    return header


def _check_workflow_settings(folder: Path, wf) -> None:
    """The header's ``workflow`` settings, which the replay builds its Workflow from."""
    where = f"{SESSION_FILE}: workflow"
    if not isinstance(wf, dict):
        raise SessionError(folder, f"{where} must be an object, got {type(wf).__name__}")
    exp = wf.get("exposure_s", 0.1)
    if isinstance(exp, bool) or not isinstance(exp, (int, float)) or not 0 < exp < 1e4:
        raise SessionError(folder, f"{where}.exposure_s must be a positive number of seconds, "
                                   f"got {exp!r}")
    if not isinstance(wf.get("share_bilateral_views", True), bool):
        raise SessionError(folder, f"{where}.share_bilateral_views must be true or false")


class RecordedSession:
    """A session's state as recorded: ``workflow``, ``assessments`` (side -> {"60": mm, ...}: the
    achieved trajectory's), ``predicted_assessments`` (likewise, at Start drilling),
    ``shots_on_disk``, ``missing_on_disk``, ``problems``, ``last_t`` (last journaled time)."""

    def __init__(self, folder: Path, header: dict, *, readonly: bool, clock: Callable[[], float]):
        self.folder, self.header, self.readonly = folder, header, readonly
        self.id = str(header.get("session_id", folder.name))
        self.problems: list[str] = []
        self.assessments: dict[str, dict[str, float]] = {}
        self.predicted_assessments: dict[str, dict[str, float]] = {}
        self.registrations: list[dict] = []      # registrations made while running, in order
        self.xray_registrations: list[dict] = []  # registrations from X-rays that set nothing
        self.calibrations: list[dict] = []       # calibrations accepted while running, in order
        self.plans: dict[str, dict] = {}         # side -> the last plan set while running ("plan" record)
        # kind ("achieved" | "predicted") -> side -> the assessed trajectory's facts (entry_mm, direction, ...)
        self.trajectories: dict[str, dict[str, dict]] = {k: {} for k in ASSESSMENT_KINDS}
        self.shots_on_disk: list[str] = []
        self.missing_on_disk: list[str] = []
        self.closed_cleanly = False
        self.last_t = 0.0
        self._clock, self._clock0, self._t_base, self._pinned = clock, clock(), 0.0, None
        self._seq, self._next_shot, self._replaying = 1, 1, False
        wf = header.get("workflow", {})
        self.workflow = Workflow(exposure_s=wf.get("exposure_s", 0.1),
                                 share_bilateral_views=wf.get("share_bilateral_views", True), clock=self.now)

    @property
    def shots_dir(self) -> Path:
        return self.folder / SHOTS_DIR

    def now(self) -> float:
        """Session time in seconds: the journaled time while a record is applied, else the
        last journaled time of the previous run plus the clock's time since opening."""
        if self._pinned is not None:
            return self._pinned
        return self._t_base + max(0.0, self._clock() - self._clock0)

    def _restore(self, records) -> list[dict]:
        """Replay the journal and count the disk; returns capture records for the shots
        the journal missed (to be journaled when the session goes on writing)."""
        self._replaying = True
        try:
            for n, rec in records:
                try:
                    self._apply(rec)
                except (WorkflowError, ValueError, KeyError, TypeError) as exc:
                    self.problems.append(f"journal line {n}: {rec.get('type')} record not replayed ({exc})")
            orphans = self._count_disk()
        finally:
            self._replaying, self._pinned = False, None
        self._t_base, self._clock0 = self.last_t, self._clock()
        return orphans

    def _apply(self, rec: dict) -> None:
        """Replay one journal record at its journaled time."""
        self._pinned = t = float(rec.get("t", self.last_t))
        self.last_t = max(self.last_t, t)
        self._seq = max(self._seq, int(rec.get("seq", 0)) + 1)
        kind = rec["type"]
        if kind == "capture":
            self._next_shot = max(self._next_shot, int(rec["shot"]) + 1)
            self.workflow.capture(rec["shot"], ShotTag.from_dict(rec["tag"]), rec.get("exposure_s"))
        elif kind == "action":
            self.workflow.do(rec["action"], rec.get("arg"))
        elif kind == "assessment":
            which = rec.get("kind", "achieved")
            if which not in ASSESSMENT_KINDS:
                raise ValueError(f"unknown assessment kind {which!r}")
            into = self.assessments if which == "achieved" else self.predicted_assessments
            into[rec["side"]] = {str(k): float(v) for k, v in rec["max_safe_diameter_mm"].items()}
            if rec.get("details"):
                self.trajectories[which][rec["side"]] = dict(rec["details"])
        elif kind == "calibration":
            self.calibrations.append({k: rec.get(k) for k in ("t", "utc", "kind", "file", "sha256", "record")})
        elif kind == "registration":
            self.registrations.append({k: rec.get(k) for k in ("t", "utc", "method", "T_P_Pre", "details")})
        elif kind == "xray_registration":
            self.xray_registrations.append({k: rec.get(k) for k in ("t", "utc", "outcome", "details")})
        elif kind == "plan":
            if rec["side"] not in ("left", "right"):
                raise ValueError(f"plan for side {rec['side']!r}")
            self.plans[rec["side"]] = {k: rec.get(k) for k in ("entry", "target", "source", "clearance_mm",
                                                               "name", "details")}
        elif kind in ("overlay", "resumed", "closed"):
            self.closed_cleanly = kind == "closed"
        else:
            raise ValueError(f"unknown record type {kind!r}")

    def _count_disk(self) -> list[dict]:
        self.shots_on_disk = list_shot_ids(self.shots_dir)
        orphans = []
        for sid in self.shots_on_disk:
            self._next_shot = max(self._next_shot, int(sid) + 1)
            if sid in self.workflow.shots:
                continue
            exposure: Optional[float] = None
            try:
                meta = read_meta(self.shots_dir, sid)
                tag, exposure = ShotTag.from_dict(meta["tag"]), meta.get("exposure_s")
            except (SessionError, ValueError, KeyError, TypeError, AttributeError) as exc:
                tag = ShotTag(None, None, "hunting")
                self.problems.append(f"shot {sid}: metadata unusable ({exc}); counted without a side")
            self._pinned = self.last_t
            rec = self.workflow.capture(sid, tag, exposure)
            self.problems.append(f"shot {sid} is on disk but not in the journal: "
                                 "counted from its own metadata")
            orphans.append({"shot": sid, "tag": tag.to_dict(), "exposure_s": rec.exposure_s})
        on_disk = set(self.shots_on_disk)
        self.missing_on_disk = [sid for sid in self.workflow.shots if sid not in on_disk]
        self.problems += [f"shot {sid} is in the journal but missing on disk (still counted)"
                          for sid in self.missing_on_disk]
        return orphans
