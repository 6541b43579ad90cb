"""Ground truth of a small OR for the peers: a patient marker at rest and a C-arm that holds,
then turns, then holds again (as a radiographer moves it between shots), on the real
monotonic clock. Poses are ``T_S_<marker>`` in the tracker frame, mm."""

from __future__ import annotations

import numpy as np

from engine.geometry import RigidTransform, look_at, rotation_about

ISO_S = np.array([0.0, 0.0, 1000.0])          # the isocentre, tracker frame


class ORTruth:
    """``carm(t)``, ``patient()``, ``tool()`` at monotonic time ``t``; holds of ``hold_s``
    separated by moves of ``move_s`` turning the C-arm ``step_deg`` about the isocentre."""

    def __init__(self, T_C_Source: RigidTransform, t0: float, hold_s=2.0, move_s=1.0, step_deg=12.0,
                 source_to_iso_mm=600.0):
        self.T_C_Source, self.t0 = T_C_Source, float(t0)
        self.hold_s, self.move_s, self.step_deg = hold_s, move_s, step_deg
        self.base_source = look_at(ISO_S - [0, 0, source_to_iso_mm], ISO_S, up_hint=[1, 0, 0])
        self.T_S_P = RigidTransform.from_rt(rotation_about([0.2, 1.0, 0.1], 20.0), ISO_S + [30.0, -40.0, 120.0])
        self.T_S_T = RigidTransform.from_rt(rotation_about([1, 0, 0], 35.0), ISO_S + [60.0, 10.0, 250.0])

    def angle(self, t: float) -> float:
        """C-arm orbital angle (deg) at time t: a staircase with linear ramps."""
        period = self.hold_s + self.move_s
        k, r = divmod(max(0.0, t - self.t0), period)
        frac = 0.0 if r < self.hold_s else (r - self.hold_s) / self.move_s
        return self.step_deg * (k + frac)

    def hold_middle(self, i: int) -> float:
        """Monotonic time in the middle of the i-th hold."""
        return self.t0 + i * (self.hold_s + self.move_s) + self.hold_s / 2

    def source(self, t: float) -> RigidTransform:
        R = rotation_about([0, 1, 0], self.angle(t))
        turn = RigidTransform.from_rt(R, ISO_S - R @ ISO_S)            # about the isocentre
        return turn @ self.base_source

    def carm(self, t: float) -> RigidTransform:
        return self.source(t) @ self.T_C_Source.inverse()

    def T_P_source(self, t: float) -> RigidTransform:
        return self.T_S_P.inverse() @ self.source(t)

    def fiducials_P(self) -> np.ndarray:
        """Points near the isocentre, in the patient-marker frame, that the C-arm's images show."""
        pts_S = ISO_S + np.array([[0, 0, 0], [40, 0, 0], [0, 30, 0], [-25, -35, 10], [15, 45, -20]], float)
        return self.T_S_P.inverse() @ pts_S
