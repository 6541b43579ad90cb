"""A shot's poses, per DESIGN.md "Time", on top of the tracking watchdog's pose history.

Each marker's pose is the median over the 200 ms before the exposure (``t_exposure`` on the
console's clock; a source that learns of an exposure late — a DICOM export — has already
subtracted ``xray.latency_s``); ``tracking.state.MarkerStates`` does the window and flags. The rule here: the shot is **moved** if the C-arm or the patient
marker moved more than 0.5 mm / 0.2° within the window, **stale** if either had no fresh
valid pose there. A flagged shot is still stored and counted; it is drawn without an
overlay (``overlay_ok`` False). The tool and any other marker asked for are reported in
``tracker_poses`` but never flag the shot (the cannula moves while the surgeon works).

Call once tracking samples up to ``t_exposure`` have arrived (the tracker's own latency
later). Pure; any thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Iterable, Mapping

from engine.config import Config
from engine.geometry import RigidTransform
from engine.kinematics import anchor_shot
from engine.tracking.state import MarkerStates, ShotPose

WINDOW_S = 0.2


@dataclass(frozen=True, eq=False)
class ShotPoses:
    """Poses frozen at one exposure (``T_a_b``, mm; None where the marker was never seen).

    ``T_P_source``: the shot anchored to the patient marker (``kinematics.anchor_shot``), or
    None without both C-arm and patient poses. ``reasons``: one line per flag, for the UI.
    """

    t_exposure: float
    T_S_C: RigidTransform | None
    T_S_P: RigidTransform | None
    T_P_source: RigidTransform | None
    tracker_poses: Mapping[str, ShotPose]
    moved: bool
    stale: bool
    reasons: tuple[str, ...] = ()

    @property
    def flags(self) -> frozenset[str]:
        return frozenset(n for n, on in (("moved", self.moved), ("stale", self.stale)) if on)

    @property
    def overlay_ok(self) -> bool:
        """Whether the tool may be drawn on this shot: anchored and not flagged."""
        return self.T_P_source is not None and not self.moved and not self.stale


def shot_poses(states: MarkerStates, t_exposure: float, cfg: Config,
               extra_markers: Iterable[str] | None = None, window_s: float = WINDOW_S) -> ShotPoses:
    """Median poses of the C-arm and patient markers (and ``extra_markers``, by default the
    tool) over ``[t - window_s, t]``, flagged per the rule above."""
    carm, patient = cfg.markers.carm, cfg.markers.patient
    extra = [cfg.markers.tool] if extra_markers is None else list(extra_markers)
    names = [carm, patient] + [m for m in extra if m not in (carm, patient)]
    poses = {m: states.pose_at_exposure(m, t_exposure, window_s=window_s) for m in names}
    reasons = []
    for m in (carm, patient):
        p = poses[m]
        if p.T is None:
            reasons.append(f"{m}: no pose before the exposure")
        elif p.stale:
            reasons.append(f"{m}: stale in the {window_s * 1000:.0f} ms before the exposure "
                           f"({p.n_samples} samples)")
        if p.moved:
            reasons.append(f"{m}: moved {p.motion_mm:.2f} mm / {p.motion_deg:.2f}° "
                           f"in the {window_s * 1000:.0f} ms before the exposure")
    rule = (poses[carm], poses[patient])
    T_S_C, T_S_P = rule[0].T, rule[1].T
    T_P_source = None
    if T_S_C is not None and T_S_P is not None:
        T_P_source = anchor_shot(T_S_P, T_S_C, cfg.carm.T_C_Source)
    return ShotPoses(
        t_exposure=float(t_exposure), T_S_C=T_S_C, T_S_P=T_S_P, T_P_source=T_P_source,
        tracker_poses=MappingProxyType(poses),
        moved=any(p.moved for p in rule),
        stale=any(p.stale or p.T is None for p in rule),
        reasons=tuple(reasons))
