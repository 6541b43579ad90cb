"""``main.py register-xray`` as a user runs it: a registration that succeeds writes REG.yaml
and the register/1 document; a refused one writes nothing; bad input is one line, exit 2."""

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((ROOT / "resources" / "schemas" / "register.schema.json").read_text())
_spec = importlib.util.spec_from_file_location("xreg_scene", ROOT / "bench" / "xreg_scene.py")
xs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(xs)

FAST_CONFIG = """
threads: {numba: 1}
registration_xray:
  levels:
    - {size_px: 64, step_mm: 4.0, optimiser: cmaes, sigma: 6.0, max_evals: 500}
    - {size_px: 96, step_mm: 3.0, optimiser: powell, sigma: 0.5, max_evals: 120}
  check_evals: 40
"""


def run(*args, config=None):
    cmd = [sys.executable, str(ROOT / "main.py")] + (["--config", str(config)] if config else [])
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=180)


def error_line(returncode, stderr):
    lines = stderr.strip().splitlines()
    assert returncode == 2, (returncode, stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    return lines[0]


def one_error_line(r):
    return error_line(r.returncode, r.stderr)


def schema_errors(value, schema, path="$"):
    """The JSON-schema parts register.schema.json uses ($ref, oneOf, type, const, enum,
    required, properties, items, min/max items, minimum/maximum)."""
    if "$ref" in schema:
        return schema_errors(value, SCHEMA["$defs"][schema["$ref"].split("/")[-1]], path)
    errs = []
    if "oneOf" in schema:
        ok = [s for s in schema["oneOf"] if not schema_errors(value, s, path)]
        if len(ok) != 1:
            errs.append(f"{path}: matches {len(ok)} of oneOf")
    py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
          "integer": int, "number": (int, float)}
    t = schema.get("type")
    if t and not any(isinstance(value, py[k]) and not (k in ("integer", "number") and isinstance(value, bool))
                     for k in ([t] if isinstance(t, str) else t)):
        return errs + [f"{path}: {value!r} is not {t}"]
    if "const" in schema and value != schema["const"]:
        errs.append(f"{path}: {value!r} != {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        errs.append(f"{path}: {value!r} not in {schema['enum']}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value < schema.get("minimum", -np.inf) or value > schema.get("maximum", np.inf):
            errs.append(f"{path}: {value} out of range")
    if isinstance(value, dict):
        errs += [f"{path}: missing {k}" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            if k in schema.get("properties", {}):
                errs += schema_errors(v, schema["properties"][k], f"{path}.{k}")
    if isinstance(value, list):
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", 1 << 30):
            errs.append(f"{path}: {len(value)} items")
        if "items" in schema:
            for i, v in enumerate(value):
                errs += schema_errors(v, schema["items"], f"{path}[{i}]")
    return errs


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 2 mm phantom CT, an AP (16-bit) and an inlet (8-bit) shot (128 px, independent
    ray-sum), a start 8 mm (mean target error) off, and the fast config."""
    from engine.ct.io import save_nifti
    from engine.registration_xray.pose import anatomy_centre

    d = tmp_path_factory.mktemp("xreg")
    vol = xs.phantom_ct(2.0)
    save_nifti(vol, d / "ct.nii.gz")
    centre = anatomy_centre(vol)
    rng = np.random.default_rng(11)
    views = {"01": xs.view_pose(centre, 0.0), "02": xs.view_pose(centre, 25.0)}
    for name, (img, K, T) in xs.make_shots(vol, views, 128, rng, step_mm=1.0).items():
        if name == "02":        # the contract allows 8-bit shots too: quantise one of them
            img = np.where(img > 0, np.round(img * (254.0 / img.max())) + 1, 0).astype(np.uint8)
        xs.write_shot(d / "shots", name, img, K, T)
    xs.write_reg(d / "init.yaml", xs.start_with_error(xs.T_P_PRE_TRUE, centre, 8.0, rng))
    (d / "fast.yaml").write_text(FAST_CONFIG)
    return d, vol, centre


def test_register_xray_writes_reg_yaml_and_the_register_document(scene, tmp_path):
    from engine.config import load_config
    from engine.geometry import RigidTransform
    from engine.registration_xray.pose import target_error_mm, target_points

    d, vol, centre = scene
    out = tmp_path / "reg.yaml"
    r = run("register-xray", "--ct", d / "ct.nii.gz", "--shots", d / "shots", "--init", d / "init.yaml",
            "--out", out, "--json", config=d / "fast.yaml")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert schema_errors(doc, SCHEMA) == []
    assert doc["schema"] == "register/1" and doc["method"] == "xray" and doc["accepted"] is True
    assert [s["name"] for s in doc["shots"]] == ["01", "02"] and doc["seconds"] > 0
    T = load_config(out).registration.T_P_Pre                  # REG.yaml is a config fragment
    assert np.allclose(T.matrix, doc["T_P_Pre"])
    assert target_error_mm(T, xs.T_P_PRE_TRUE, target_points(centre)) < 1.0
    assert target_error_mm(RigidTransform(np.array(doc["T_P_Pre"])), T, target_points(centre)) < 1e-9


def test_a_refused_registration_writes_nothing_and_says_why(scene, tmp_path):
    d, vol, centre = scene
    shots = tmp_path / "shots"
    shots.mkdir()
    # the AP shot claims the pose of a view 70 mm further caudal: nothing within reach fits
    shutil.copy(d / "shots" / "01.png", shots / "01.png")
    meta = json.loads((d / "shots" / "01.json").read_text())
    meta["T_P_source"] = (xs.T_P_PRE_TRUE @ xs.view_pose(centre + [0.0, 0.0, -70.0], 0.0)).to_list()
    (shots / "01.json").write_text(json.dumps(meta))
    out = tmp_path / "reg.yaml"
    r = run("register-xray", "--ct", d / "ct.nii.gz", "--shots", shots, "--init", d / "init.yaml",
            "--out", out, "--json", config=d / "fast.yaml")
    line = one_error_line(r)
    assert "registration refused" in line and "similarity" in line
    doc = json.loads(r.stdout)
    assert doc["accepted"] is False and doc["reasons"] and schema_errors(doc, SCHEMA) == []
    assert not out.exists()


def _bad_copy(scene, tmp_path, edit):
    d = scene[0]
    shots = tmp_path / "shots"
    shutil.copytree(d / "shots", shots)
    edit(shots)
    return shots


def _edit_json(key, value):
    def edit(shots):
        meta = json.loads((shots / "02.json").read_text())
        meta[key] = value
        (shots / "02.json").write_text(json.dumps(meta))
    return edit


@pytest.mark.parametrize("edit, words", [
    (lambda s: (s / "02.json").unlink(), "02.png: has no 02.json"),
    (lambda s: (s / "01.png").unlink(), "01.json: has no 01.png"),
    (_edit_json("T_P_source", [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "not a rigid transform"),
    (_edit_json("K", [[0, 0, 63.5], [0, 0, 63.5], [0, 0, 1]]), "focal length must be positive"),
    (_edit_json("width", 256), "image is 128x128 pixels but 02.json says 256x128"),
    (lambda s: (s / "02.json").write_text("{not json"), "not valid JSON"),
    (_edit_json("K", "big"), "K"),
    (_edit_json("T_P_source", None), "no tracked pose"),
], ids=["png-without-json", "json-without-png", "non-rigid", "zero-focal", "size-mismatch",
        "bad-json", "K-not-a-matrix", "no-pose"])
def test_bad_shots_are_one_line_exit_2(scene, tmp_path, capsys, edit, words):
    """In this process (main.main, as the interpreter would call it): eight starts of a
    Python process would take longer than the checks themselves."""
    import main

    d = scene[0]
    shots = _bad_copy(scene, tmp_path, edit)
    out = tmp_path / "reg.yaml"
    rc = main.main(["register-xray", "--ct", str(d / "ct.nii.gz"), "--shots", str(shots),
                    "--init", str(d / "init.yaml"), "--out", str(out)])
    line = error_line(rc, capsys.readouterr().err)
    assert words in line, line
    assert not out.exists()


def test_bad_paths_and_starts_are_one_line_exit_2(scene, tmp_path):
    d = scene[0]
    base = ["register-xray", "--ct", d / "ct.nii.gz", "--shots", d / "shots", "--init", d / "init.yaml"]
    assert "shots folder not found" in one_error_line(
        run("register-xray", "--ct", d / "ct.nii.gz", "--shots", tmp_path / "nope", "--init",
            d / "init.yaml", "--out", tmp_path / "r.yaml"))
    assert "--init file not found" in one_error_line(
        run(*base[:-1], tmp_path / "none.yaml", "--out", tmp_path / "r.yaml"))
    unknown = tmp_path / "u.yaml"
    unknown.write_text("registration: {state: unknown}\n")
    assert "must be 'known'" in one_error_line(run(*base[:-1], unknown, "--out", tmp_path / "r.yaml"))
    assert "--out must be a .yaml" in one_error_line(run(*base, "--out", tmp_path / "r.png"))
    assert "file not found" in one_error_line(
        run("register-xray", "--ct", tmp_path / "ct.nii.gz", "--shots", d / "shots", "--init",
            d / "init.yaml", "--out", tmp_path / "r.yaml"))
