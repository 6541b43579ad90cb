"""Builds the running system from a config: CT, projector, tracking, engine thread, X-ray
source, session and procedure — the same stack for the console, the autopilot, ``record``
and bench.

Construct with :func:`build_stack` (loads the CT: seconds), then ``start()``; ``stop()``
joins every thread. The projector is shared by the live preview and the simulated C-arm
behind one lock (its layout cache is not thread-safe; a shot waits for a preview frame).
The registration has one owner, ``registration`` (engine and procedure read it there); the
plans have one too, ``plans`` (``engine.plan_state``: guidance, side check, live assessment,
simulated OR and exports read them there).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from engine.config import Config
from engine.ct.source import LoadedCT, load_configured_ct
from engine.geometry import RigidTransform, scale_intrinsics
from engine.plan_state import CurrentPlans
from engine.registration_state import CurrentRegistration

if TYPE_CHECKING:
    from engine.drr import Projector
    from engine.procedure import Procedure
    from engine.runtime import Engine
    from engine.session import Session
    from engine.sim_control import SimControl
    from engine.tracking.source import TrackingSource
    from engine.xray.source import XRaySource


@dataclass
class Stack:
    """The running parts. ``sim`` (demo command API) is None unless the OR is simulated."""

    cfg: Config
    ct: Optional[LoadedCT]
    projector: Optional["Projector"]
    tracking: "TrackingSource"
    engine: "Engine"
    xray: "XRaySource"
    session: "Session"
    procedure: "Procedure"
    registration: CurrentRegistration
    sim: Optional["SimControl"] = None
    preview_K: np.ndarray = field(default_factory=lambda: np.eye(3))
    plans: Optional[CurrentPlans] = None
    _started: bool = False
    _detach: Callable[[], None] = lambda: None

    @property
    def sim_truth(self) -> Optional[dict]:
        """The simulated OR's truth (``build_stack(sim_truth=...)`` keeps it in a new stack)."""
        return self.tracking.truth() if self.sim is not None else None

    @property
    def sim_or(self):
        """The simulated OR itself (test rig and autopilot only; the console uses ``sim``)."""
        return self.tracking if self.sim is not None else None

    def start(self) -> None:
        """Start the engine and the procedure; if the X-ray source cannot start (a missing
        folder, a device that does not open), everything started is stopped again and the
        session closed before the error is raised."""
        self._detach = self.procedure.attach(self.engine)
        self.engine.start()
        try:
            self.procedure.start()
        except Exception:
            self.engine.stop()
            self._detach()
            self.session.close()
            raise
        self._started = True

    def apply_calibration(self, section: str, values: dict, record: dict, path=None,
                          command: str = "console") -> Config:
        """Put a set-up measurement in use while running (a wizard's accepted result, the
        autopilot's lab step): ``section`` "carm" with ``{"T_C_Source": RigidTransform}`` or
        "tool" with ``{"tip_mm": xyz[, "n_tool": xyz]}``; ``record`` its facts (``method``
        and the errors); ``path``: save it there as a calibration file too (SOURCE.yaml /
        TOOL.yaml, ``engine.calibration.files``; its header names ``command`` as the writer).
        The engine (preview, tool), the procedure
        (each later shot's poses, the overlays) and ``stack.cfg`` use it from now on; the
        session journals it (``note_calibration``: the file, its SHA-256 — of the values and
        record when not saved —, the values, the record). The simulated OR is not changed: a
        calibration changes what the console believes, not the device. Returns the new
        config. Raises ValueError for another section or values. Any thread."""
        import dataclasses
        import hashlib
        import json

        from engine.calibration.files import base_record, plain, write_calibration_file
        from engine.kinematics import Tool

        if section == "carm" and set(values) == {"T_C_Source"}:
            T = values["T_C_Source"]
            cfg = dataclasses.replace(self.cfg, carm=dataclasses.replace(self.cfg.carm, T_C_Source=T))
        elif section == "tool" and {"tip_mm"} <= set(values) <= {"tip_mm", "n_tool"}:
            tool = {k: tuple(float(x) for x in v) for k, v in values.items()}
            cfg = dataclasses.replace(self.cfg, tool=dataclasses.replace(self.cfg.tool, **tool))
        else:
            raise ValueError(f"apply_calibration: {section!r} with {sorted(values)} is not a carm "
                             f"{{T_C_Source}} or tool {{tip_mm[, n_tool]}} calibration")
        if not record.get("method"):
            raise ValueError("apply_calibration: the record must name its method")
        record = {**base_record(str(record["method"])), **record}     # date and software version
        facts = {"values": plain(values), "record": plain(dict(record))}
        if path is not None:
            what = {"carm": "C-arm source calibration", "tool": "Cannula pivot and spin calibration"}[section]
            path = write_calibration_file(path, section, values, record, what=what, command=command)
            sha = hashlib.sha256(path.read_bytes()).hexdigest()
        else:
            sha = hashlib.sha256(json.dumps({section: facts}, sort_keys=True).encode()).hexdigest()
        if section == "carm":
            self.engine.set_calibration(T_C_Source=cfg.carm.T_C_Source)
        else:
            self.engine.set_calibration(tool=Tool(cfg.tool.tip_mm, cfg.tool.n_tool))
        self.cfg = cfg
        self.procedure.do("_calibration", {"cfg": cfg, "kind": section, "path": "" if path is None else str(path),
                                           "sha256": sha, **facts})
        return cfg

    def stop(self) -> None:
        if not self._started:
            return
        self.procedure.stop()
        self.engine.stop()
        self._detach()
        self.session.close()
        if self.projector is not None:
            self.projector.close()
        self._started = False


def make_preview_renderer(projector, cfg: Config, lock: threading.Lock) -> Callable:
    """``render(T_pre_source, still) -> uint8 image``: full quality at rest, coarse (smaller,
    longer step) while the C-arm moves; displayed as the C-arm monitor would (polarity),
    in the detector frame (the display transform is applied with the frame's labels)."""
    from engine.drr import DisplaySettings, View, to_display

    d = cfg.drr
    K_full = cfg.carm.K(d.preview_px)
    n_coarse = max(16, int(round(d.preview_px * d.coarse_scale)))
    K_coarse = scale_intrinsics(K_full, n_coarse / d.preview_px)
    disp = DisplaySettings(bone_dark=d.bone_dark)

    def render(T_pre_source, still: bool) -> np.ndarray:
        if still:
            view, step = View.create(K_full, d.preview_px, d.preview_px, T_pre_source), d.step_mm
        else:
            view, step = View.create(K_coarse, n_coarse, n_coarse, T_pre_source), d.coarse_step_mm
        with lock:
            raw = projector.render(view, step_mm=step).raw
        return to_display(raw, disp)

    return render


def initial_registration(cfg: Config, session, clock, ct: Optional[LoadedCT] = None) -> CurrentRegistration:
    """The config's registration, or for a resumed session the last one it recorded; with
    ``registration.state: markers`` the one found in the CT's reference frame
    (``ct.registration``, or made now when the CT came without one), *set* on the owner so
    the procedure journals it with its facts (FRE, the marker's hash; or why it failed)."""
    reg = CurrentRegistration.from_config(cfg, clock)
    last = session.registrations[-1] if getattr(session, "registrations", None) else None
    if last is not None:
        T = last.get("T_P_Pre")
        return CurrentRegistration(RigidTransform(np.asarray(T, float)) if T is not None else None,
                                   f"{last.get('method', 'session')} (resumed)", clock)
    if cfg.registration.state == "markers" and ct is not None:
        from engine.marker_registration import register_loaded_ct

        found = ct.registration or register_loaded_ct(cfg, ct.volume)
        reg.set(found.T_P_Pre, found.method, found.details)
    return reg


def simulated_patient_marker(ct: Optional[LoadedCT]) -> Optional[RigidTransform]:
    """The simulated OR's true ``T_P_Pre``: where the CT shows the reference frame, for a CT
    that says so (the built-in phantom's ``meta["reference_frame"]``); else None (the config's)."""
    frame = (ct.volume.meta or {}).get("reference_frame") if ct is not None else None
    return RigidTransform(np.asarray(frame["T_Pre_P"], float)).inverse() if frame else None


def _shared_clock_offset(cfg: Config, tracking):
    """The tracking client's estimate of the sender's clock, for IGTL IMAGE from the same
    host (one PLUS server, one clock); None otherwise."""
    from engine.tracking.igtl_client import IgtlClient

    if cfg.xray.source != "igtl" or not isinstance(tracking, IgtlClient):
        return None
    host = cfg.xray.igtl.server.removeprefix("igtl://").rpartition(":")[0].strip("[]")
    return tracking.clock_offset if host == tracking.host else None


def build_stack(cfg: Config, session_folder: Path | str | None = None, *,
                clock: Callable[[], float] = time.monotonic, resume: bool = False,
                ct: Optional[LoadedCT] = None, sim_truth: Optional[dict] = None) -> Stack:
    """Everything for ``cfg``; ``session_folder`` None makes a new one under ``session.folder``.
    ``resume`` opens an existing session folder instead of creating it. ``clock`` (seconds)
    drives every part, the session's timers included (the autopilot passes a simulated one).
    ``sim_truth``: the simulated OR's truth to keep (``stack.sim_truth`` of the stack this one
    replaces, e.g. after a calibration changed ``cfg``; default: from ``cfg`` and the CT)."""
    from engine.drr import Projector
    from engine.procedure import Procedure
    from engine.procedure_live import midline_x
    from engine.runtime import Engine
    from engine.session import Session, new_session_folder
    from engine.sim_control import SimControl
    from engine.tracking import open_source
    from engine.xray import open_xray_source
    from engine.xray.sim_carm import make_drr_renderer

    from engine import thread_priority

    thread_priority.configure(cfg.threads.background_nice)   # the workers below lower themselves
    ct = ct or load_configured_ct(cfg)
    vol = ct.volume
    folder = Path(session_folder) if session_folder else new_session_folder(cfg)
    ct_hash = None                      # a resumed session's CT is hashed afresh (off this thread)
    if resume:
        session = Session.open(folder, cfg, clock=clock)
    else:
        ct_hash = vol.content_hash()
        session = Session.create(folder, cfg, ct_sha256=ct_hash, clock=clock,
                                 patient=vol.meta.get("patient"), calibration_files=cfg.calibration_paths)
    projector = Projector(vol, backend=cfg.drr.backend, threads=cfg.threads.numba, mode=cfg.drr.mode,
                          step_mm=cfg.drr.step_mm, kvp=cfg.drr.kvp)
    lock = threading.Lock()
    truth = {"T_P_Pre_true": simulated_patient_marker(ct), **(sim_truth or {})}
    tracking = open_source(None, cfg, clock=clock, ct_center_pre=vol.center_lps(), sim_truth=truth)
    plans = CurrentPlans.from_loaded(ct, session, clock)       # a resumed session's own plans
    sim = SimControl(tracking, plans) if cfg.tracking.source == "sim" else None
    registration = initial_registration(cfg, session, clock, ct)
    preview = make_preview_renderer(projector, cfg, lock)
    engine = Engine.from_config(cfg, tracking, renderer=preview, clock=clock, registration=registration)
    shot_render = None
    if cfg.xray.source == "sim":
        base = make_drr_renderer(projector, cfg.xray.photons_per_pixel)

        def shot_render(T, K, w, h, rng, scene=None):
            with lock:
                return base(T, K, w, h, rng, scene)
    xray = open_xray_source(cfg, clock=clock, sim_or=tracking if sim is not None else None, render=shot_render,
                            clock_offset=_shared_clock_offset(cfg, tracking))
    procedure = Procedure(cfg, session, xray, engine.states, registration=registration,
                          midline=midline_x(ct, plans.as_dicts()), clock=clock, ct=ct, ct_hash=ct_hash,
                          target_renderer=lambda T: preview(T, True), plans=plans)
    if sim is not None:
        procedure.subscribe(sim.on_procedure_event)       # the simulated drill follows the workflow
    return Stack(cfg, ct, projector, tracking, engine, xray, session, procedure, registration, sim,
                 cfg.carm.K(cfg.drr.preview_px), plans=plans)
