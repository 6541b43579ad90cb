"""DRR rendering: the projector (CPU kernel | torch), physics, display, noise.

Public API (import from here):
- :class:`View` — K, width, height, T_pre_source (validated; ``from_json``, ``scaled``).
- :class:`Projector` — ``Projector(volume, backend=, threads=, mode=, step_mm=, kvp=,
  materials=, labels=)``; ``render(view) -> DrrImage``.
- :class:`MaterialModel`, :class:`PolyModel` — physics settings and tables.
- :class:`DisplaySettings`, :func:`to_display` — neglog image → 8-bit, fluoroscope look.
- :class:`NoiseSettings`, :func:`add_noise` — quantum and electronic noise.
Live previews are scheduled by the engine thread (``engine.runtime``: coarse while moving,
full quality at rest) on its latest-wins worker (``engine.preview_worker``).

numba (the kernels) loads on the first render, torch only when its backend is chosen.
"""

from engine.drr.display import DisplaySettings, to_display
from engine.drr.noise import NoiseSettings, add_noise
from engine.drr.physics import MaterialModel, PolyModel
from engine.drr.projector import DrrImage, Projector, projector_from_config
from engine.drr.view import View

__all__ = ["DisplaySettings", "DrrImage", "MaterialModel", "NoiseSettings", "PolyModel", "Projector",
           "View", "add_noise", "projector_from_config", "to_display"]
