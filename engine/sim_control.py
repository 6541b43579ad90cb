"""The demo's command API on the simulated OR: what the console's demo controls may ask for.

The console never reaches into :class:`~engine.tracking.sim_or.SimOR`; its sliders and keys
send these commands (any thread; the simulated OR locks its own state). The cannula is
placed the way a surgeon describes it: the side, angles from the plan's entry (lateral and
caudal, DESIGN.md's S2AI priors), an offset of the entry point on the dorsal surface, and
the depth along the axis — the geometry is computed here, not in the widget. The lab
fixtures (``engine.tracking.sim_lab``) make every set-up measurement possible in the demo:
the calibration phantom onto its station (the table cleared) for the C-arm calibration, the
cannula pivoted and spun in the phantom's divot for the pivot and spin calibrations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from engine.tracking.carm_kinematics import CArmJoints, CArmLimitError


@dataclass(frozen=True)
class CommandResult:
    """``ok``; ``message`` says why not (e.g. a C-arm joint at its limit)."""

    ok: bool
    message: str = ""


def cannula_direction(side: str, lateral_deg: float, caudal_deg: float) -> np.ndarray:
    """Unit drilling direction in CT LPS for an S2AI cannula: ``lateral_deg`` toward the
    side (LPS +x is the patient's left) from straight anterior (−y), ``caudal_deg`` toward
    the feet (−z)."""
    sgn = 1.0 if side == "left" else -1.0
    lat, cau = np.deg2rad(lateral_deg), np.deg2rad(caudal_deg)
    return np.array([sgn * np.sin(lat) * np.cos(cau), -np.cos(lat) * np.cos(cau), -np.sin(cau)])


class SimControl:
    """Commands for the simulated OR ``sim_or``; ``plans``: the plans' owner
    (``engine.plan_state.CurrentPlans``: the cannula goes to the plan in use now) or a fixed
    mapping side -> {entry, target, ...} (CT mm)."""

    def __init__(self, sim_or, plans=None):
        self._sim = sim_or
        self._plans = plans if hasattr(plans, "as_dicts") else dict(plans or {})
        self._drilling = False
        self._held = (0.0, 0.0)              # the cannula's tilt and azimuth in the divot

    @property
    def plans(self) -> Mapping:
        return self._plans.as_dicts() if hasattr(self._plans, "as_dicts") else self._plans

    def carm_joints(self) -> CArmJoints:
        return self._sim.carm_joints()

    def set_carm(self, **joints: float) -> CommandResult:
        try:
            self._sim.set_carm(**joints)
        except CArmLimitError as exc:
            return CommandResult(False, str(exc))
        return CommandResult(True)

    def place_cannula(self, side: str, lateral_deg: float, caudal_deg: float, entry_dx: float = 0.0,
                      entry_dz: float = 0.0, depth: float = 0.0) -> CommandResult:
        """Put the cannula tip ``depth`` mm along its axis from the side's planned entry
        (shifted ``entry_dx`` laterally and ``entry_dz`` cranially), aimed by the angles."""
        plan = self.plans.get(side)
        if plan is None:
            return CommandResult(False, f"no plan for the {side} side to place the cannula at")
        d = cannula_direction(side, lateral_deg, caudal_deg)
        sgn = 1.0 if side == "left" else -1.0
        entry = np.asarray(plan["entry"], float) + [sgn * entry_dx, 0.0, entry_dz]
        self._sim.set_tool_pose(entry + depth * d, d, frame="pre")
        return CommandResult(True)

    def on_procedure_event(self, ev) -> None:
        """The simulated OR follows the workflow's drilling (subscribed to the procedure):
        the drill's channel starts at "Start drilling" and ends at "Drilling done", so later
        shots show it (``engine.xray.instruments``). Any thread."""
        drilling = getattr(ev, "drilling", None)
        if drilling is None or drilling == self._drilling:
            return
        self._drilling = drilling
        (self._sim.begin_drilling if drilling else self._sim.end_drilling)()

    def set_faults(self, **faults: bool) -> CommandResult:
        self._sim.set_faults(**faults)
        return CommandResult(True)

    # -- the lab fixtures ------------------------------------------------------------------
    def place_calibration_phantom(self, present: bool = True, clear_table: bool = True) -> CommandResult:
        """The C-arm calibration phantom onto its station at the isocentre (with
        ``clear_table`` the patient out of the beam first, as a lab calibrates), or away
        again (``present`` False: the patient back)."""
        if present:
            if clear_table:
                self._sim.set_patient_in_beam(False)
            self._sim.place_calibration_phantom()
        else:
            self._sim.remove_calibration_phantom()
            self._sim.set_patient_in_beam(True)
        return CommandResult(True)

    def set_patient_in_beam(self, present: bool) -> CommandResult:
        self._sim.set_patient_in_beam(present)
        return CommandResult(True)

    def pivot_cannula(self, tilt_deg: float, azimuth_deg: float = 0.0, spin_deg: float = 0.0) -> CommandResult:
        """The cannula's tip in the phantom's divot, tilted ``tilt_deg`` from vertical toward
        ``azimuth_deg`` and turned ``spin_deg`` about its shaft (a pivot calibration's poses)."""
        try:
            self._sim.pivot_tool(tilt_deg, azimuth_deg, spin_deg)
        except ValueError as exc:
            return CommandResult(False, f"{exc}: place the calibration phantom first")
        self._held = (float(tilt_deg), float(azimuth_deg))
        return CommandResult(True)

    def spin_cannula(self, spin_deg: float) -> CommandResult:
        """Turn the cannula ``spin_deg`` about its shaft in the divot, at its last tilt (a spin
        calibration's poses)."""
        return self.pivot_cannula(*self._held, spin_deg)
