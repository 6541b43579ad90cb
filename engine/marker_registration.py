"""The registration made when the CT loads (``registration.state: markers``): ``T_P_Pre`` from
the patient reference frame's spheres in the CT, as ``register-markers`` finds it.

:func:`register_loaded_ct` runs :func:`engine.calibration.registration.register_markers` on
the CT with the configured marker definition (``registration.marker_file``, MARKER.json, or
the demo's built-in frame ``marker_ct.PATIENT_MARKER``) and returns a
:class:`MarkerRegistration`: ``T_P_Pre`` with its facts (FRE, each sphere's residual, the
marker definition's SHA-256), or — when the frame is not found or the match is ambiguous —
``T_P_Pre`` None and the reason: an unknown registration, never a wrong one. It takes ~1 s
on a 1 mm pelvis CT: ``engine.ct.source.load_configured_ct`` runs it while loading (off the
GUI thread in the console) and ``engine.stack.build_stack`` sets the result on the
registration's owner. Any thread.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Optional

from engine.geometry import RigidTransform

METHOD = "markers"
BUILT_IN = "built-in (engine/calibration/marker_ct.py)"


@dataclass(frozen=True, eq=False)
class MarkerRegistration:
    """``T_P_Pre`` (None: not found, ``details["error"]`` says why) and its facts: ``fre_mm``,
    ``spheres`` (CT mm, marker index, residual mm each), ``warnings``, ``marker`` (where the
    definition came from), ``marker_sha256``, ``seconds``."""

    T_P_Pre: Optional[RigidTransform]
    details: Mapping = field(default_factory=dict)
    method: str = METHOD

    @property
    def known(self) -> bool:
        return self.T_P_Pre is not None


def marker_definition(cfg) -> tuple[dict, str, str]:
    """``(MARKER.json dict, its SHA-256, where it came from)`` for ``cfg.registration``. Raises
    CalibrationError for an unreadable file (the config already checked that it exists)."""
    from engine.calibration import read_json
    from engine.calibration.marker_ct import PATIENT_MARKER

    name = cfg.registration.marker_file
    if not name:
        text = json.dumps(PATIENT_MARKER, sort_keys=True).encode()
        return dict(PATIENT_MARKER), hashlib.sha256(text).hexdigest(), BUILT_IN
    path = cfg.resolve(name)
    marker = read_json(path)
    return marker, hashlib.sha256(path.read_bytes()).hexdigest(), str(path)


def register_volume(volume, marker: dict, marker_sha256: str, source: str) -> MarkerRegistration:
    """Register ``volume`` (engine.ct.Volume) to ``marker``; never raises for a CT without the
    frame (the result is then unknown, with the reason)."""
    from engine.calibration import CalibrationError
    from engine.calibration.registration import register_markers

    t0 = time.perf_counter()
    facts = {"marker": source, "marker_sha256": marker_sha256}
    try:
        reg = register_markers(volume, marker)
    except CalibrationError as exc:
        facts.update(error=f"register-markers: {exc.reason}", seconds=round(time.perf_counter() - t0, 3))
        return MarkerRegistration(None, MappingProxyType(facts))
    j = reg.to_json()
    facts.update(fre_mm=j["fre_mm"], spheres=j["spheres"], warnings=j["warnings"],
                 seconds=round(time.perf_counter() - t0, 3))
    return MarkerRegistration(reg.T_P_Pre, MappingProxyType(facts))


def register_loaded_ct(cfg, volume) -> MarkerRegistration:
    """:func:`register_volume` with the configured marker definition; a marker file that
    cannot be read gives an unknown registration with the reason."""
    from engine.calibration import CalibrationError

    try:
        marker, sha, source = marker_definition(cfg)
    except CalibrationError as exc:
        return MarkerRegistration(None, MappingProxyType({"error": f"marker definition: {exc}",
                                                          "marker": str(cfg.registration.marker_file)}))
    return register_volume(volume, marker, sha, source)
