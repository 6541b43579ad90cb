"""Mobile C-arm kinematics (Siemens Cios Fusion class): joints -> true source pose, and back.

Room / tracker frame ``S`` (mm): origin on the floor under the middle of the table, +z up,
+x along the table toward its head end, +y = z × x (horizontal, across the table). The
demo patient lies prone, head toward +x, so LPS maps to the room as L -> +y, P -> +z,
S -> +x. The tracker is taken to report in this room frame (a room-registered camera at
the table's foot end); nothing below depends on where its lens is.

The C-arm base stands at the patient's right (room -y); its horizontal arm points along
+y (the patient's left-right axis). Joints, applied base to C in this order:

- ``lift`` (mm): the column moves the arm vertically.
- ``wigwag`` (°): the arm swivels about the vertical column axis (right-handed about +z).
- ``inout`` (mm): the arm slides horizontally along its own axis, toward the patient.
- ``angular`` (°, "propeller"): the C turns about the arm axis (right-handed about it):
  the beam tilts cranial (+) / caudal (-): outlet / inlet.
- ``orbital`` (°): the C slides along its arc, in the plane of the arm axis and the
  vertical: the beam tilts toward the far side of the table (+, patient left) or the base.

At all-zero joints the source is below the table, the beam points up (+z: anterior to
posterior for a prone patient, an AP view), image columns (+x) run toward the patient's
left and rows (+y) toward the feet. The C is modelled isocentric: the orbital and angular
axes meet at the isocentre, ``source_to_isocenter_mm`` along the principal ray.

Limits (class-typical figures for a mobile C-arm of this size: Siemens datasheets give
vertical travel 45 cm, horizontal 20 cm, swivel ±12.5°; orbital widened to ±95° so
lateral views are reachable, angular ±190°). Pure numpy; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from engine.geometry import RigidTransform, rotation_about

Z = np.array([0.0, 0.0, 1.0])


class CArmLimitError(ValueError):
    """A joint setting outside the device's range: ``joint``, ``value``, ``(lo, hi)``."""

    def __init__(self, joint: str, value: float, lo: float, hi: float):
        self.joint, self.value, self.lo, self.hi = joint, value, lo, hi
        super().__init__(f"C-arm {joint} = {value:g} is outside {lo:g}..{hi:g}")


@dataclass(frozen=True)
class CArmJoints:
    """Joint settings: angles in degrees, lift and in/out in mm (see the module docstring)."""

    orbital: float = 0.0
    angular: float = 0.0
    lift: float = 200.0
    wigwag: float = 0.0
    inout: float = 100.0


JOINTS = tuple(f.name for f in fields(CArmJoints))


@dataclass(frozen=True)
class CArmLimits:
    """Inclusive ranges per joint (degrees / mm)."""

    orbital: tuple[float, float] = (-95.0, 95.0)
    angular: tuple[float, float] = (-190.0, 190.0)
    lift: tuple[float, float] = (0.0, 450.0)
    wigwag: tuple[float, float] = (-12.5, 12.5)
    inout: tuple[float, float] = (0.0, 200.0)

    def check(self, j: CArmJoints) -> CArmJoints:
        """Return ``j`` unchanged, or raise CArmLimitError for the first joint out of range."""
        for name in JOINTS:
            lo, hi = getattr(self, name)
            v = getattr(j, name)
            if not (np.isfinite(v) and lo - 1e-9 <= v <= hi + 1e-9):
                raise CArmLimitError(name, v, lo, hi)
        return j

    def clamp(self, j: CArmJoints) -> CArmJoints:
        return replace(j, **{n: float(np.clip(getattr(j, n), *getattr(self, n))) for n in JOINTS})


@dataclass(frozen=True)
class CArmKinematics:
    """Geometry of the mobile C-arm in the room (mm).

    ``iso_home``: the isocentre at lift 0, in/out 0, wig-wag 0 (base at the patient's
    right, so y < 0); ``reach_mm``: horizontal distance from the column axis to the
    isocentre at in/out 0. The defaults put the isocentre at the room point (0, 0, 1000)
    for the default joints (lift 200, in/out 100): the demo's pelvis centre.
    """

    source_to_isocenter_mm: float = 600.0
    iso_home: tuple[float, float, float] = (0.0, -100.0, 800.0)
    reach_mm: float = 800.0
    limits: CArmLimits = field(default_factory=CArmLimits)

    @property
    def column_xy(self) -> np.ndarray:
        h = np.asarray(self.iso_home, dtype=np.float64)
        return h[:2] - np.array([0.0, self.reach_mm])

    def arm_direction(self, wigwag: float) -> np.ndarray:
        return rotation_about(Z, wigwag) @ np.array([0.0, 1.0, 0.0])

    def isocenter(self, j: CArmJoints) -> np.ndarray:
        """Isocentre in the room frame for joints ``j`` (mm)."""
        a = self.arm_direction(j.wigwag)
        c = self.column_xy
        xy = c + (self.reach_mm + j.inout) * a[:2]
        return np.array([xy[0], xy[1], self.iso_home[2] + j.lift])

    def rotation(self, j: CArmJoints) -> np.ndarray:
        """Orientation of the Source frame in the room (columns: image x, image y, beam)."""
        home = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        r_ww = rotation_about(Z, j.wigwag)
        # in the arm's own frame: angular about the arm axis (+y), orbital about -x
        r_local = rotation_about([0.0, 1.0, 0.0], j.angular) @ rotation_about([-1.0, 0.0, 0.0], j.orbital)
        return r_ww @ r_local @ home

    def source_pose(self, j: CArmJoints) -> RigidTransform:
        """True ``T_S_Source`` for joints ``j`` (the limits are not checked here)."""
        R = self.rotation(j)
        iso = self.isocenter(j)
        return RigidTransform.from_rt(R, iso - self.source_to_isocenter_mm * R[:, 2])

    def beam_direction(self, j: CArmJoints) -> np.ndarray:
        return self.rotation(j)[:, 2]

    def inverse(self, T_S_Source: RigidTransform) -> tuple[CArmJoints, float]:
        """The joints whose source pose is ``T_S_Source`` (room mm), and how far (°) its
        roll about the beam is from theirs (0 for a pose the model can make).

        Closed form: the isocentre (``source_to_isocenter_mm`` along the beam) gives
        wig-wag, in/out and lift; the beam in the arm's frame gives orbital (within ±90°)
        and angular. Limits are not checked. A pose off the model (a calibration error, a
        wrong base frame) still gets the joints of its isocentre and beam; its roll
        residual says by how much the rest misses.
        """
        R, t = T_S_Source.R, T_S_Source.t
        ww, inout, lift = self._place(t + self.source_to_isocenter_mm * R[:, 2])
        orbital, angular = self._angles(R[:, 2], ww)
        j = CArmJoints(orbital=orbital, angular=angular, lift=lift, wigwag=ww, inout=inout)
        # the angle from the chord (|R_a - R_b|_F = 2 sqrt(2) sin(angle / 2)): exact near 0,
        # where the trace's arccos loses half the digits
        chord = np.linalg.norm(self.rotation(j) - R) / (2.0 * np.sqrt(2.0))
        return j, float(np.degrees(2.0 * np.arcsin(min(1.0, chord))))

    def solve(self, direction_S, through_S, near: CArmJoints | None = None) -> CArmJoints:
        """Joints whose principal ray runs along ``direction_S`` (source -> detector, room
        frame) through ``through_S`` (room mm), within the limits.

        Closed form when the point can be the isocentre; otherwise the isocentre slides
        along the wanted ray (bounded least squares) and the remaining miss is the ray's
        distance from the reachable set. Raises CArmLimitError when the direction itself
        is out of reach. ``near`` is unused today (the solution within limits is unique).
        """
        d = np.asarray(direction_S, dtype=np.float64)
        d = d / np.linalg.norm(d)
        p = np.asarray(through_S, dtype=np.float64)
        ww, inout, lift = self._place(p)
        lim = self.limits
        ok = lim.wigwag[0] <= ww <= lim.wigwag[1] and lim.inout[0] <= inout <= lim.inout[1] \
            and lim.lift[0] <= lift <= lim.lift[1]
        if not ok:
            ww, inout, lift = self._place_on_ray(p, d)
        orbital, angular = self._angles(d, ww)
        return lim.check(CArmJoints(orbital=orbital, angular=angular, lift=lift, wigwag=ww, inout=inout))

    def _place(self, iso) -> tuple[float, float, float]:
        v = np.asarray(iso[:2]) - self.column_xy
        ww = float(np.degrees(np.arctan2(-v[0], v[1])))
        return ww, float(np.hypot(*v) - self.reach_mm), float(iso[2] - self.iso_home[2])

    def _place_on_ray(self, p, d) -> tuple[float, float, float]:
        from scipy.optimize import least_squares

        lim = self.limits
        lo = [lim.wigwag[0], lim.inout[0], lim.lift[0], -800.0]
        hi = [lim.wigwag[1], lim.inout[1], lim.lift[1], 800.0]

        def resid(x):
            j = CArmJoints(wigwag=x[0], inout=x[1], lift=x[2])
            return (self.isocenter(j) - (p + x[3] * d)) / 10.0

        # a tiny pull toward s = 0 keeps the isocentre near the wanted point when reachable
        x0 = np.clip([0.0, 100.0, 200.0, 0.0], lo, hi)
        sol = least_squares(lambda x: np.append(resid(x), 1e-4 * x[3]), x0, bounds=(lo, hi))
        return float(sol.x[0]), float(sol.x[1]), float(sol.x[2])

    def _angles(self, d, wigwag: float) -> tuple[float, float]:
        # beam in the arm frame = R_y(angular) R_-x(orbital) z = (cos o sin a, sin o, cos o cos a)
        dl = rotation_about(Z, wigwag).T @ d
        orbital = float(np.degrees(np.arcsin(np.clip(dl[1], -1.0, 1.0))))
        angular = float(np.degrees(np.arctan2(dl[0], dl[2])))
        return orbital, angular
