"""``main.py --config config/demo_unregistered.yaml autopilot --headless``: the CT's marker
frame is not used, so the first side's AP and inlet are hunted with X-rays (no preview, no
guidance), the CT is registered from them (accepted only when trusted), and the procedure
goes on with the DRR preview and guidance; the registration lands within 1 mm / 0.5° of the
simulated truth and is in report.json and autopilot.json. (2 mm phantom, 384² shots.)
The demo config is the default one but for its registration block."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
UNREGISTERED = ROOT / "config" / "demo_unregistered.yaml"


def test_the_unregistered_demo_is_the_default_demo_but_for_the_registration():
    default = yaml.safe_load((ROOT / "config" / "default.yaml").read_text(encoding="utf-8"))
    unreg = yaml.safe_load(UNREGISTERED.read_text(encoding="utf-8"))
    assert unreg["registration"].pop("state") == "unknown" and default["registration"].pop("state") == "markers"
    assert unreg == default


@pytest.fixture(scope="module")
def fast_unregistered(tmp_path_factory):
    from engine.config import load_config

    data = yaml.safe_load(UNREGISTERED.read_text(encoding="utf-8"))
    data["ct"]["phantom_voxel_mm"], data["xray"]["image_px"], data["session"]["min_free_gb"] = 2.0, 384, 0.0
    path = tmp_path_factory.mktemp("cfg") / "fast_unregistered.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    cfg = load_config(path)
    assert cfg.registration.state == "unknown" and cfg.ct.phantom_voxel_mm == 2.0
    return path


def test_one_side_registers_from_its_first_xrays_and_finishes(tmp_path, fast_unregistered, check_schema):
    out = tmp_path / "ap"
    cmd = [sys.executable, str(ROOT / "main.py"), "--config", str(fast_unregistered), "autopilot", "--headless",
           "--out", str(out), "--sides", "left", "--seed", "3", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    printed = json.loads(r.stdout)
    assert printed["finished"] and printed["error"] is None
    check_schema({k: v for k, v in printed.items() if k != "report"}, "autopilot")
    assert printed["setup"]["registration"]["T_P_Pre"] is None           # not at set-up: from X-rays
    xr = printed["registration_xray"]
    assert xr["status"] == "done" and xr["accepted"] and xr["trusted"] and xr["start"] == "standard views"
    result = xr["truth"]["result"]
    assert result["target_error_mm"] <= 1.0 and result["corridor_tre_max_mm"] <= 1.0, result
    assert result["angle_deg"] <= 0.5, result
    assert xr["truth"]["start"]["target_error_mm"] > result["target_error_mm"]
    decisions = printed["decisions"]
    at = next(i for i, d in enumerate(decisions) if d["event"] == "xray_registration")
    before, after = decisions[:at], decisions[at + 1:]
    shots_before = [d for d in before if d["event"] == "shot"]
    assert {d["view"] for d in shots_before if d["accepted"]} == {"ap", "inlet"}
    assert all(d.get("judged") == "image (not registered)" for d in shots_before)      # no DRR to judge by
    assert not any(d["event"] in ("look", "move") for d in before)                     # no preview, no guidance
    assert xr["shot_ids"] == [d["shot"] for d in shots_before if d["accepted"]]
    looks = [d for d in after if d["event"] == "look"]                                 # then the preview ...
    assert looks and all(d["guidance"]["reached"] for d in looks)                       # ... and guidance
    assert any(d["event"] == "shot" and d["view"] == "teardrop" and d["accepted"] for d in after)
    report = json.loads((out / "report.json").read_text())
    reg = report["setup"]["registration"]
    assert reg["method"] == "xray" and reg["known"] and reg["trusted"] and reg["shot_ids"] == xr["shot_ids"]
    assert reg["similarity"] == pytest.approx(xr["similarity"], abs=1e-3) and reg["start"] == "standard views"
    left = report["sides"]["left"]
    assert left["status"] == "done" and left["views"]["teardrop"]["verification"] == 1
    journal = [json.loads(line) for line in (out / "session" / "journal.jsonl").read_text().splitlines()]
    regs = [j for j in journal if j["type"] == "registration"]
    assert [j["method"] for j in regs] == ["xray"]                     # the one registration, with its inputs
    assert regs[0]["details"]["shot_ids"] == xr["shot_ids"] and regs[0]["details"]["start"]["T_P_Pre"]
