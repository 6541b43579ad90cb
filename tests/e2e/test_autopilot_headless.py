"""``main.py autopilot --headless`` as a user runs it: the lab set-up (C-arm calibration shots,
cannula pivot/spin, CT-marker registration) and then one side of a simulated procedure
finishes with every view accepted, drilled and verified, and writes a report whose counts are
the shots on disk; SIGKILL at random moments leaves a session that ``report`` reads in full;
bad arguments are one line and exit 2. (2 mm phantom, 384² shots: CI speed.)"""

import importlib.util
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
PHASES = ("hunting_ap", "hunting_inlet", "hunting_teardrop", "alignment", "drilling", "verification")


def run(*args, config=None, timeout=180):
    cmd = [sys.executable, str(ROOT / "main.py")] + (["--config", str(config)] if config else [])
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def one_error_line(r) -> str:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def fast_config(tmp_path_factory, demo_config):
    """The demo config with the 2 mm phantom and 384² shots."""
    return demo_config(tmp_path_factory.mktemp("cfg") / "fast.yaml", **{
        "ct.phantom_voxel_mm": 2.0, "xray.image_px": 384, "session.min_free_gb": 0.0})


def _kill_bench():
    spec = importlib.util.spec_from_file_location("autopilot_kill", ROOT / "bench" / "autopilot_kill.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_one_side_runs_to_done_and_reports_what_is_on_disk(tmp_path, fast_config):
    out = tmp_path / "ap"
    r = run("autopilot", "--headless", "--out", out, "--sides", "left", "--seed", "3", "--json",
            config=fast_config)
    assert r.returncode == 0, r.stderr
    printed = json.loads(r.stdout)
    assert printed["schema"] == "autopilot/1" and printed["finished"] and printed["clock"] == "simulated"
    for name, obj in (("autopilot", printed), ("report", printed["report"])):
        schema = json.loads((ROOT / "resources" / "schemas" / f"{name}.schema.json").read_text())
        assert set(schema["required"]) <= set(obj), (name, set(schema["required"]) - set(obj))
    report = json.loads((out / "report.json").read_text())
    assert printed["report"] == report
    assert report["schema"] == "report/1" and report["research_use_only"] is True
    on_disk = sum(1 for p in (out / "session" / "shots").iterdir() if p.is_dir())
    assert report["shots_on_disk"] == report["shots_counted"] == on_disk == report["totals"]["xrays"]
    setup = printed["setup"]                     # the lab set-up ran first: 9 calibration shots
    n_cal = report["totals"]["calibration_xrays"]
    assert n_cal == setup["carm"]["exposures"] >= setup["carm"]["shots_used"] >= 9
    assert set(report["sides"]) == {"left"}
    left = report["sides"]["left"]
    assert left["status"] == "done" and left["step"] == "done"
    for view, c in left["views"].items():
        assert c["accepted"] >= 1 and c["pending"] == 0, (view, c)
        assert c["xrays"] == c["accepted"] + c["rejected"]
    assert left["views"]["teardrop"]["verification"] == 1 and left["accepted_verification_shots"]
    assert left["total_xrays"] + n_cal == on_disk            # calibration shots: in no side's views
    assert all(left["phase_times_s"][p] > 0 for p in PHASES), left["phase_times_s"]
    assert 30 <= left["phase_times_s"]["drilling"] <= 65          # modelled: 30-60 s of drilling
    decisions = json.loads((out / "autopilot.json").read_text())["decisions"]
    shots = [d for d in decisions if d["event"] == "shot"]
    assert len(shots) + n_cal == on_disk and sum(d["accepted"] for d in shots) == 4
    assert sum(d["event"] == "calibration_shot" for d in decisions) == n_cal
    assert any(d["event"] == "alignment" and d["ok"] for d in decisions)
    # guided (the default): at most 4 X-rays for the side, every shot taken at a reached view
    assert left["total_xrays"] <= 4, left["views"]
    looks = [d for d in decisions if d["event"] == "look"]
    assert looks and all(d["guidance"]["reached"] for d in looks)
    assert any(d["event"] == "move" and d["guidance"]["status"] == "ok" for d in decisions)
    # the safe diameters: predicted at Start drilling, achieved at Drilling done, in both files
    sd = [d for d in decisions if d["event"] == "safe_diameter"]
    assert len(sd) == 1 and sd[0]["achieved_mm"] == left["max_safe_diameter_mm"]
    assert sd[0]["predicted_mm"] == left["predicted_safe_diameter_mm"]
    assert set(left["max_safe_diameter_mm"]) == {"60", "90"} and all(v > 0 for v in left["max_safe_diameter_mm"].values())
    assert not (out / "screenshots").exists()
    rep = run("report", out / "session", "--json")                  # the CLI reads it the same
    assert rep.returncode == 0 and json.loads(rep.stdout)["sides"]["left"]["views"] == left["views"]


def test_sigkill_at_random_moments_leaves_a_readable_session(tmp_path, fast_config):
    """3 trials; bench/autopilot_kill.py runs 20."""
    bench = _kill_bench()
    rng = random.Random(5)
    # kills 0-12 s after the session exists (delays 3.1, 9.5, 10.1 s with this seed): the guided
    # hunt takes ~3 C-arm moves to within tolerance before its first shot (~6.5 s here), so
    # some kills fall before any shot and some after
    results = [bench.kill_trial(tmp_path / f"k{i}", rng, fast_config, 0.0, 12.0) for i in range(3)]
    assert any(r["killed"] for r in results)
    assert any(r["shots"] > 0 for r in results), results


@pytest.mark.parametrize("args, needle", [
    (["--sides", "left,middle"], "--sides"),
    (["--sides", "left,left"], "--sides"),
    (["--sides", ""], "--sides"),
    (["--seed", "x"], "--seed"),
])
def test_bad_arguments_are_one_line_exit_2(tmp_path, args, needle):
    r = run("autopilot", "--headless", "--out", tmp_path / "o", *args)
    assert needle in one_error_line(r)
    assert not (tmp_path / "o").exists()


def test_bad_output_folders_and_sides_are_exit_2(tmp_path, fast_config):
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in one_error_line(run("autopilot", "--headless", "--out", f, config=fast_config))
    (tmp_path / "used" / "session").mkdir(parents=True)
    (tmp_path / "used" / "session" / "session.json").write_text("{}")
    assert "already holds a session" in one_error_line(
        run("autopilot", "--headless", "--out", tmp_path / "used", config=fast_config))
    # the console autopilot (no --headless) checks its arguments the same way, before any window
    assert "unknown side" in one_error_line(run("autopilot", "--out", tmp_path / "q", "--sides", "middle",
                                                config=fast_config))
    assert "--skip-setup" in one_error_line(run("autopilot", "--out", tmp_path / "q", "--skip-setup",
                                                config=fast_config))
    igtl = tmp_path / "igtl.yaml"
    data = yaml.safe_load(fast_config.read_text())
    data["tracking"]["source"] = "igtl://127.0.0.1:18944"
    igtl.write_text(yaml.safe_dump(data))
    assert "tracking.source" in one_error_line(run("autopilot", "--headless", "--out", tmp_path / "i", config=igtl))


def test_the_right_side_alone_runs_to_done_and_its_verification_shows_the_wire(tmp_path, fast_config):
    out = tmp_path / "right"
    r = run("autopilot", "--headless", "--out", out, "--sides", "right", "--seed", "1", config=fast_config)
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "report.json").read_text())
    assert set(report["sides"]) == {"right"}
    assert all(report["sides"]["right"]["views"][v]["accepted"] >= 1 for v in ("ap", "inlet", "teardrop"))
    assert report["sides"]["right"]["total_xrays"] <= 4, report["sides"]["right"]["views"]
    assert report["sides"]["right"]["max_safe_diameter_mm"]
    summary = json.loads((out / "autopilot.json").read_text())
    check_lab_set_up(summary["setup"], report, tmp_path, fast_config)
    decisions = summary["decisions"]
    verif = [d for d in decisions if d["event"] == "shot" and d["purpose"] == "verification" and d["accepted"]]
    assert verif, decisions[-5:]
    # the simulated C-arm shows the K-wire; it lies on the drawn trajectory within the 1.7 mm
    # calibration error (2.2 px at 384 px) plus a pixel
    for d in verif:
        assert d["wire"]["seen"] and d["wire"]["offset_px"] <= 1.7 / (298.0 / 384) + 1.0, d["wire"]


def test_guidance_followed_by_perfect_hands_reaches_every_view_in_one_exposure(tmp_path, fast_config, monkeypatch):
    """The assistant with no imprecision follows the published deltas once per view and the
    shot taken there is accepted: one exposure per view, none rejected; the verification shot
    returns to the accepted teardrop pose (already there: no move, no hunting exposure)."""
    import engine.autopilot.script as script
    from engine.autopilot.assistant import EXACT
    from engine.autopilot.runner import run_headless
    from engine.config import load_config

    class Exact(script.ProcedureScript):
        def __init__(self, *a, **k):
            super().__init__(*a, carm_imprecision=EXACT, **k)
    monkeypatch.setattr(script, "ProcedureScript", Exact)
    res = run_headless(load_config(fast_config), tmp_path / "exact", ("left",), 0)
    assert res.error is None, res.error
    left = res.report["sides"]["left"]
    assert {v: c["xrays"] for v, c in left["views"].items()} == {"ap": 1, "inlet": 1, "teardrop": 2}
    assert sum(c["rejected"] for c in left["views"].values()) == 0 and left["total_xrays"] == 4
    moves = [d for d in res.summary["decisions"] if d["event"] == "move"]
    assert sorted(d["view"] for d in moves) == ["ap", "inlet", "teardrop"], moves   # one move per view
    assert all(d["guidance"]["reached"] for d in moves)


def check_lab_set_up(s, report, tmp_path, fast_config):
    """The set-up's own errors as a lab sees them, and against the simulated truth: the C-arm
    calibration removes the configured 1.7 mm error, the cannula tip and the registration come
    within a fraction of a millimetre; the results are in the session's report and in
    calibration files that a config loads."""
    import numpy as np

    from engine.config import load_config

    c, t, g = s["carm"], s["tool"], s["registration"]
    assert c["rms_px"] < 1.0 and c["truth"]["nominal"]["reprojection_detector_mm"] == pytest.approx(1.7, abs=1e-3)
    assert c["truth"]["calibrated"]["reprojection_detector_mm"] < 0.5          # from 1.7 mm
    assert c["truth"]["calibrated"]["distance_mm"] < 1.5 and c["truth"]["calibrated"]["angle_deg"] < 0.5
    assert t["pivot_rms_mm"] < 0.5 and t["check_error_mm"] < 0.5 and t["truth"]["tip_error_mm"] < 0.5
    assert t["truth"]["axis_error_deg"] < 0.5
    assert g["method"] == "markers" and g["fre_mm"] < 0.3 and g["truth"]["corridor_tre_max_mm"] < 0.5
    assert report["setup"]["registration"]["method"] == "markers"
    assert [x["kind"] for x in report["setup"]["calibrations"]] == ["carm", "tool"]
    assert [x["file"] for x in report["setup"]["calibrations"]] == [s["files"]["carm"], s["files"]["tool"]]
    cfg_path = tmp_path / "calibrated.yaml"            # the files load into a config: the values used
    data = yaml.safe_load(fast_config.read_text())
    data["carm"]["calibration_file"] = s["files"]["carm"]
    data["tool"]["calibration_file"] = s["files"]["tool"]
    data["registration"] = {"file": s["files"]["registration"]}
    cfg_path.write_text(yaml.safe_dump(data))
    cfg = load_config(cfg_path)
    assert np.allclose(cfg.carm.T_C_Source.matrix, c["T_C_Source"]) and np.allclose(cfg.tool.tip_mm, t["tip_mm"], atol=1e-3)
    assert cfg.registration.state == "known" and np.allclose(cfg.registration.T_P_Pre.matrix, g["T_P_Pre"])

