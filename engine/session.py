"""A recorded session: the workflow, every shot on disk, and the journal that makes it durable.

Ordering makes a crash (even SIGKILL) lose nothing that was recorded: a shot's folder is
written completely before its ``capture`` record is journaled, and a decision is journaled
before the workflow applies it. :meth:`Session.open` rebuilds the state by replaying the
journal through a fresh :class:`~engine.workflow.Workflow`; a shot folder the journal does
not mention (the crash fell between the two writes) is still counted from its own metadata.
After a failed write (disk full, I/O error) capture stops with :class:`SessionWriteError`;
what was written stays; reopen the session once the disk is fixed.

Journal records (one JSON object a line; ``seq``, ``t`` = session seconds, ``utc``):
``capture`` {shot, tag, exposure_s[, recovered]}, ``action`` {action, arg},
``assessment`` {side, kind ("achieved" | "predicted"; absent: achieved), max_safe_diameter_mm:
{"60": d, "90": d}[, details]}, ``overlay`` {shot, points},
``registration`` {method, T_P_Pre, details}, ``xray_registration`` {outcome, details} (a
registration from X-rays that set nothing: rejected, refused, cancelled, failed), ``plan`` {side,
entry, target, source, clearance_mm, name, details} (a plan set while running), ``calibration``
{kind, file, sha256, values, record},
``resumed`` {software_version}, ``closed``. Session time runs on ``clock`` (monotonic) and
continues after a resume from the last journaled time (the crash gap is not counted).

Not thread-safe: one thread (the procedure's) calls a session. Patient identity goes to
``patient.json`` only, never to the journal or the log.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Mapping, Optional

import numpy as np

from engine.session_provenance import close_log, file_sha256, open_log, software_version, utc_now
from engine.session_replay import ASSESSMENT_KINDS, SCHEMA, RecordedSession, read_header
from engine.session_store import (JOURNAL_FILE, LOG_FILE, PATIENT_FILE, SESSION_FILE, SHOTS_DIR, Journal,
                                  SessionError, SessionWriteError, atomic_write, check_free_space,
                                  incomplete_shots, make_private_dir, matrix_json, polyline_json,
                                  read_journal, to_json, update_meta, write_shot)
from engine.workflow_model import SIDES, Allowed, NamedActions, ShotRecord, WorkflowError

_DECISION_EVENTS = ("shot_accepted", "shot_rejected", "shot_superseded", "shot_shared", "view_retaken")


def new_session_folder(cfg, when: Optional[datetime] = None) -> Path:
    """A fresh folder for :meth:`Session.create` under the config's ``session.folder``:
    ``YYYYmmddTHHMMSSZ`` (UTC), with ``-2``, ``-3``, ... when taken. Not created here."""
    root = cfg.resolve(cfg.session.folder)
    stamp = (when or datetime.now(timezone.utc)).astimezone(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    path, n = root / stamp, 1
    while path.exists():
        n += 1
        path = root / f"{stamp}-{n}"
    return path


class Session(RecordedSession, NamedActions):
    """Construct with :meth:`create` or :meth:`open`; ``close()`` (or ``with``) when done.
    Attributes besides RecordedSession's: ``capture_stopped`` (the reason, once a write
    failed)."""

    def __init__(self, folder: Path, header: dict, *, readonly: bool, clock: Callable[[], float]):
        super().__init__(folder, header, readonly=readonly, clock=clock)
        self.capture_stopped: Optional[str] = None
        self._journal: Optional[Journal] = None
        self._log = None
        self.workflow.subscribe(self._on_event)

    # -- opening ----------------------------------------------------------------------
    @classmethod
    def create(cls, folder, cfg, *, ct_sha256: Optional[str] = None, calibration_files=(),
               patient: Optional[Mapping] = None, clock=time.monotonic,
               disk_usage=shutil.disk_usage) -> "Session":
        """Start a session in ``folder`` (new or empty; created owner-only). Records the
        software version, the config's and calibration files' SHA-256, the CT's hash and the
        UTC start. Raises SessionError (not enough disk, folder in use, unreadable file)."""
        folder = Path(folder).expanduser()
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            raise SessionError(folder, "exists and is not an empty folder")
        check_free_space(folder, cfg.session.min_free_gb, disk_usage)
        calibration = {}
        for p in calibration_files:
            try:
                calibration[str(p)] = file_sha256(p)
            except OSError as exc:
                raise SessionError(p, f"calibration file unreadable ({exc.strerror or exc})") from None
        header = {"schema": SCHEMA, "session_id": folder.name, "started_utc": utc_now(),
                  "software_version": software_version(), "research_use_only": True,
                  "config": {"path": cfg.source_path, "sha256": cfg.sha256 or None},
                  "calibration_sha256": calibration, "ct_sha256": ct_sha256,
                  "workflow": {"exposure_s": cfg.xray.exposure_s,
                               "share_bilateral_views": cfg.session.share_bilateral_views}}
        try:
            make_private_dir(folder)
            make_private_dir(folder / SHOTS_DIR)
            if patient:
                atomic_write(folder / PATIENT_FILE, to_json(dict(patient)))
            atomic_write(folder / SESSION_FILE, to_json(header))
        except OSError as exc:
            raise SessionWriteError(folder, f"cannot create the session ({exc.strerror or exc})") from None
        s = cls(folder, header, readonly=False, clock=clock)
        s._start_writing()
        s._log.info("session %s started: software %s, config sha256 %s, CT sha256 %s, calibration %s",
                    s.id, header["software_version"], header["config"]["sha256"], ct_sha256, calibration)
        return s

    @classmethod
    def open(cls, folder, cfg=None, *, readonly: bool = False, clock=time.monotonic,
             disk_usage=shutil.disk_usage) -> "Session":
        """Reopen a session: replay its journal, count every shot on disk. ``readonly``
        (reports) changes nothing on disk; otherwise a torn last journal line is cut off,
        unfinished shot folders are removed, shots the journal missed are journaled, and
        recording can go on. Problems found are in ``problems``."""
        folder = Path(folder).expanduser()
        header = read_header(folder)
        if not readonly:
            check_free_space(folder, cfg.session.min_free_gb if cfg else 2.0, disk_usage)
        s = cls(folder, header, readonly=readonly, clock=clock)
        journal = read_journal(folder / JOURNAL_FILE)
        s.problems += journal.problems
        orphans = s._restore(journal.records)
        if not readonly:
            if journal.torn_bytes:
                os.truncate(folder / JOURNAL_FILE, journal.good_size)
            for tmp in incomplete_shots(s.shots_dir):
                shutil.rmtree(tmp, ignore_errors=True)
            s._start_writing()
            for rec in orphans:
                s._write({"type": "capture", **rec, "recovered": True}, s.workflow.shots[rec["shot"]].t)
            s._write({"type": "resumed", "software_version": software_version()})
            for p in s.problems:
                s._log.warning("on resume: %s", p)
        return s

    def _start_writing(self) -> None:
        try:
            self._journal = Journal(self.folder / JOURNAL_FILE)
            self._log = open_log(self.folder / LOG_FILE, self.id)
        except OSError as exc:
            raise SessionWriteError(self.folder, f"cannot open the journal or log ({exc.strerror or exc})") from None

    # -- writing ----------------------------------------------------------------------
    def _write(self, record: dict, t: Optional[float] = None) -> float:
        """Journal one record (fsynced); returns its session time."""
        if self.readonly or self._journal is None:
            raise SessionError(self.folder, "session is open read-only")
        if self.capture_stopped:
            raise SessionWriteError(self.folder, f"capture stopped: {self.capture_stopped}")
        t = self.now() if t is None else t
        try:
            self._journal.append({"seq": self._seq, "t": round(t, 6), "utc": utc_now(), **record})
        except OSError as exc:
            raise self._stop(f"cannot write the journal ({exc.strerror or exc})") from None
        self._seq += 1
        self.last_t = max(self.last_t, t)
        return t

    def _stop(self, reason: str) -> SessionWriteError:
        self.capture_stopped = reason
        self._log.error("capture stopped: %s", reason)
        return SessionWriteError(self.folder, f"capture stopped: {reason}")

    def record_shot(self, image, K, T_P_source=None, tracker_poses: Optional[Mapping] = None, *,
                    flags: Optional[Mapping[str, bool]] = None, timestamps: Optional[Mapping] = None,
                    purpose: Optional[str] = None, view: Optional[str] = None,
                    exposure_s: Optional[float] = None, overlay_uv=None,
                    source_meta: Optional[Mapping] = None) -> ShotRecord:
        """Store an exposure and hand it to the workflow (never refused by the workflow).

        ``image``: 2D array in the detector frame; ``K``: 3x3 intrinsics (px);
        ``T_P_source``: 4x4 (or RigidTransform, or None if unknown) frozen at capture;
        ``tracker_poses``: marker name -> 4x4 or None; ``flags``: e.g. {"moved": bool,
        "stale": bool}; ``timestamps``: any named times; ``purpose``/``view``: override the
        workflow's tag; ``exposure_s``: measured exposure (default: config, an estimate);
        ``overlay_uv``: (N, 2) trajectory polyline in image pixels (detector frame);
        ``source_meta``: facts from the X-ray source (JSON-able; a ``patient`` entry is
        dropped: identity goes through :meth:`check_patient` only).
        Raises SessionWriteError when the disk write fails (capture then stops)."""
        if self.capture_stopped:
            raise SessionWriteError(self.folder, f"capture stopped: {self.capture_stopped}")
        if self.readonly:
            raise SessionError(self.folder, "session is open read-only")
        sid, tag, t = f"{self._next_shot:06d}", self.workflow.tag_for_capture(purpose, view), self.now()
        exp = self.workflow.exposure_s if exposure_s is None else float(exposure_s)
        h, w = np.shape(image)[:2]
        meta = {"schema": "shot/1", "session_id": self.id, "shot_id": sid, "tag": tag.to_dict(),
                "captured_utc": utc_now(), "session_t_s": round(t, 6), "exposure_s": exp,
                "exposure_estimated": exposure_s is None, "width": w, "height": h,
                "K": matrix_json(K, (3, 3), "K"), "T_P_source": matrix_json(T_P_source, (4, 4), "T_P_source"),
                "tracker_poses": {str(k): matrix_json(v, (4, 4), f"tracker pose {k}")
                                  for k, v in (tracker_poses or {}).items()},
                "timestamps": dict(timestamps or {}), "flags": {k: bool(v) for k, v in (flags or {}).items()},
                "decision": None, "overlay_uv": polyline_json(overlay_uv),
                "source": {k: v for k, v in (source_meta or {}).items() if k != "patient"}}
        try:
            write_shot(self.shots_dir, sid, image, meta)
        except OSError as exc:
            raise self._stop(f"cannot write shot {sid} ({exc.strerror or exc})") from None
        self._next_shot += 1
        self.shots_on_disk.append(sid)
        try:
            self._write({"type": "capture", "shot": sid, "tag": tag.to_dict(), "exposure_s": exp}, t)
        finally:        # on disk, so counted, even when the journal write failed
            self._pinned = t
            rec = self.workflow.capture(sid, tag, exp)
            self._pinned = None
        return rec

    def note_registration(self, T_P_Pre, method: str, details: Optional[Mapping] = None) -> None:
        """Journal a registration made while running (``T_P_Pre`` 4x4 or None: unknown),
        with its method and facts (FRE, similarity, the inputs' hashes)."""
        rec = {"type": "registration", "method": str(method),
               "T_P_Pre": matrix_json(T_P_Pre, (4, 4), "T_P_Pre"), "details": dict(details or {})}
        self._write(rec)
        self.registrations.append({k: rec[k] for k in ("method", "T_P_Pre", "details")})
        self._log.info("registration set: method %s", method)

    def note_xray_registration(self, outcome: str, details: Optional[Mapping] = None) -> None:
        """Journal a registration from X-rays that set nothing (``outcome`` rejected | refused
        | cancelled | failed) with its facts; an accepted one is a ``registration`` record."""
        rec = {"type": "xray_registration", "outcome": str(outcome), "details": dict(details or {})}
        self._write(rec)
        self.xray_registrations.append({k: rec[k] for k in ("outcome", "details")})
        self._log.info("registration from X-rays not used: %s", outcome)

    def note_plan(self, record: Mapping) -> None:
        """Journal a plan set while running (``PlanInfo.record()``: side, entry, target,
        source, clearance_mm, name, details); a resumed session starts from the last one."""
        rec = {"type": "plan", **{k: record.get(k) for k in ("side", "entry", "target", "source",
                                                            "clearance_mm", "name", "details")}}
        if rec["side"] not in SIDES:
            raise ValueError(f"side must be one of {SIDES}")
        self._write(rec)
        self.plans[rec["side"]] = {k: v for k, v in rec.items() if k not in ("type", "side")}
        self._log.info("plan set: %s side, source %s", rec["side"], rec["source"])

    def note_calibration(self, kind: str, path, sha256: str, values: Mapping, record: Mapping) -> None:
        """Journal a calibration accepted while running (``kind`` carm | tool | registration):
        the file written, its hash, the values and their record (method, errors, date)."""
        self._write({"type": "calibration", "kind": str(kind), "file": str(path), "sha256": sha256,
                     "values": dict(values), "record": dict(record)})
        self._log.info("calibration accepted: %s (%s)", kind, sha256[:12])

    def check_patient(self, identity: Mapping) -> Optional[str]:
        """Compare an input's patient identity with the session's (``patient.json``, written
        from the first identity seen). Returns a warning — which never quotes the identity —
        when name or ID differ (a wrong patient's image), else None."""
        path = self.folder / PATIENT_FILE
        ident = {k: str(v) for k, v in dict(identity).items()}
        try:
            known = json.loads(path.read_bytes()) if path.exists() else None
        except (OSError, ValueError):
            known = None
        if not isinstance(known, dict):
            try:
                atomic_write(path, to_json(ident))
            except OSError as exc:
                return f"patient identity not kept ({exc.strerror or exc})"
            return None
        differ = [k for k in ("id", "name") if k in known and k in ident and known[k] != ident[k]]
        if differ:
            return (f"the image's patient {' and '.join(differ)} differ from this session's: "
                    "is it this patient's image?")
        return None

    def do(self, action: str, arg: Optional[str] = None) -> None:
        """Journal and apply a workflow action (see Workflow.do); WorkflowError if refused.
        Exposures go through :meth:`record_shot`, never here."""
        if action == "capture":
            raise ValueError("a capture is recorded with record_shot()")
        ok, why = self.workflow.can(action, arg)
        if not ok:
            raise WorkflowError(action, why)
        self._pinned = self._write({"type": "action", "action": action, "arg": arg})
        try:
            self.workflow.do(action, arg)
        finally:
            self._pinned = None

    def allowed_actions(self):
        """Workflow.allowed_actions(); capture shows as refused once capture has stopped."""
        out = self.workflow.allowed_actions()
        if self.capture_stopped:
            out["capture"] = Allowed(False, f"capture stopped: {self.capture_stopped}")
        return out

    def record_assessment(self, side: str, diameters_mm: Mapping, kind: str = "achieved",
                          details: Optional[Mapping] = None) -> None:
        """Journal the maximum safe screw diameter (mm) per screw length (mm) for a side:
        ``kind`` "achieved" (the drilled trajectory: the report's) or "predicted" (the
        cannula's axis at Start drilling); ``details``: JSON-able facts (entry, direction,
        verdict, narrowest depths)."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}")
        if kind not in ASSESSMENT_KINDS:
            raise ValueError(f"kind must be one of {ASSESSMENT_KINDS}")
        d = {str(int(float(k))): round(float(v), 4) for k, v in diameters_mm.items()}
        self._write({"type": "assessment", "side": side, "kind": kind, "max_safe_diameter_mm": d,
                     **({"details": dict(details)} if details else {})})
        (self.assessments if kind == "achieved" else self.predicted_assessments)[side] = d
        if details:
            self.trajectories[kind][side] = dict(details)

    def set_overlay(self, shot_id: str, overlay_uv) -> None:
        """Store the trajectory polyline (image pixels, detector frame) drawn on a shot."""
        pts = polyline_json(overlay_uv)
        try:
            update_meta(self.shots_dir, shot_id, {"overlay_uv": pts})
        except OSError as exc:
            raise self._stop(f"cannot update shot {shot_id} ({exc.strerror or exc})") from None
        self._write({"type": "overlay", "shot": shot_id, "points": len(pts or [])})

    def _on_event(self, ev) -> None:
        """Log each transition; keep each shot's decision in its metadata (best effort:
        the journal is the record)."""
        if self._replaying or self.readonly:
            return
        self._log.info("%s: side=%s view=%s shot=%s %s", ev.kind, ev.side, ev.view, ev.shot_id, ev.detail)
        if ev.kind in _DECISION_EVENTS and ev.shot_id not in self.missing_on_disk:
            rec = self.workflow.shots[ev.shot_id]
            try:
                decision = {str(k): v for k, v in rec.status.items()}
                update_meta(self.shots_dir, ev.shot_id, {"decision": decision, "side": rec.side_label})
            except (OSError, SessionError) as exc:
                self._log.warning("shot %s: decision not written to its metadata (%s)", ev.shot_id, exc)

    def close(self) -> None:
        """Journal ``closed`` and release the files (idempotent)."""
        if self._journal is not None:
            try:
                self._write({"type": "closed"})
                self.closed_cleanly = True
            except SessionError:
                pass
            self._journal.close()
            self._journal = None
            self._log.info("session %s closed", self.id)
            close_log(self._log)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
