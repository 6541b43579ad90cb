"""The configured CT: the built-in phantom (cached on disk) or a file / DICOM folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from engine.config import Config
from engine.ct.volume import Volume


@dataclass(frozen=True)
class LoadedCT:
    """A CT ready for use, with its S2AI plans when it is the phantom (LPS mm)."""

    volume: Volume
    plans: dict | None
    label: str


def load_configured_ct(cfg: Config) -> LoadedCT:
    """Load ``cfg.ct``; raises CTLoadError with the reason. May take seconds (first phantom build)."""
    if cfg.ct.path == "phantom":
        from engine.ct.phantom import load_or_build_phantom

        vol, plans = load_or_build_phantom(cfg.resolve(cfg.ct.cache_folder), cfg.ct.phantom_voxel_mm)
        return LoadedCT(vol, plans, f"pelvis phantom ({cfg.ct.phantom_voxel_mm:g} mm)")
    from engine.ct.io import load_ct

    path = cfg.resolve(cfg.ct.path)
    vol = load_ct(path, nrrd_space=cfg.ct.nrrd_space, allow_non_ct=cfg.ct.allow_non_ct)
    plans = _sidecar_plans(path)
    return LoadedCT(vol, plans, Path(path).name)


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
