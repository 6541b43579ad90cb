"""The one owner of the CT-to-patient registration ``T_P_Pre`` while the console runs.

``cfg.registration`` is only where it starts. The engine thread (DRR preview, tool in CT
coordinates) and the procedure (each shot's ``T_pre_source``) read it from here; a
registration made at run time (``register-markers`` in a wizard, ``register-xray`` from
the first shots, a reloaded REG.yaml) is set here, once, and everyone hears of it.
Thread-safe: any thread may read or set; listeners are called on the setting thread.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping, Optional

from engine.geometry import RigidTransform
from engine.subscribers import Subscribers


@dataclass(frozen=True)
class RegistrationInfo:
    """``T_P_Pre`` (maps CT LPS mm to the patient marker) or None when unknown; ``method``
    ("config", "markers", "paired-points", "xray", ...) and its facts (FRE, similarity, ...);
    ``version`` counts the changes (0 is the start)."""

    T_P_Pre: Optional[RigidTransform]
    method: str
    details: Mapping = field(default_factory=dict)
    version: int = 0
    t: float = 0.0

    @property
    def known(self) -> bool:
        return self.T_P_Pre is not None


class CurrentRegistration:
    """Holds the live :class:`RegistrationInfo`; ``subscribe(cb)`` hears every change."""

    def __init__(self, T_P_Pre: Optional[RigidTransform] = None, method: str = "config",
                 clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self._info = RegistrationInfo(T_P_Pre, method if T_P_Pre is not None else "none", {}, 0, clock())
        self._subs: Subscribers[RegistrationInfo] = Subscribers()

    @classmethod
    def from_config(cls, cfg, clock: Callable[[], float] = time.monotonic) -> "CurrentRegistration":
        known = cfg.registration.state == "known"
        return cls(cfg.registration.T_P_Pre if known else None, "config", clock)

    def get(self) -> RegistrationInfo:
        with self._lock:
            return self._info

    @property
    def T_P_Pre(self) -> Optional[RigidTransform]:
        return self.get().T_P_Pre

    def set(self, T_P_Pre: Optional[RigidTransform], method: str, details: Optional[Mapping] = None) -> RegistrationInfo:
        """Replace the registration (None: unknown again); returns the new info."""
        with self._lock:
            info = RegistrationInfo(T_P_Pre, method, MappingProxyType(dict(details or {})),
                                    self._info.version + 1, self._clock())
            self._info = info
        self._subs.notify(info)
        return info

    def subscribe(self, cb: Callable[[RegistrationInfo], None]) -> Callable[[], None]:
        return self._subs.add(cb)
