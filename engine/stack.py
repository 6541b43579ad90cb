"""Builds the running system from a config: CT, projector, tracking, engine thread, X-ray
source, session and procedure — the same stack for the console, the autopilot and bench.

Construct with :func:`build_stack` (loads the CT: seconds), then ``start()``; ``stop()``
joins every thread. The projector is shared by the live preview and the simulated C-arm
behind one lock (its layout cache is not thread-safe; a shot waits for a preview frame).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from engine.config import Config
from engine.ct.source import LoadedCT, load_configured_ct
from engine.geometry import scale_intrinsics


@dataclass
class Stack:
    cfg: Config
    ct: Optional[LoadedCT]
    projector: object
    tracking: object
    engine: object
    xray: object
    session: object
    procedure: object
    sim_or: object = None
    preview_K: np.ndarray = field(default_factory=lambda: np.eye(3))
    _started: bool = False

    def start(self) -> None:
        self.engine.start()
        self.procedure.start()
        self._started = True

    def stop(self) -> None:
        if not self._started:
            return
        self.procedure.stop()
        self.engine.stop()
        self.session.close()
        if self.projector is not None:
            self.projector.close()
        self._started = False


def make_preview_renderer(projector, cfg: Config, lock: threading.Lock) -> Callable:
    """``render(T_pre_source, still) -> uint8 image``: full quality at rest, coarse (smaller,
    longer step) while the C-arm moves; displayed as the C-arm monitor would (polarity)."""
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


def build_stack(cfg: Config, session_folder: Path | str | None = None, *,
                clock: Callable[[], float] = time.monotonic, resume: bool = False,
                ct: Optional[LoadedCT] = None) -> Stack:
    """Everything for ``cfg``; ``session_folder`` None makes a new one under ``session.folder``.
    ``resume`` opens an existing session folder instead of creating it. ``clock`` (seconds)
    drives every part, the session's timers included (the autopilot passes a simulated one)."""
    from engine.drr import Projector
    from engine.procedure import Procedure
    from engine.runtime import Engine
    from engine.session import Session, new_session_folder
    from engine.tracking import open_source
    from engine.xray import open_xray_source
    from engine.xray.sim_carm import make_drr_renderer

    ct = ct or load_configured_ct(cfg)
    vol = ct.volume
    projector = Projector(vol, backend=cfg.drr.backend, threads=cfg.threads.numba, mode=cfg.drr.mode,
                          step_mm=cfg.drr.step_mm, kvp=cfg.drr.kvp)
    lock = threading.Lock()
    tracking = open_source(None, cfg, clock=clock, ct_center_pre=vol.center_lps())
    sim_or = tracking if cfg.tracking.source == "sim" else None
    known = cfg.registration.state == "known"
    renderer = make_preview_renderer(projector, cfg, lock) if known else None
    engine = Engine.from_config(cfg, tracking, renderer=renderer, clock=clock)
    shot_render = None
    if cfg.xray.source == "sim":
        base = make_drr_renderer(projector, cfg.xray.photons_per_pixel)

        def shot_render(T, K, w, h, rng):
            with lock:
                return base(T, K, w, h, rng)
    xray = open_xray_source(cfg, clock=clock, sim_or=sim_or, render=shot_render)
    folder = Path(session_folder) if session_folder else new_session_folder(cfg)
    if resume:
        session = Session.open(folder, cfg, clock=clock)
    else:
        session = Session.create(folder, cfg, ct_sha256=vol.content_hash(), clock=clock,
                                 calibration_files=cfg.calibration_paths)
    procedure = Procedure(cfg, session, xray, engine.states,
                          T_P_Pre=cfg.registration.T_P_Pre if known else None, clock=clock)
    return Stack(cfg, ct, projector, tracking, engine, xray, session, procedure, sim_or,
                 cfg.carm.K(cfg.drr.preview_px))
