"""The configured CT: the built-in phantom (cached on disk) or a file / DICOM folder, and, when
the config says ``registration.state: markers``, its registration from the reference frame in
it (``engine.marker_registration``), made here so that it runs where the CT is loaded (off the
GUI thread in the console)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Optional

from engine.config import Config
from engine.ct.volume import Volume

if TYPE_CHECKING:
    from engine.marker_registration import MarkerRegistration


@dataclass(frozen=True)
class LoadedCT:
    """A CT ready for use, with its S2AI plans when it is the phantom (LPS mm), and the marker
    registration made when it loaded (``registration.state: markers``; else None)."""

    volume: Volume
    plans: dict | None
    label: str
    registration: Optional["MarkerRegistration"] = None


def load_configured_ct(cfg: Config, register: bool = True) -> LoadedCT:
    """Load ``cfg.ct``; raises CTLoadError with the reason. May take seconds (first phantom
    build; ~1 s more for the marker registration when asked for and ``register``)."""
    if cfg.ct.path == "phantom":
        from engine.ct.phantom import load_or_build_phantom

        vol, plans = load_or_build_phantom(cfg.resolve(cfg.ct.cache_folder), cfg.ct.phantom_voxel_mm)
        label = f"pelvis phantom ({cfg.ct.phantom_voxel_mm:g} mm)"
    else:
        from engine.ct.io import load_ct

        path = cfg.resolve(cfg.ct.path)
        vol = load_ct(path, nrrd_space=cfg.ct.nrrd_space, allow_non_ct=cfg.ct.allow_non_ct)
        plans, label = _sidecar_plans(path), Path(path).name
    reg = None
    if register and cfg.registration.state == "markers":
        from engine.marker_registration import register_loaded_ct

        reg = register_loaded_ct(cfg, vol)
    return LoadedCT(vol, plans, label, reg)


def _sidecar_plans(path: Path) -> dict | None:
    """``CT.plans.json`` beside ``CT.nii.gz`` (DESIGN.md format), when present."""
    import json

    name = path.name
    for ext in (".nii.gz", ".nii", ".nrrd", ".nhdr"):
        if name.endswith(ext):
            name = name[: -len(ext)]
            break
    side = path.with_name(name + ".plans.json") if path.is_file() else path / "plans.json"
    if not side.is_file():
        return None
    try:
        return json.loads(side.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
