"""The autopilot's lab set-up before the procedure, done as a lab does it: the C-arm source
calibration, the cannula's pivot and spin calibration with a divot check, and the CT-marker
registration — each measured in the simulated OR, put in use, and compared with the truth.

1. The table cleared (the patient out: ``SimOR.set_patient_in_beam``), the cannula put aside,
   the calibration phantom on its station at the isocentre (``engine.tracking.sim_lab``).
2. **C-arm**: ``CARM_SHOTS`` exposures (purpose "calibration": counted in no side's views) at
   a 3 x 3 spread of orbital ±30° and angular ±20° settings, each a few degrees off as an
   assistant sets it. A shot's tracked gantry and phantom poses are the ones frozen at its
   exposure (``shot_poses``: medians of the 200 ms before). A shot whose shadows cannot serve
   (cut by the field of view, overlapping) is retaken after a small move. The joint fit of
   ``CArmCalibrator`` gives ``T_C_Source``.
3. **Cannula**: the tip in the phantom's divot, tilted around it up to ``PIVOT_TILT_DEG``
   (pivot), turned ±80° about its shaft (spin), then held at a few tilts for the check
   against the divot's drawn position in the (tracked) phantom's frame. One tracker sample
   per pose, as a wizard records them.
4. The patient back on the table. **Registration**: the one made from the CT's reference
   frame when the CT loaded (``registration.state: markers``), else made now the same way;
   with ``registration.state: unknown`` (the CT's frame is not used: a CT taken without the
   marker) none here — the procedure registers from its first X-rays (``xray_step``).
Each result is put in use (``Stack.apply_calibration``, ``stack.registration``; journaled)
and the operator's tool follows; with ``files_dir`` each is saved there too, as a lab keeps
them (``SOURCE.yaml``, ``TOOL.yaml``, ``REG.yaml``: a config loads them). Errors against the
simulated truth: :mod:`.calibration_truth`.

``LabSetup(op, seed, files_dir).run()`` returns the ``setup`` dict for autopilot.json and
fills ``log``.
The operator must carry its stack (HeadlessOperator, ConsoleOperator). Raises
AutopilotError when a step cannot be done. Runs on the calling thread.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from engine.autopilot.calibration_truth import carm_truth, registration_truth, tool_truth
from engine.autopilot.operator import AutopilotError
from engine.calibration import CalibrationError
from engine.calibration.files import base_record, write_calibration_file
from engine.kinematics import Tool
from engine.tracking.carm_kinematics import CArmJoints

CARM_SHOTS = 9
ORBITAL_DEG, ANGULAR_DEG, JITTER_DEG = (-30.0, 0.0, 30.0), (-20.0, 0.0, 20.0), 3.0
RETAKES = 2
PIVOT_POSES, PIVOT_TILT_DEG = 60, 25.0
SPIN_POSES, SPIN_DEG, SPIN_TILT_DEG = 30, 160.0, 10.0
CHECK_POSES = 10
MOVE_S, SHOT_S, POSE_S = 8.0, 3.0, 0.1      # modelled: a C-arm move, an exposure and look, a tool pose
ASIDE_S = (0.0, -700.0, 1300.0)             # room point where the cannula waits, out of every beam
SOURCE = "simulated OR (autopilot)"


class LabSetup:
    """The set-up on ``op`` (an operator with ``stack``); ``seed`` draws the assistant's jitter."""

    def __init__(self, op, seed: int = 0, files_dir=None):
        self.op, self.stack, self.sim = op, op.stack, op.stack.sim_or
        self.cfg = op.stack.cfg
        self.rng = np.random.default_rng([int(seed), 0x1AB])
        self.dir = None if files_dir is None else Path(files_dir)
        self.files: dict[str, str] = {}
        self.log: list[dict] = []

    def _file(self, kind: str, name: str):
        if self.dir is None:
            return None
        self.dir.mkdir(parents=True, exist_ok=True)
        self.files[kind] = str(self.dir / name)
        return self.dir / name

    def _record(self, event: str, **extra) -> None:
        self.log.append({"t": round(self.op.now(), 3), "event": event, "side": None, "view": "setup", **extra})

    def _snap(self, label: str) -> None:
        """A screenshot when the operator takes them (the console's)."""
        snap = getattr(self.op, "screenshot", None)
        if snap is not None:
            snap("setup", label)

    def run(self) -> dict:
        """The whole set-up; ``wall_s`` in the result is the real time it took."""
        t0, t_sim = time.perf_counter(), self.op.now()
        sim = self.sim
        sim.set_patient_in_beam(False)
        sim.set_tool_pose(ASIDE_S, (0.0, 0.0, -1.0), frame="S")
        sim.place_calibration_phantom()
        try:
            carm = self.carm()
            tool = self.cannula()
        finally:
            sim.remove_calibration_phantom()
            sim.set_tool_pose(ASIDE_S, (0.0, 0.0, -1.0), frame="S")
            sim.set_patient_in_beam(True)
        self.op.elapse(MOVE_S)
        reg = self.registration()
        return {"event": "setup", "carm": carm, "tool": tool, "registration": reg, "files": dict(self.files),
                "simulated_s": round(self.op.now() - t_sim, 3), "wall_s": round(time.perf_counter() - t0, 3)}

    # -- the C-arm -------------------------------------------------------------------------
    def _shoot(self, name: str) -> dict:
        """One calibration exposure: (image, K, T_S_Cali, T_S_C) frozen at it, and its id."""
        from engine.xray.shot_pose import shot_poses

        proc = self.stack.procedure
        before = set(proc.shots)
        proc.do("capture", {"purpose": "calibration", "calibration": name})
        if not proc.wait_until_idle(self.op.wait_s):
            raise AutopilotError("calibration shot: the procedure did not record it in time")
        self.op.elapse(SHOT_S)
        new = sorted(set(proc.shots) - before)
        if not new:
            raise AutopilotError("calibration shot: no shot was recorded")
        ev = proc.shots[new[-1]]
        m = self.cfg.markers
        poses = shot_poses(self.stack.engine.states, ev.t_exposure, self.cfg, [m.calibration])
        return {"id": ev.shot_id, "image": ev.image, "K": ev.K, "T_S_C": poses.T_S_C,
                "T_S_Cali": poses.tracker_poses[m.calibration].T}

    def carm(self) -> dict:
        from engine.calibration.carm import CalibrationPhantom, CArmCalibrator
        from engine.tracking.sim_lab import calibration_phantom

        drawing = calibration_phantom()
        phantom = CalibrationPhantom(np.asarray(drawing["spheres_mm"]), drawing["sphere_diameter_mm"])
        cal, ids = None, []
        grid = [(o, a) for o in ORBITAL_DEG for a in ANGULAR_DEG][:CARM_SHOTS]
        for n, (o, a) in enumerate(grid, start=1):
            name = f"{n:02d}"
            for attempt in range(RETAKES + 1):
                j = np.asarray([o, a]) + self.rng.uniform(-JITTER_DEG, JITTER_DEG, 2) * (1 + attempt)
                self.sim.set_carm(**asdict(CArmJoints(orbital=float(j[0]), angular=float(j[1]))))
                self.op.elapse(MOVE_S)
                shot = self._shoot(name)
                if cal is None:
                    cal = CArmCalibrator(phantom, shot["K"], source_to_isocenter_mm=self.cfg.carm.source_to_isocenter_mm)
                why = "phantom or gantry marker not tracked at the exposure"
                if shot["T_S_C"] is not None and shot["T_S_Cali"] is not None:
                    why = cal.add_shot(name, shot["image"], shot["T_S_Cali"], shot["T_S_C"]).reason
                self._record("calibration_shot", shot=shot["id"], name=name, orbital=round(float(j[0]), 2),
                             angular=round(float(j[1]), 2), usable=why is None, reason=why)
                ids.append(shot["id"])
                if n == 1 and attempt == 0:
                    self._snap("calibration-shot")
                if why is None:
                    break
                cal.remove_shot(name)
        try:
            res = cal.solve()
        except CalibrationError as exc:
            raise AutopilotError(f"C-arm calibration: {exc.reason}") from None
        out = res.to_json()
        record = base_record("calibrate-carm", source=SOURCE, rms_px=out["rms_px"], rms_mm_iso=out["rms_mm_iso"],
                             shots_used=out["shots_used"], shots=ids, c_arm_model=self.cfg.carm.name,
                             image_px=int(res.image_shape[1]))
        self.stack.apply_calibration("carm", {"T_C_Source": res.T_C_Source}, record,
                                     self._file("carm", "SOURCE.yaml"), command="autopilot")
        self._snap("carm-calibrated")
        summary = {"T_C_Source": out["T_C_Source"], "rms_px": out["rms_px"], "rms_mm_iso": out["rms_mm_iso"],
                   "std_mm": out["std_mm"], "std_deg": out["std_deg"], "shots_used": out["shots_used"],
                   "exposures": len(ids), "shot_ids": ids, "shots": out["shots"],
                   "image_px": int(res.image_shape[1])}
        return {**summary, "truth": carm_truth(self.sim, res.T_C_Source, self.cfg.carm,
                                               self.cfg.xray.calibration_error_mm)}

    # -- the cannula -----------------------------------------------------------------------
    def _pose(self):
        self.op.elapse(POSE_S)
        st = self.stack.engine.states
        tool, cali = st.status(self.cfg.markers.tool), st.status(self.cfg.markers.calibration)
        ok = tool.state == "ok" and cali.state == "ok"
        return (tool.T, cali.T) if ok else (None, None)

    def cannula(self) -> dict:
        from engine.calibration.pivot import PivotCalibrator
        from engine.tracking.sim_lab import CALI_DIVOT_MM

        pc = PivotCalibrator()
        for _ in range(PIVOT_POSES):
            tilt = PIVOT_TILT_DEG * np.sqrt(self.rng.uniform())
            self.sim.pivot_tool(tilt, self.rng.uniform(0, 360), self.rng.uniform(-30, 30))
            T, _ = self._pose()
            if T is not None:
                pc.add_pivot_pose(T)
        az = self.rng.uniform(0, 360)
        for spin in np.linspace(-SPIN_DEG / 2, SPIN_DEG / 2, SPIN_POSES):
            self.sim.pivot_tool(SPIN_TILT_DEG, az, spin)
            T, _ = self._pose()
            if T is not None:
                pc.add_spin_pose(T)
        try:
            piv, spin = pc.pivot(), pc.spin()
            for _ in range(CHECK_POSES):
                self.sim.pivot_tool(self.rng.uniform(0, 20), self.rng.uniform(0, 360))
                T, T_cali = self._pose()
                if T is not None:
                    pc.add_check_pose(T, T_cali)
            check = pc.check(CALI_DIVOT_MM, piv.tip_mm)
        except CalibrationError as exc:
            raise AutopilotError(f"cannula calibration: {exc.reason}") from None
        summary = {"tip_mm": [round(float(v), 4) for v in piv.tip_mm],
                   "n_tool": [round(float(v), 6) for v in spin.n_tool],
                   "pivot_rms_mm": round(piv.rms_mm, 4), "pivot_poses": int(piv.used.sum()),
                   "pivot_dropped": piv.n_dropped, "pivot_spread_deg": round(piv.spread_deg, 2),
                   "spin_rms_deg": round(spin.rms_deg, 4), "spin_poses": len(pc.spin_poses),
                   "check_error_mm": round(check.error_mm, 4), "check_spread_mm": round(check.spread_mm, 4),
                   "check_poses": check.n}
        record = base_record("calibrate-pivot", source=SOURCE, tool=self.cfg.tool.name, **{k: summary[k] for k in (
            "pivot_rms_mm", "pivot_poses", "spin_rms_deg", "check_error_mm")})
        self.stack.apply_calibration("tool", {"tip_mm": piv.tip_mm, "n_tool": spin.n_tool}, record,
                                     self._file("tool", "TOOL.yaml"), command="autopilot")
        self.op.tool = Tool(piv.tip_mm, spin.n_tool)
        self._record("cannula_calibrated", **{k: summary[k] for k in ("pivot_rms_mm", "check_error_mm")})
        self._snap("cannula-calibrated")
        return {**summary, "truth": tool_truth(self.sim, piv.tip_mm, spin.n_tool)}

    # -- the registration ------------------------------------------------------------------
    def registration(self) -> dict:
        from engine.marker_registration import register_loaded_ct

        info = self.stack.registration.get()
        if self.cfg.registration.state == "unknown" and not info.known:
            self._record("registered", method="xray", fre_mm=None, deferred=True)
            return {"method": "xray", "made": "in the procedure, from the first side's AP and inlet X-rays "
                                              "(registration.state unknown: the CT's reference frame is not used)",
                    "fre_mm": None, "spheres": None, "marker_sha256": None, "warnings": [], "T_P_Pre": None,
                    "truth": None}
        made = "when the CT loaded"
        if not (info.known and info.method == "markers"):
            found = register_loaded_ct(self.cfg, self.stack.ct.volume)
            info = self.stack.registration.set(found.T_P_Pre, found.method, found.details)
            made = "by the autopilot"
        d = dict(info.details)
        if not info.known:
            raise AutopilotError(f"registration: {d.get('error', 'not known')}")
        path = self._file("registration", "REG.yaml")
        if path is not None:                     # journaled as the registration it is, not again
            write_calibration_file(path, "registration", {"state": "known", "T_P_Pre": info.T_P_Pre},
                                   base_record("register-markers", source=SOURCE, fre_mm=d.get("fre_mm"),
                                               marker_sha256=d.get("marker_sha256")),
                                   what="CT-to-patient registration", command="autopilot")
        self._record("registered", method=info.method, fre_mm=d.get("fre_mm"))
        self._snap("registered")
        return {"method": info.method, "made": made, "fre_mm": d.get("fre_mm"), "spheres": d.get("spheres"),
                "marker_sha256": d.get("marker_sha256"), "warnings": d.get("warnings", []),
                "T_P_Pre": info.T_P_Pre.to_list(),
                "truth": registration_truth(self.sim, info.T_P_Pre, self.stack.ct.plans)}
