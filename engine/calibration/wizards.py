"""The set-up wizards' logic, fed live from the running stack: C-arm, cannula, registration.

Each wizard collects what a lab collects — calibration X-rays with the poses frozen at each
exposure, tracked cannula poses while it pivots in a divot and spins about its shaft, the
reference frame's spheres in the CT — fits, and shows its quality *before* anything is used:
only :meth:`accept` puts a result in use (``Stack.apply_calibration`` /
``stack.registration``: journaled by the session, saved as SOURCE.yaml / TOOL.yaml /
REG.yaml in the session folder). The console's dialog paints :meth:`state` and forwards
clicks; it decides nothing. Thread-safe: collection runs on the engine / procedure threads,
``state()`` from any thread (one lock per wizard).

Calibration age and model (:func:`setup_warnings`): a calibration older than
``max_age_days`` or made with another C-arm model than the configured one is a warning.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import numpy as np

from engine.calibration import CalibrationError
from engine.calibration.files import base_record
from engine.geometry import rotation_angles_deg
from engine import thread_priority

MIN_STEP_DEG = 1.5          # a pivot / spin pose is kept when the cannula turned this much since the last
MAX_POSES = 400


def setup_warnings(cfg, max_age_days: float = 30.0, now: Optional[datetime] = None) -> list[str]:
    """One line per calibration in use that is older than ``max_age_days`` or was made with
    another C-arm model than ``cfg.carm.name``."""
    now = now or datetime.now(timezone.utc)
    out = []
    for ref in cfg.calibrations:
        rec = ref.record or {}
        try:
            made = datetime.fromisoformat(str(rec.get("date_utc", "")).replace("Z", "+00:00"))
        except ValueError:
            made = None
        if made is not None:
            age = (now - made).total_seconds() / 86400.0
            if age > max_age_days:
                out.append(f"{ref.section} calibration {Path(ref.path).name} is {age:.0f} days old "
                           f"(older than {max_age_days:g}): recalibrate")
        model = rec.get("c_arm_model")
        if ref.section == "carm" and model and model != cfg.carm.name:
            out.append(f"C-arm calibration {Path(ref.path).name} was made with {model!r}, "
                       f"not the configured {cfg.carm.name!r}")
    return out


@dataclass(frozen=True)
class WizardState:
    """What the dialog shows: ``phase``, ``message`` (the next thing to do), ``progress``
    (numbers while collecting), ``result`` (the fit's figures, None before), ``residuals``
    (name -> value for the plot), ``rows`` (a table: one dict per shot / pose set),
    ``can_accept`` and why not, ``accepted`` (the file written, once)."""

    phase: str
    message: str
    progress: dict = field(default_factory=dict)
    result: Optional[dict] = None
    residuals: dict = field(default_factory=dict)
    rows: tuple = ()
    can_accept: bool = False
    why_not: str = ""
    accepted: Optional[str] = None


class CArmWizard:
    """C-arm source calibration from calibration X-rays of the tracked sphere phantom."""

    def __init__(self, stack, phantom_drawing: dict, min_shots: int = 6):
        from engine.calibration.carm import CalibrationPhantom

        self.stack, self.cfg = stack, stack.cfg
        self.phantom = CalibrationPhantom(np.asarray(phantom_drawing["spheres_mm"], float),
                                          float(phantom_drawing["sphere_diameter_mm"]))
        self.min_shots = int(min_shots)
        self._lock = threading.Lock()
        self._cal = None
        self._rows: list[dict] = []
        self._result = None
        self._accepted: Optional[str] = None
        self._error = ""
        self._unsub = stack.procedure.subscribe(self._on_event)

    def close(self) -> None:
        self._unsub()

    def capture(self) -> None:
        """Expose a calibration X-ray (the simulated C-arm; with a real one take it there)."""
        n = len(self._rows) + 1
        self.stack.procedure.do("capture", {"purpose": "calibration", "calibration": f"{n:02d}"})

    def redo(self) -> None:
        with self._lock:
            self._cal, self._rows, self._result, self._accepted, self._error = None, [], None, None, ""

    def _on_event(self, ev) -> None:
        from engine.calibration.carm import CArmCalibrator
        from engine.procedure_events import ShotEvent

        if not isinstance(ev, ShotEvent) or ev.purpose != "calibration":
            return
        m = self.cfg.markers
        tracker = dict(ev.tracker or {})
        T_S_C, T_S_Cali = tracker.get(m.carm), tracker.get(m.calibration)
        with self._lock:
            name = f"{len(self._rows) + 1:02d}"
            row = {"name": name, "shot": ev.shot_id, "used": False, "rms_px": None, "reason": ""}
            if T_S_C is None or T_S_Cali is None:
                row["reason"] = "the gantry or phantom marker was not tracked at the exposure"
            else:
                from engine.geometry import RigidTransform

                if self._cal is None:
                    self._cal = CArmCalibrator(self.phantom, ev.K,
                                               source_to_isocenter_mm=self.cfg.carm.source_to_isocenter_mm)
                try:
                    fit = self._cal.add_shot(name, np.asarray(ev.image), RigidTransform(T_S_Cali),
                                             RigidTransform(T_S_C))
                    row["reason"] = fit.reason or ""
                except CalibrationError as exc:
                    row["reason"] = exc.reason
            self._rows.append(row)
            self._solve()

    def _solve(self) -> None:
        usable = [r for r in self._rows if not r["reason"]]
        self._result, self._error = None, ""
        if self._cal is None or len(usable) < self.min_shots:
            return
        try:
            res = self._cal.solve()
        except CalibrationError as exc:
            self._error = exc.reason
            return
        self._result = res
        by_name = {s.name: s for s in res.shots} if hasattr(res, "shots") else {}
        for r in self._rows:
            s = by_name.get(r["name"])
            if s is not None:
                r["used"], r["rms_px"] = bool(s.used), (None if s.rms_px is None else round(float(s.rms_px), 3))
                if not s.used and s.reason:
                    r["reason"] = s.reason

    def state(self) -> WizardState:
        with self._lock:
            n_ok = sum(not r["reason"] for r in self._rows)
            rows = tuple(dict(r) for r in self._rows)
            if self._accepted:
                return WizardState("accepted", "C-arm calibration in use", {"shots": len(rows)},
                                   self._summary(), self._res_plot(), rows, False, "accepted", self._accepted)
            if self._result is None:
                msg = (self._error or f"Put the calibration phantom in the beam and take X-rays at different "
                       f"C-arm angles (tilt and roll between shots so that no two spheres overlap): "
                       f"{n_ok} of {self.min_shots} usable")
                return WizardState("collecting", msg, {"shots": len(rows), "usable": n_ok}, None, {}, rows, False,
                                   f"needs {self.min_shots} usable shots")
            return WizardState("fitted", "Check the residuals, then Accept (or take more shots, or Redo)",
                               {"shots": len(rows), "usable": n_ok}, self._summary(), self._res_plot(), rows, True)

    def _summary(self) -> Optional[dict]:
        r = self._result
        if r is None:
            return None
        j = r.to_json()
        return {"rms_px": j["rms_px"], "rms_mm_iso": j["rms_mm_iso"], "std_mm": j.get("std_mm"),
                "std_deg": j.get("std_deg"), "shots_used": j["shots_used"],
                "paper_rms_mm": 1.74}

    def _res_plot(self) -> dict:
        return {r["name"]: r["rms_px"] for r in self._rows if r["rms_px"] is not None}

    def accept(self) -> str:
        """Put the fit in use and save SOURCE.yaml in the session folder; returns its path."""
        with self._lock:
            res = self._result
            if res is None:
                raise CalibrationError("C-arm calibration", "no fit to accept yet")
            j = res.to_json()
            record = base_record("calibrate-carm", source="console wizard", rms_px=j["rms_px"],
                                 rms_mm_iso=j["rms_mm_iso"], shots_used=j["shots_used"],
                                 shots=[r["shot"] for r in self._rows], c_arm_model=self.cfg.carm.name)
        path = Path(self.stack.session.folder) / "SOURCE.yaml"
        self.stack.apply_calibration("carm", {"T_C_Source": res.T_C_Source}, record, path, command="console")
        with self._lock:
            self._accepted = str(path)
        return str(path)


class PivotWizard:
    """Cannula pivot (tip), spin (axis) and divot check from live tracked poses."""

    PHASES = ("pivot", "spin", "check")

    def __init__(self, stack, divot_mm=None, min_step_deg: float = MIN_STEP_DEG):
        from engine.calibration.pivot import PivotCalibrator

        self.stack, self.cfg = stack, stack.cfg
        self.divot_mm = None if divot_mm is None else np.asarray(divot_mm, float)
        self.min_step_deg = float(min_step_deg)
        self._lock = threading.Lock()
        self._pc = PivotCalibrator()
        self._phase = "idle"
        self._last = None
        self._results: dict = {}
        self._accepted: Optional[str] = None
        self._error = ""
        self._unsub = stack.engine.subscribe(self._on_event)

    def close(self) -> None:
        self._unsub()

    def collect(self, phase: Optional[str]) -> None:
        """Start collecting ``phase`` ("pivot" | "spin" | "check"), or stop (None) and fit."""
        with self._lock:
            if phase is not None and phase not in self.PHASES:
                raise ValueError(f"phase must be one of {self.PHASES}")
            done, self._phase, self._last = self._phase, phase or "idle", None
            if phase is None and done in self.PHASES:
                self._fit(done)

    def redo(self) -> None:
        from engine.calibration.pivot import PivotCalibrator

        with self._lock:
            self._pc, self._phase, self._last, self._results, self._accepted, self._error = \
                PivotCalibrator(), "idle", None, {}, None, ""

    def _on_event(self, ev) -> None:
        from engine.events import TrackingEvent

        if not isinstance(ev, TrackingEvent):
            return
        with self._lock:
            if self._phase not in self.PHASES:
                return
            st = self.stack.engine.states
            tool = st.status(self.cfg.markers.tool)
            if tool.state != "ok":
                return
            T = tool.T
            if self._last is not None and float(rotation_angles_deg(self._last.R, T.R[None])[0]) < self.min_step_deg:
                return
            n = len(getattr(self._pc, f"{self._phase}_poses"))
            if n >= MAX_POSES:
                return
            self._last = T
            if self._phase == "pivot":
                self._pc.add_pivot_pose(T)
            elif self._phase == "spin":
                self._pc.add_spin_pose(T)
            else:
                cali = st.status(self.cfg.markers.calibration)
                self._pc.add_check_pose(T, cali.T if cali.state == "ok" else None)

    def _fit(self, phase: str) -> None:
        try:
            if phase == "pivot":
                r = self._pc.pivot()
                self._results["pivot"] = {"tip_mm": [round(float(v), 3) for v in r.tip_mm],
                                          "rms_mm": round(r.rms_mm, 3), "poses": int(r.used.sum()),
                                          "dropped": r.n_dropped, "spread_deg": round(r.spread_deg, 1),
                                          "residuals_mm": [round(float(x), 3) for x in r.residuals_mm[r.used]],
                                          "worst_dropped_mm": (round(float(r.residuals_mm[~r.used].max()), 1)
                                                               if r.n_dropped else None)}
            elif phase == "spin":
                r = self._pc.spin()
                self._results["spin"] = {"n_tool": [round(float(v), 5) for v in r.n_tool],
                                         "rms_deg": round(r.rms_deg, 3), "spread_deg": round(r.spread_deg, 1)}
            elif self.divot_mm is not None and "pivot" in self._results:
                r = self._pc.check(self.divot_mm, self._results["pivot"]["tip_mm"])
                self._results["check"] = {"error_mm": round(r.error_mm, 3), "spread_mm": round(r.spread_mm, 3),
                                          "poses": r.n}
            self._error = ""
        except CalibrationError as exc:
            self._error = exc.reason

    def state(self) -> WizardState:
        with self._lock:
            prog = self._pc.progress()
            res = dict(self._results)
            # the plot: the poses the fit used (the dropped ones' worst is among the numbers)
            plot = {f"{i + 1}": v for i, v in enumerate(res.get("pivot", {}).get("residuals_mm", []))}
            if self._accepted:
                return WizardState("accepted", "Cannula calibration in use", prog, res, plot, (), False,
                                   "accepted", self._accepted)
            if self._phase in self.PHASES:
                what = {"pivot": "Pivot the cannula in the divot: tilt it all round, at least 15°",
                        "spin": "Turn the cannula about its shaft, tip in the divot",
                        "check": "Touch the divot and tilt a little: the error is checked"}[self._phase]
                return WizardState(self._phase, what, prog, res or None, plot, (), False, "collecting")
            ok = "pivot" in res
            msg = self._error or ("Check the RMS and the divot check, then Accept" if ok else
                                  "Start with the pivot: the tip in the divot")
            return WizardState("idle", msg, prog, res or None, plot, (), ok, "" if ok else "needs a pivot fit")

    def accept(self) -> str:
        """Put the tip (and axis, once spun) in use and save TOOL.yaml in the session folder."""
        with self._lock:
            res = dict(self._results)
        if "pivot" not in res:
            raise CalibrationError("cannula calibration", "no pivot fit to accept yet")
        values = {"tip_mm": res["pivot"]["tip_mm"]}
        if "spin" in res:
            values["n_tool"] = res["spin"]["n_tool"]
        record = base_record("calibrate-pivot", source="console wizard", tool=self.cfg.tool.name,
                             pivot_rms_mm=res["pivot"]["rms_mm"], pivot_poses=res["pivot"]["poses"],
                             spin_rms_deg=res.get("spin", {}).get("rms_deg"),
                             check_error_mm=res.get("check", {}).get("error_mm"))
        path = Path(self.stack.session.folder) / "TOOL.yaml"
        self.stack.apply_calibration("tool", values, record, path, command="console")
        with self._lock:
            self._accepted = str(path)
        return str(path)


class RegistrationWizard:
    """The CT-to-patient registration from the reference frame's spheres in the CT."""

    def __init__(self, stack):
        self.stack, self.cfg = stack, stack.cfg
        self._lock = threading.Lock()
        self._found = None
        self._running = False
        self._accepted: Optional[str] = None
        self._thread: Optional[threading.Thread] = None

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join(30.0)

    def find(self) -> None:
        """Look for the frame in the CT (seconds: on a thread of its own)."""
        with self._lock:
            if self._running:
                return
            self._running, self._found = True, None
        self._thread = threading.Thread(target=self._run, name="registration-wizard", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        thread_priority.background()          # yield the cores to the GUI and tracking threads
        from engine.marker_registration import register_loaded_ct

        t0 = time.perf_counter()
        try:
            found = register_loaded_ct(self.cfg, self.stack.ct.volume)
        finally:
            with self._lock:
                self._running = False
        with self._lock:
            self._found = (found, time.perf_counter() - t0)

    def state(self) -> WizardState:
        with self._lock:
            if self._running:
                return WizardState("finding", "Finding the reference frame's spheres in the CT ...")
            cur = self.stack.registration.get()
            if self._found is None:
                msg = (f"In use: {cur.method}" + (f", FRE {cur.details.get('fre_mm'):.3f} mm"
                                                  if cur.details.get("fre_mm") is not None else "")
                       if cur.known else "Not registered: find the reference frame in the CT")
                return WizardState("idle", msg)
            found, secs = self._found
            d = dict(found.details)
            if found.T_P_Pre is None:
                return WizardState("refused", d.get("error", "not found"), {"seconds": round(secs, 2)}, None, {}, (),
                                   False, d.get("error", "not found"))
            spheres = tuple(dict(s) for s in d.get("spheres", ()))
            plot = {str(s.get("marker_index", i)): s.get("residual_mm") for i, s in enumerate(spheres)}
            res = {"fre_mm": d.get("fre_mm"), "spheres": len(spheres), "warnings": list(d.get("warnings", []))}
            if self._accepted:
                return WizardState("accepted", "Registration in use", {}, res, plot, spheres, False, "accepted",
                                   self._accepted)
            return WizardState("found", "Check the residuals per sphere, then Accept", {"seconds": round(secs, 2)},
                               res, plot, spheres, True)

    def accept(self) -> str:
        from engine.calibration.files import write_calibration_file

        with self._lock:
            if self._found is None or self._found[0].T_P_Pre is None:
                raise CalibrationError("registration", "no registration to accept")
            found = self._found[0]
        d = dict(found.details)
        path = Path(self.stack.session.folder) / "REG.yaml"
        write_calibration_file(path, "registration", {"state": "known", "T_P_Pre": found.T_P_Pre},
                               base_record("register-markers", source="console wizard", fre_mm=d.get("fre_mm"),
                                           marker_sha256=d.get("marker_sha256")),
                               what="CT-to-patient registration", command="console")
        self.stack.registration.set(found.T_P_Pre, found.method, {**d, "file": str(path)})
        with self._lock:
            self._accepted = str(path)
        return str(path)


def make_wizards(stack, min_shots: int = 6):
    """The three wizards for ``stack``: ``(carm, pivot, registration)``. The C-arm wizard
    needs the calibration phantom's drawing and the pivot check its divot: the simulated
    lab's fixtures in the demo; with real inputs the C-arm wizard is None (calibrate with
    ``calibrate-carm`` from the phantom's drawing) and the pivot has no divot check."""
    drawing = divot = None
    if stack.sim is not None:
        from engine.tracking.sim_lab import CALI_DIVOT_MM, calibration_phantom

        drawing, divot = calibration_phantom(), CALI_DIVOT_MM
    carm = CArmWizard(stack, drawing, min_shots=min_shots) if drawing is not None else None
    return carm, PivotWizard(stack, divot_mm=divot), RegistrationWizard(stack)


class DemoHand:
    """The demo's lab assistant for the pivot wizard: each :meth:`step` moves the simulated
    cannula as that phase asks (pivot: tilted all round up to 25°; spin: turned ±80° about
    its shaft; check: small tilts in the divot). Seeded, so a demo run repeats."""

    def __init__(self, sim, seed: int = 0):
        self.sim, self.rng, self.phase = sim, np.random.default_rng(seed), None

    def start(self, phase: Optional[str]) -> None:
        """Begin moving for ``phase`` (None: stop): the phantom on the table and the cannula's
        tip in its divot at once, so that the wizard's first pose is already in it."""
        self.phase = phase
        if phase is not None:
            self.sim.place_calibration_phantom()
            self.step()

    def step(self) -> None:
        r = self.rng
        if self.phase == "pivot":
            self.sim.pivot_cannula(float(25 * np.sqrt(r.uniform())), float(r.uniform(0, 360)),
                                   float(r.uniform(-30, 30)))
        elif self.phase == "spin":
            self.sim.pivot_cannula(10.0, 40.0, float(r.uniform(-80, 80)))
        elif self.phase == "check":
            self.sim.pivot_cannula(float(r.uniform(0, 20)), float(r.uniform(0, 360)))
