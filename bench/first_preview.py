"""Benchmark: how soon a newly opened CT gives its first DRR preview in the console.

    xvfb-run -a .venv/bin/python bench/first_preview.py [--shape 512,512,133] [--json OUT]

Writes a chest-CT-sized volume (the phantom resampled to the quality bars' 512×512×133 grid,
int16 NIfTI with a table under it) to a temporary folder, opens the console on it as a user
would (``ConsoleApp`` with ``ct.path`` set, a fresh process: numba's disk cache only) and
reports, from the console's own signals: CT read (``ct_ready``), first preview frame on
screen, bone surface ready. The bar (issue 11): the first preview within 1 s of the CT being
read, at coarse quality.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def write_ct(folder: Path, shape) -> Path:
    import numpy as np

    from engine.config import load_config
    from engine.ct.io import save_nifti
    from engine.ct.phantom import load_or_build_phantom
    from engine.ct.volume import Volume
    from engine.drr.benchmark import resample_to_grid

    cfg = load_config(ROOT / "config" / "default.yaml")
    vol, _ = load_or_build_phantom(cfg.resolve(cfg.ct.cache_folder), 1.0)
    v = resample_to_grid(vol, shape=tuple(shape))
    hu = np.asarray(v.hu, np.float32).copy()
    # a table under the (prone) patient: carbon skins over foam, rails
    j0 = int(np.nonzero((hu > -500).any(axis=(0, 2)))[0].min()) - 6
    if j0 > 12:
        hu[:, j0 - 8:j0 - 6, :] = 300.0
        hu[:, j0 - 6:j0 - 2, :] = -900.0
        hu[:, j0 - 2:j0, :] = 300.0
        hu[[10, 11, -12, -11], j0 - 12:j0, :] = 1200.0
    path = folder / "chest_like.nii.gz"
    save_nifti(Volume(hu.astype(np.int16), v.affine), path)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="512,512,133")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    shape = [int(x) for x in a.shape.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="first-preview-"))
    ct_path = write_ct(tmp, shape)
    import dataclasses

    from PySide6.QtWidgets import QApplication

    from console.app import ConsoleApp, make_app
    from engine.config import load_config

    cfg = load_config(ROOT / "config" / "default.yaml")
    cfg = dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, path=str(ct_path)),
                              session=dataclasses.replace(cfg.session, folder=str(tmp / "sessions"), min_free_gb=0.0))
    make_app()
    t = {"start": time.perf_counter()}
    capp = ConsoleApp(cfg)
    capp.start()
    capp.loader.ct_ready.connect(lambda _: t.setdefault("ct_ready", time.perf_counter()))
    capp.loader.surface_ready.connect(lambda _: t.setdefault("surface", time.perf_counter()))
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        QApplication.processEvents()
        c = capp.controller
        if c is not None and c.frames > 0 and "preview" not in t:
            t["preview"] = time.perf_counter()
        if "preview" in t and "surface" in t:
            break
        time.sleep(0.002)
    capp.win.close()
    capp.shutdown()
    capp.win.view3d.close_vtk()
    out = {"shape": shape, "ct_read_s": round(t["ct_ready"] - t["start"], 3),
           "first_preview_after_ct_s": round(t["preview"] - t["ct_ready"], 3) if "preview" in t else None,
           "surface_after_ct_s": round(t["surface"] - t["ct_ready"], 3) if "surface" in t else None}
    out["meets_1s"] = out["first_preview_after_ct_s"] is not None and out["first_preview_after_ct_s"] <= 1.0
    print(json.dumps(out))
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
