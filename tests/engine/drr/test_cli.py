"""``main.py drr`` and ``main.py bench``: outputs, and bad input → one line, exit 2."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from engine.cli import UsageError, bench_cmd, drr_cmd
from engine.ct.volume import CTLoadError
from engine.geometry import GeometryError, intrinsics, look_at

ROOT = Path(__file__).resolve().parents[3]
MAIN = ROOT / "main.py"


@pytest.fixture
def ct_file(tmp_path, phantom_volume):
    from engine.ct.io import save_nifti

    return save_nifti(phantom_volume, tmp_path / "ct.nii.gz")


def _view_file(tmp_path, name="view.json", **over):
    d = {"K": intrinsics(160.0, 19.5, 15.5).tolist(), "width": 40, "height": 32,
         "T_pre_source": look_at([-40, -350, 60], [0, 0, 0], [0, 0, 1]).to_list()}
    d.update(over)
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def _args(**kw):
    p = argparse.ArgumentParser()
    drr_cmd.add_arguments(p)
    argv = []
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}"] + ([] if v is True else [str(v)])
    return p.parse_args(argv)


def test_drr_writes_png_and_raw(tmp_path, ct_file):
    from engine.ct.io import load_ct
    from engine.drr.projector import Projector
    from engine.drr.view import View

    view = _view_file(tmp_path)
    args = _args(ct=ct_file, view=view, out=tmp_path / "img.png", raw=tmp_path / "raw.npy",
                 mode="mono", backend="cpu")
    assert drr_cmd.run(args) == 0
    png = cv2.imread(str(tmp_path / "img.png"), cv2.IMREAD_UNCHANGED)
    raw = np.load(tmp_path / "raw.npy")
    assert png.dtype == np.uint8 and png.shape == (32, 40)
    assert raw.dtype == np.float32 and raw.shape == (32, 40)
    import stat                                              # derived from a CT: owner-only files
    assert {stat.S_IMODE((tmp_path / n).stat().st_mode) for n in ("img.png", "raw.npy")} == {0o600}
    with Projector(load_ct(ct_file), backend="cpu", mode="mono") as p:
        np.testing.assert_array_equal(raw, p.render(View.from_json(view)).raw)
    assert png.min() < 60 and png.max() > 200                 # windowed: full grey range used
    # --noise with a seed is reproducible, and the raw stays noise-free
    for name in ("n1", "n2"):
        assert drr_cmd.run(_args(ct=ct_file, view=view, out=tmp_path / f"{name}.png",
                                 raw=tmp_path / f"{name}.npy", noise=True, seed=3,
                                 backend="cpu")) == 0
    a, b = (cv2.imread(str(tmp_path / f"{n}.png"), cv2.IMREAD_UNCHANGED) for n in ("n1", "n2"))
    np.testing.assert_array_equal(a, b)
    clean = np.load(tmp_path / "n1.npy")
    assert drr_cmd.run(_args(ct=ct_file, view=view, out=tmp_path / "c.png", raw=tmp_path / "c.npy",
                             backend="cpu")) == 0
    np.testing.assert_array_equal(clean, np.load(tmp_path / "c.npy"))


@pytest.mark.parametrize("over, exc, words", [
    ({"T_pre_source": np.diag([1.0, 2.0, 1.0, 1.0]).tolist()}, GeometryError, "rigid"),
    ({"K": [[0.0, 0, 19.5], [0, 0.0, 15.5], [0, 0, 1]]}, GeometryError, "focal"),
    ({"K": [[160.0, 0, float("nan")], [0, 160, 15.5], [0, 0, 1]]}, GeometryError, "NaN"),
])
def test_malformed_views_are_refused(tmp_path, ct_file, over, exc, words):
    view = _view_file(tmp_path, **over)
    with pytest.raises(exc, match=words):
        drr_cmd.run(_args(ct=ct_file, view=view, out=tmp_path / "x.png"))
    assert not (tmp_path / "x.png").exists()


def test_bad_files_and_options(tmp_path, ct_file):
    view = _view_file(tmp_path)
    with pytest.raises(CTLoadError):
        drr_cmd.run(_args(ct=tmp_path / "nope.nii.gz", view=view, out=tmp_path / "x.png"))
    with pytest.raises(UsageError, match="view file not found"):
        drr_cmd.run(_args(ct=ct_file, view=tmp_path / "none.json", out=tmp_path / "x.png"))
    with pytest.raises(UsageError, match="--step"):
        drr_cmd.run(_args(ct=ct_file, view=view, out=tmp_path / "x.png", step=0))
    with pytest.raises(UsageError, match=".png"):
        drr_cmd.run(_args(ct=ct_file, view=view, out=tmp_path / "x.jpg"))
    with pytest.raises(UsageError, match="folder does not exist"):
        drr_cmd.run(_args(ct=ct_file, view=view, out=tmp_path / "no" / "x.png"))


def test_main_py_exit_codes(tmp_path, ct_file):
    good = _view_file(tmp_path)
    bad = _view_file(tmp_path, "bad.json", T_pre_source=np.diag([1.0, 2.0, 1.0, 1.0]).tolist())
    out = tmp_path / "img.png"
    ok = subprocess.run([sys.executable, str(MAIN), "drr", "--ct", str(ct_file), "--view", str(good),
                         "--out", str(out), "--mode", "poly", "--step", "1.5", "--repeat", "2"],
                        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert out.exists()
    res = subprocess.run([sys.executable, str(MAIN), "drr", "--ct", str(ct_file), "--view", str(bad),
                          "--out", str(tmp_path / "bad.png")],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "rigid" in lines[0]
    assert "Traceback" not in res.stderr


def test_bench_json_matches_its_schema(tmp_path, ct_file, capsys, schema_errors):
    p = argparse.ArgumentParser()
    bench_cmd.add_arguments(p)
    args = p.parse_args(["--ct", str(ct_file), "--json", "--no-grid512", "--no-memory",
                         "--no-accuracy", "--out-dir", str(tmp_path / "out")])
    assert bench_cmd.run(args) == 0
    doc = json.loads(capsys.readouterr().out)
    schema = json.loads((ROOT / "resources" / "schemas" / "bench.schema.json").read_text())
    assert schema_errors(doc, schema) == []
    assert doc["schema"] == "bench/1" and doc["backend"] == "cpu"
    res = doc["cts"][0]["results"]
    assert {(r["mode"], r["size"]) for r in res} == {(m, s) for m in ("mono", "poly") for s in (256, 512)}
    assert all(r["ms_median"] > 0 and r["samples_per_s"] > 0 for r in res)
    assert len(doc["images"]) == 6 and all(Path(i).exists() for i in doc["images"])
    with pytest.raises(UsageError, match="frames"):
        bench_cmd.run(p.parse_args(["--frames", "3"]))
