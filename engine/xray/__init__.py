"""X-ray sources behind one interface: simulated C-arm, DICOM file/folder, frame grabber, IGTL IMAGE.

``open_xray_source(cfg, ...)`` builds the source ``cfg.xray.source`` names; construct, then
``start()``; ``poll()`` returns :class:`XRayImage`s in the detector frame; ``shoot()`` where
``can_shoot`` (the simulated C-arm). :func:`shot_poses` takes a shot's poses from the
tracking watchdog per DESIGN.md "Time".

``clock`` is the console's clock, the one every tracking sample's ``t`` is on (DESIGN.md
"Time"); ``t_exposure`` is on it too: sources with clocks of their own map them onto it.
"""

from __future__ import annotations

import time
from typing import Callable

from engine.config import Config
from engine.xray.shot_pose import ShotPoses, shot_poses
from engine.xray.source import (XRayImage, XRayImportError, XRaySource, XRaySourceError,
                                XRayStats)


def open_xray_source(cfg: Config, *, clock: Callable[[], float] = time.monotonic, sim_or=None,
                     render=None, frames=None, clock_offset=None) -> XRaySource:
    """A (not yet started) source for ``cfg.xray.source``. ``sim`` needs the simulated OR and
    a renderer (``sim_carm.make_drr_renderer``); ``frames`` replaces the grabber's capture;
    ``clock_offset`` (IGTL IMAGE) shares the tracking client's estimate of the sender's clock."""
    kind = cfg.xray.source
    if kind == "sim":
        from engine.xray.sim_carm import SimCArm

        if sim_or is None or render is None:
            raise XRaySourceError("sim", "the simulated C-arm needs the simulated OR and a renderer")
        return SimCArm(cfg, sim_or, render, clock=clock)
    if kind == "dicom":
        from engine.xray.dicom_source import DicomSource

        return DicomSource(cfg, clock=clock)
    if kind == "grabber":
        from engine.xray.grabber import FrameGrabberSource

        return FrameGrabberSource(cfg, clock=clock, frames=frames)
    if kind == "igtl":
        from engine.xray.igtl_image import IgtlImageSource

        return IgtlImageSource.from_config(cfg, clock=clock, clock_offset=clock_offset)
    raise XRaySourceError(kind, "must be 'sim', 'dicom', 'grabber' or 'igtl'")


__all__ = ["ShotPoses", "XRayImage", "XRayImportError", "XRaySource", "XRaySourceError",
           "XRayStats", "open_xray_source", "shot_poses"]
