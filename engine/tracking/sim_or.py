"""The simulated operating room: a mobile C-arm, a prone patient and a cannula, tracked.

Room / tracker frame ``S`` and the C-arm's joints: see ``carm_kinematics``. The patient
lies prone, head toward room +x (LPS: L -> +y, P -> +z, S -> +x); the CT point
``ct_center_pre`` (e.g. the volume's centre) lies at ``tracking.sim.ct_center_in_room_mm``.
The patient marker P sits on the pelvis: ``T_S_P = T_S_Pre · inv(T_P_Pre_true)``, where
``T_P_Pre_true`` is where the CT shows the reference frame (given by the stack for the demo
phantom) or else the configured registration. The cannula's true tip and axis are
``cfg.tool``'s as built (a calibration changes what the console believes, not the tool); it
stays where it was put (room frame) until moved. The lab fixtures (calibration phantom,
pivot divot, the table cleared): ``sim_lab``.

Tracked poses: ``T_S_C`` (gantry marker) is placed so that ``T_S_C · T_C_Source`` (config at
construction: the C-arm's nominal) is the *believed* source, which differs from ``true_T_S_Source()`` by the fixed
calibration error (``calibration_error``). Each tracker tick (``rate_hz`` of the injectable
``clock``) reports C, P and T (and the calibration phantom's marker while it is placed) with noise (RMS of the 3D error: ``noise_mm``, ``noise_deg``),
delivered ``latency_s`` later; random single-marker dropouts report "not visible". All of it
is seeded: the same clock readings and commands give the same samples.

Thread safety: commands (``set_carm``, ``move_carm``, ``set_tool_pose``, ...) and truth
queries may come from any thread; ``poll()`` from the owner (the engine thread).
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, replace
from typing import Callable

import numpy as np

from engine.config import Config
from engine.geometry import GeometryError, RigidTransform, perturbed, rotation_about, rotation_between
from engine.tracking.calibration_error import calibration_error_transform
from engine.tracking.carm_kinematics import CArmJoints, CArmKinematics, JOINTS
from engine.tracking.sim_lab import LabFixtures
from engine.tracking.source import PoseSample, TrackingSource

# columns: where LPS's L, P, S axes point in the room (prone, head toward +x)
R_S_LPS = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
_MAX_CATCH_UP_S = 10.0   # a clock jump longer than this skips ticks instead of emitting them


class SimOR(LabFixtures, TrackingSource):
    """Simulated C-arm, patient and cannula markers; a :class:`TrackingSource`. The truth a
    set-up measures (default from ``cfg``, see the module doc; pass an earlier OR's
    :meth:`truth` to keep the same world under a calibrated config): ``T_P_Pre_true`` the
    patient marker's registration (else 150 mm above the CT centre), ``T_C_Source_true`` the
    device's (``cfg.carm.T_C_Source`` times the calibration error), ``tool_true`` the
    cannula's (tip, axis) as built."""

    def __init__(self, cfg: Config, clock: Callable[[], float] = time.monotonic,
                 ct_center_pre=(0.0, 0.0, 0.0), kinematics: CArmKinematics | None = None,
                 T_P_Pre_true: RigidTransform | None = None, T_C_Source_true: RigidTransform | None = None,
                 tool_true=None):
        super().__init__(cfg.tracking.rigid_tol, name="sim")
        sim = cfg.tracking.sim
        self.clock = clock
        self.rate_hz, self.latency_s = sim.rate_hz, sim.latency_s
        self.noise_mm, self.noise_deg = sim.noise_mm, sim.noise_deg
        self.dropout_per_s, self.dropout_s = sim.dropout_per_s, sim.dropout_s
        self.kinematics = kinematics or CArmKinematics(source_to_isocenter_mm=cfg.carm.source_to_isocenter_mm)
        self.markers = (cfg.markers.carm, cfg.markers.patient, cfg.markers.tool)
        self.T_C_Source = cfg.carm.T_C_Source
        self.calibration_error = (self.T_C_Source.inverse() @ T_C_Source_true if T_C_Source_true is not None else
                                  calibration_error_transform(cfg.xray.calibration_error_mm, cfg.carm.sdd_mm,
                                                              self.kinematics.source_to_isocenter_mm, sim.seed))
        self._calibration_error0, self._cfg_sim = self.calibration_error, sim
        c = np.asarray(ct_center_pre, dtype=np.float64)
        self._T_S_Pre0 = RigidTransform.from_rt(R_S_LPS, np.asarray(sim.ct_center_in_room_mm) - R_S_LPS @ c)
        self.T_P_Pre_true = (T_P_Pre_true or cfg.registration.T_P_Pre
                             or RigidTransform.from_translation(-(c + [0.0, 150.0, 60.0])))
        tip, axis = tool_true or (cfg.tool.tip_mm, cfg.tool.n_tool)
        self.tool_tip, self.tool_axis = np.asarray(tip, float), np.asarray(axis, float)
        self._lock = threading.RLock()
        self._rng = np.random.default_rng(sim.seed)
        self._joints = CArmJoints()
        self._offset = RigidTransform.identity()
        self._hidden: set[str] = set()
        self._dropout_until = {m: -np.inf for m in self.markers}
        self._t0: float | None = None
        self._truth: dict[str, RigidTransform] | None = None
        self._k = 0
        self._pending: list[tuple[float, int, str, RigidTransform | None, float]] = []
        self._T_S_T = RigidTransform.identity()
        self._drill_start: np.ndarray | None = None
        self._channels: tuple = ()                 # drilled: ((start, end) CT mm, ...)
        self._init_lab(cfg, sim.seed)
        self.set_tool_pose(c + [0.0, 200.0, 0.0], [0.0, -1.0, 0.0])   # 200 mm above the back, pointing down

    # -- TrackingSource ------------------------------------------------------------------
    def start(self) -> None:
        with self._lock:
            if self._t0 is None:
                self._t0 = self.clock()

    def stop(self) -> None:
        """Stop sampling (a later ``start()`` begins a fresh tick sequence; state is kept)."""
        with self._lock:
            self._pending.clear()
            self._t0, self._k = None, 0

    def poll(self) -> list[PoseSample]:
        """Samples whose delivery time (acquisition + latency) has passed, in order."""
        with self._lock:
            if self._t0 is None:
                return []
            now = self.clock()
            self._advance(now)
            due = [p for p in self._pending if p[0] <= now]
            self._pending = [p for p in self._pending if p[0] > now]
        out = []
        for _, _, marker, T, t in due:
            if T is None:
                out.append(self._not_visible(marker, t, "marker not visible (simulated dropout)", now - t))
            elif (s := self._accept(marker, T.matrix, t, now - t)) is not None:
                out.append(s)
        return out

    def _advance(self, now: float) -> None:
        """Generate every tick acquired up to ``now`` with the state as it is (lock held)."""
        if now - self._tick_time(self._k) > _MAX_CATCH_UP_S:
            skip = int((now - _MAX_CATCH_UP_S - self._t0) * self.rate_hz) - self._k
            self._k += max(0, skip)
            self._set_extra("skipped_ticks", max(0, skip), add=True)
        while (t := self._tick_time(self._k)) <= now:
            if self._truth is None:
                self._truth = self._true_marker_poses()
            truth = self._truth
            drops = self._rng.random(len(self.markers))
            noise = self._rng.standard_normal((len(self.markers), 6))
            for i, m in enumerate(self.markers):
                if drops[i] < self.dropout_per_s / self.rate_hz:
                    self._dropout_until[m] = max(self._dropout_until[m], t + self.dropout_s)
                hidden = m in self._hidden or t < self._dropout_until[m] or (i == 1 and not self._patient_in)
                T = None if hidden else self._noisy(truth[m], noise[i])
                self._pending.append((t + self.latency_s, self._k, m, T, t))
            self._lab_tick(t, self._k)
            self._k += 1

    def _tick_time(self, k: int) -> float:
        return self._t0 + k / self.rate_hz

    def _noisy(self, T: RigidTransform, n: np.ndarray) -> RigidTransform:
        return perturbed(T, n, self.noise_mm, self.noise_deg)   # validated again on delivery

    def _true_marker_poses(self) -> dict[str, RigidTransform]:
        c, p, t = self.markers
        return {c: self._T_S_C(), p: self.T_S_P(), t: self._T_S_T}

    # -- commands (any thread) ----------------------------------------------------------
    def _changing(self):
        """Emit the ticks acquired so far with the old state before a command changes it."""
        if self._t0 is not None:
            self._advance(self.clock())
        self._truth = None                 # the caller changes the state next (lock held)

    def set_carm(self, **joints: float) -> CArmJoints:
        """Set joints by name (orbital, angular, wigwag in °; lift, inout in mm); raises
        CArmLimitError outside the device's range (nothing changes then)."""
        unknown = set(joints) - set(JOINTS)
        if unknown:
            raise ValueError(f"unknown C-arm joint(s): {', '.join(sorted(unknown))}")
        with self._lock:
            j = self.kinematics.limits.check(replace(self._joints, **{k: float(v) for k, v in joints.items()}))
            self._changing()
            self._joints = j
            return j

    def move_carm(self, **deltas: float) -> CArmJoints:
        """Nudge joints by the given amounts, stopping at the limits; returns the joints reached."""
        with self._lock:
            cur = asdict(self._joints)
            target = {k: cur[k] + float(v) for k, v in deltas.items()}
            return self.set_carm(**asdict(self.kinematics.limits.clamp(replace(self._joints, **target))))

    def carm_joints(self) -> CArmJoints:
        with self._lock:
            return self._joints

    def aim_carm(self, direction_pre, through_pre, apply: bool = True) -> CArmJoints:
        """Joints giving a principal ray along ``direction_pre`` (CT frame, source -> detector)
        through the CT point ``through_pre`` (mm), within limits; applied unless ``apply=False``."""
        with self._lock:
            T = self.T_S_Pre()
            j = self.kinematics.solve(T.apply_vector(direction_pre), T @ np.asarray(through_pre, float))
            return self.set_carm(**asdict(j)) if apply else j

    def set_tool_pose(self, tip, direction, frame: str = "pre", roll_deg: float = 0.0) -> RigidTransform:
        """Put the cannula tip at ``tip`` with its drilling axis along ``direction``, both in
        ``frame`` ("pre": CT LPS mm, "P": patient marker, "S": room). Returns ``T_S_T``."""
        with self._lock:
            F = {"pre": self.T_S_Pre(), "P": self.T_S_P(), "S": RigidTransform.identity()}.get(frame)
            if F is None:
                raise ValueError(f"frame must be 'pre', 'P' or 'S', not {frame!r}")
            tip_S, d_S = F @ np.asarray(tip, float), F.apply_vector(np.asarray(direction, float))
            if not (np.all(np.isfinite(tip_S)) and np.linalg.norm(d_S) > 0):
                raise GeometryError("tool pose: tip must be finite and direction non-zero")
            R = rotation_about(d_S, roll_deg) @ rotation_between(self.tool_axis, d_S)
            self._changing()
            self._T_S_T = RigidTransform.from_rt(R, tip_S - R @ self.tool_tip)
            return self._T_S_T

    def nudge_tool(self, translate=(0.0, 0.0, 0.0), rotate_axis=None, rotate_deg: float = 0.0,
                   frame: str = "pre") -> RigidTransform:
        """Move the cannula by ``translate`` (mm) and/or pivot it about its tip by ``rotate_deg``
        about ``rotate_axis`` (both in ``frame``, as for :meth:`set_tool_pose`)."""
        with self._lock:
            F = {"pre": self.T_S_Pre(), "P": self.T_S_P(), "S": RigidTransform.identity()}[frame]
            T = self._T_S_T
            tip_S = T @ self.tool_tip + F.apply_vector(translate)
            R = np.eye(3) if rotate_axis is None else rotation_about(F.apply_vector(rotate_axis), rotate_deg)
            self._changing()
            Rt = R @ T.R
            self._T_S_T = RigidTransform.from_rt(Rt, tip_S - Rt @ self.tool_tip)
            return self._T_S_T

    def set_patient_offset(self, T_offset: RigidTransform) -> None:
        """Move the patient (anatomy and marker together) by ``T_offset`` (room frame)."""
        with self._lock:
            self._changing()
            self._offset = T_offset

    def set_visible(self, marker: str, visible: bool) -> None:
        """Force a marker out of (or back into) the tracker's view, for tests and demos."""
        if marker not in self.markers:
            raise ValueError(f"unknown marker {marker!r}; known: {', '.join(self.markers)}")
        with self._lock:
            self._changing()
            (self._hidden.discard if visible else self._hidden.add)(marker)

    def set_faults(self, noise: bool = True, dropouts: bool = True, calibration_error: bool = True) -> None:
        """Demo toggles: switch tracker noise, marker dropouts and the C-arm calibration error
        off (False) or back to the configured values (True). Any thread."""
        sim = self._cfg_sim
        with self._lock:
            self._changing()
            self.noise_mm, self.noise_deg = (sim.noise_mm, sim.noise_deg) if noise else (0.0, 0.0)
            self.dropout_per_s = sim.dropout_per_s if dropouts else 0.0
            self.calibration_error = self._calibration_error0 if calibration_error else RigidTransform.identity()

    # -- truth (any thread; noise-free, now) --------------------------------------------
    def true_T_S_Source(self) -> RigidTransform:
        """Where X-rays really come from (for the simulated C-arm)."""
        with self._lock:
            return self.kinematics.source_pose(self._joints)

    def believed_T_S_Source(self) -> RigidTransform:
        """What the tracking chain computes: ``T_S_C · T_C_Source`` (noise-free)."""
        return self._T_S_C() @ self.T_C_Source

    def _T_S_C(self) -> RigidTransform:
        return self.true_T_S_Source() @ self.calibration_error.inverse() @ self.T_C_Source.inverse()

    def T_S_Pre(self) -> RigidTransform:
        with self._lock:
            return self._offset @ self._T_S_Pre0

    def T_S_P(self) -> RigidTransform:
        return self.T_S_Pre() @ self.T_P_Pre_true.inverse()

    def T_S_T(self) -> RigidTransform:
        with self._lock:
            return self._T_S_T

    # -- instruments in the beam (for the simulated C-arm) ---------------------------------
    def true_tool_in_ct(self) -> tuple[np.ndarray, np.ndarray]:
        """The cannula's true tip and unit drilling axis in the CT frame (LPS mm)."""
        with self._lock:
            T = self.T_S_Pre().inverse() @ self._T_S_T
            return T @ self.tool_tip, T.apply_vector(self.tool_axis)

    def begin_drilling(self) -> None:
        """The surgeon starts drilling: the channel starts at the tip's true position now."""
        with self._lock:
            self._drill_start = self.true_tool_in_ct()[0]

    def end_drilling(self) -> None:
        """Drilling done: the channel runs from where it started to the tip's true position now."""
        with self._lock:
            start = self._drill_start
            if start is not None:
                tip = self.true_tool_in_ct()[0]
                if np.linalg.norm(tip - start) > 1.0:
                    self._channels = self._channels + ((tuple(start), tuple(tip)),)
                self._drill_start = None

    def instrument_scene(self):
        """What is in the beam besides the patient, at its true pose: the cannula with its
        K-wire, the channels drilled so far, the calibration phantom's spheres when placed,
        and whether the patient is there at all (``engine.xray.instruments``)."""
        from engine.xray.instruments import WIRE_DIAMETER_MM, Channel, InstrumentScene, tool_rods

        with self._lock:
            tip, axis = self.true_tool_in_ct()
            rods = tool_rods(tip, axis) if self.markers[2] not in self._hidden else ()
            channels = tuple(Channel(a, b, WIRE_DIAMETER_MM / 2) for a, b in self._channels)
            return InstrumentScene(rods, channels, self._lab_balls(self.T_S_Pre()), self._patient_in)
