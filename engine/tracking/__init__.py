"""Tracking: the source interface, the simulated OR, OpenIGTLink, record/replay, the watchdog.

``open_source(spec, cfg)`` builds a source from ``sim``, ``igtl://HOST:PORT`` or
``replay:FILE`` (``cfg.tracking.source`` by default). Construct, then ``start()``.
"""

from __future__ import annotations

import time
from typing import Callable

from engine.config import Config
from engine.tracking.source import PoseSample, SourceStats, TrackingSource


class SourceSpecError(ValueError):
    """A tracking source spec that cannot be used (``spec`` and why)."""

    def __init__(self, spec: str, reason: str):
        self.spec, self.reason = spec, reason
        super().__init__(f"tracking source {spec!r}: {reason}")


def parse_igtl(spec: str) -> tuple[str, int]:
    """``igtl://HOST:PORT`` -> (host, port)."""
    rest = spec[len("igtl://"):]
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SourceSpecError(spec, "expected igtl://HOST:PORT with a port in 1..65535")
    return host.strip("[]"), int(port)


def open_source(spec: str | None, cfg: Config, clock: Callable[[], float] = time.monotonic,
                ct_center_pre=(0.0, 0.0, 0.0), relative_to=None, sim_truth=None) -> TrackingSource:
    """A (not yet started) source for ``spec`` (default ``cfg.tracking.source``).
    ``sim_truth``: the simulated OR's truth (``SimOR``'s keyword arguments, ``sim`` only).

    A relative replay path is taken from ``relative_to`` (the CLI: the working folder) or,
    by default, from the config file's folder. Raises SourceSpecError."""
    spec = spec or cfg.tracking.source
    if spec == "sim":
        from engine.tracking.sim_or import SimOR

        return SimOR(cfg, clock=clock, ct_center_pre=ct_center_pre, **(sim_truth or {}))
    if spec.startswith("igtl://"):
        from engine.tracking.igtl_client import IgtlClient

        host, port = parse_igtl(spec)
        m = cfg.markers
        return IgtlClient(host, port, cfg.tracking.igtl, rigid_tol=cfg.tracking.rigid_tol,
                          devices=(m.carm, m.patient, m.tool, m.calibration), clock=clock)
    if spec.startswith("replay:"):
        from engine.tracking.recording import ReplayError, ReplaySource

        from pathlib import Path

        name = spec[len("replay:"):]
        path = Path(relative_to) / Path(name).expanduser() if relative_to is not None else cfg.resolve(name)
        try:
            return ReplaySource(path, clock=clock, rigid_tol=cfg.tracking.rigid_tol)
        except ReplayError as exc:
            raise SourceSpecError(spec, str(exc)) from None
    raise SourceSpecError(spec, "must be 'sim', 'igtl://HOST:PORT' or 'replay:FILE'")


__all__ = ["PoseSample", "SourceStats", "TrackingSource", "SourceSpecError", "open_source", "parse_igtl"]
