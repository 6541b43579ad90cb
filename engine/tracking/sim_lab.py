"""The simulated OR's lab fixtures, so each set-up measurement can be run in the demo.

- **The C-arm calibration phantom**: four aluminium spheres of 11.5 mm
  (``engine.calibration.synthetic.CALI_SPHERES_MM``, asymmetric and non-coplanar) on a plate
  tracked as ``markers.calibration`` (``CaliToTracker``); its frame ``Cali`` is the spheres'
  frame. Placed (:meth:`LabFixtures.place_calibration_phantom`), the tracker reports its
  marker with the same noise, latency and dropouts as the others (from a random stream of
  its own, so the other markers' samples stay as they were) and the simulated X-rays show
  its spheres (``InstrumentScene.balls``). :func:`calibration_phantom` is its drawing.
- **The pivot divot**: a cone in the phantom's plate at ``CALI_DIVOT_MM`` (frame Cali, from
  the drawing, so a divot check has a known position). :meth:`LabFixtures.pivot_tool` puts
  the cannula's true tip in it, tilted and spun as asked.
- **The table cleared**: :meth:`LabFixtures.set_patient_in_beam` ``(False)`` takes the
  patient out (a lab calibrates before the patient is brought in): shots show no patient and
  the patient marker is not visible.

A mixin of :class:`~engine.tracking.sim_or.SimOR` (it uses the OR's lock, clock, noise and
``set_tool_pose``); commands from any thread. Room frame ``S`` mm, degrees.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from engine.calibration.synthetic import CALI_SPHERE_DIAMETER_MM, CALI_SPHERES_MM
from engine.geometry import RigidTransform, rotation_about, rotation_between
from engine.tracking.carm_kinematics import CArmJoints

CALI_DIVOT_MM = (20.0, 25.0, -25.0)      # below the spheres' centroid, in the plate
SPHERE_MATERIAL = "aluminium"
SPHERE_DENSITY = 2.70                    # g/cm³
# where a lab puts the phantom when not told: its spheres' centroid at the room point the
# C-arm's isocentre has at its default joints (the pelvis centre when the patient is in),
# the plate tilted 10° so that no two spheres line up with a vertical beam
STATION_TILT = ((1.0, 0.4, 0.0), 10.0)


def calibration_phantom() -> dict:
    """The phantom's drawing: ``phantom.json``'s geometry for ``calibrate-carm`` (spheres in
    Cali, diameter) plus the divot position and the spheres' material."""
    return {"spheres_mm": [list(p) for p in CALI_SPHERES_MM], "sphere_diameter_mm": CALI_SPHERE_DIAMETER_MM,
            "divot_mm": list(CALI_DIVOT_MM), "material": SPHERE_MATERIAL, "density_g_cm3": SPHERE_DENSITY}


class LabFixtures:
    """The fixtures' state and commands; :class:`SimOR` calls :meth:`_init_lab` and
    :meth:`_lab_tick` (lock held) and asks :meth:`_lab_balls` for the X-ray scene."""

    def _init_lab(self, cfg, seed: int) -> None:
        self.cali_marker = cfg.markers.calibration
        self._T_S_Cali: Optional[RigidTransform] = None
        self._patient_in = True
        self._lab_rng = np.random.default_rng([int(seed), 0xCA11B])
        self._cali_dropout_until = -np.inf

    # -- commands (any thread) -------------------------------------------------------------
    def place_calibration_phantom(self, T_S_Cali: Optional[RigidTransform] = None) -> RigidTransform:
        """Put the phantom at ``T_S_Cali`` (room frame; default: the station, see
        ``STATION_TILT``); from now on it is tracked and in the beam. Returns its pose."""
        if T_S_Cali is None:
            axis, deg = STATION_TILT
            R = rotation_about(axis, deg)
            iso = self.kinematics.isocenter(CArmJoints())
            T_S_Cali = RigidTransform.from_rt(R, iso - R @ np.mean(CALI_SPHERES_MM, axis=0))
        with self._lock:
            self._changing()
            self._T_S_Cali = T_S_Cali
            return T_S_Cali

    def remove_calibration_phantom(self) -> None:
        with self._lock:
            self._changing()
            self._T_S_Cali = None

    def set_patient_in_beam(self, present: bool) -> None:
        """``False``: the patient is not on the table (no patient in the shots, its marker
        not visible); ``True``: back in place, where it was."""
        with self._lock:
            self._changing()
            self._patient_in = bool(present)

    @property
    def patient_in_beam(self) -> bool:
        with self._lock:
            return self._patient_in

    def true_T_S_Cali(self) -> Optional[RigidTransform]:
        """The phantom's true pose (None when not placed)."""
        with self._lock:
            return self._T_S_Cali

    def divot_S(self) -> np.ndarray:
        """The divot's true position in the room (mm); ValueError without the phantom."""
        with self._lock:
            if self._T_S_Cali is None:
                raise ValueError("the calibration phantom (with the pivot divot) is not placed")
            return self._T_S_Cali @ np.asarray(CALI_DIVOT_MM, dtype=np.float64)

    def pivot_tool(self, tilt_deg: float, azimuth_deg: float = 0.0, spin_deg: float = 0.0) -> RigidTransform:
        """The cannula's tip in the divot, held as a hand holds it: drilling axis straight down
        (room -z) with the marker's roll fixed, turned ``spin_deg`` about the shaft, then tilted
        ``tilt_deg`` about the horizontal axis at ``azimuth_deg`` (from room +x about +z).
        Returns the true ``T_S_T``."""
        down = np.array([0.0, 0.0, -1.0])
        az = np.radians(azimuth_deg)
        R = (rotation_about([np.cos(az), np.sin(az), 0.0], float(tilt_deg)) @ rotation_about(down, float(spin_deg))
             @ rotation_between(self.tool_axis, down))
        with self._lock:
            tip = self.divot_S()
            self._changing()
            self._T_S_T = RigidTransform.from_rt(R, tip - R @ self.tool_tip)
            return self._T_S_T

    # -- the truth the set-up measures (any thread) ----------------------------------------
    def true_T_C_Source(self) -> RigidTransform:
        """The device's true ``T_C_Source`` (what a perfect C-arm calibration finds)."""
        return self.T_C_Source @ self.calibration_error

    def truth(self) -> dict:
        """This OR's truth as ``SimOR`` keyword arguments: a stack rebuilt on a calibrated
        config passes it (``build_stack(sim_truth=...)``) so the world stays the same."""
        return {"T_P_Pre_true": self.T_P_Pre_true, "T_C_Source_true": self.T_C_Source @ self._calibration_error0,
                "tool_true": (tuple(self.tool_tip), tuple(self.tool_axis))}

    # -- for SimOR (lock held) -------------------------------------------------------------
    def _lab_tick(self, t: float, k: int) -> None:
        """The calibration marker's sample of tick ``k`` (acquired at ``t``), when placed."""
        if self._T_S_Cali is None:
            return
        drop, noise = self._lab_rng.random(), self._lab_rng.standard_normal(6)
        if drop < self.dropout_per_s / self.rate_hz:
            self._cali_dropout_until = max(self._cali_dropout_until, t + self.dropout_s)
        hidden = self.cali_marker in self._hidden or t < self._cali_dropout_until
        T = None if hidden else self._noisy(self._T_S_Cali, noise)
        self._pending.append((t + self.latency_s, k, self.cali_marker, T, t))

    def _lab_balls(self, T_S_Pre: RigidTransform) -> tuple:
        """The phantom's spheres in the CT frame (``engine.xray.instruments.Ball``)."""
        from engine.xray.instruments import Ball

        if self._T_S_Cali is None:
            return ()
        centres = (T_S_Pre.inverse() @ self._T_S_Cali) @ np.asarray(CALI_SPHERES_MM, dtype=np.float64)
        r = CALI_SPHERE_DIAMETER_MM / 2.0
        return tuple(Ball(tuple(c), r, SPHERE_MATERIAL, SPHERE_DENSITY) for c in centres)
