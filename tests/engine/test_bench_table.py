"""``bench --full``'s table: rows judged against their bars, the slow trials read from their files."""

import json

from engine import bench_table


def _doc(mono256=12.0, poly512=70.0, p95=40.0, block=50.0):
    res = [{"mode": m, "size": s, "ms_median": v, "rel_rms_percent": e}
           for (m, s, v, e) in (("mono", 256, mono256, 0.05), ("poly", 256, 20.0, None),
                                ("mono", 512, 80.0, 0.2), ("poly", 512, poly512, None))]
    return {"cts": [{"name": "grid", "backend": "cpu", "results": res, "poly_over_mono": {"256": 1.6, "512": 0.875}}],
            "preview_latency": {"fps_moving": 29.0, "latency_ms_p50": 20.0, "latency_ms_p95": p95,
                                "requests_per_s": 57.4},
            "gui": {"max_block_ms": block, "preview_fps": 31.0},
            "first_preview": {"shape": [512, 512, 133], "first_preview_after_ct_s": 0.9},
            "memory": {"peak_rss_mb": 1500.0}, "trials": {}}


def test_each_row_is_judged_against_its_bar():
    rows = {r["measure"]: r for r in bench_table.rows(_doc())}
    assert rows["DRR mono 256² (grid, cpu)"]["pass"] is True              # 12 <= 35
    assert rows["DRR poly 512² (grid, cpu)"]["pass"] is False             # 70 > 60
    assert rows["DRR poly 256² (grid, cpu)"]["pass"] is None              # no bar
    assert rows["DRR poly ÷ mono, 512²"]["value"] == 0.88 and rows["DRR poly ÷ mono, 512²"]["pass"] is True
    worst = rows["DRR error vs 0.25 mm reference (worst)"]
    assert worst["value"] == 0.2 and worst["pass"] is False               # the worst of 0.05 and 0.2
    assert rows["preview fps during motion (engine)"]["pass"] is False    # 29 < 30
    assert rows["preview fps during motion (engine)"]["note"] == "the sweep asked for 57 frames/s"
    assert rows["preview fps in the console during motion"]["note"] == ""   # an older result: not known
    assert rows["tracking → preview latency p95"]["pass"] is True
    assert rows["GUI thread's longest block (console, software OpenGL)"]["pass"] is False   # 50 > 33
    assert rows["GUI thread's longest block (console, software OpenGL)"]["note"] == "hunting only"   # an older result
    assert rows["first preview after the CT is read (512×512×133)"]["pass"] is True
    assert rows["peak RSS, 512×512×400 CT rendered"]["pass"] is True


def test_the_gui_block_is_the_longer_of_hunting_and_aligning_and_says_which():
    doc = _doc(block=30.0)
    doc["gui"]["phases"] = {"hunt": {"max_block_ms": 21.0}, "align": {"max_block_ms": 30.0}}
    row = {r["measure"]: r for r in bench_table.rows(doc)}["GUI thread's longest block (console, software OpenGL)"]
    assert row["pass"] is True and row["value"] == 30.0
    assert row["note"] == "hunting 21.0 ms, aligning 30.0 ms"


def test_slow_trials_come_from_their_files_and_a_missing_one_says_how_to_make_it(tmp_path):
    kill = {"utc": "2026-12-15T10:00:00Z", "modes": [
        {"mode": "headless", "trials": 21, "failed": 0, "killed": 20, "finished": 1, "shots_on_disk": 90,
         "decisions_logged": 120, "details": [{"big": 1}]},
        {"mode": "console", "trials": 20, "failed": 1, "killed": 19, "finished": 0, "shots_on_disk": 80,
         "decisions_logged": 99}],
        "sigterm": [{"kind": "console", "exit_s": 1.2}, {"kind": "record", "failed": "journal ends with None"}]}
    (tmp_path / "autopilot_kill.json").write_text(json.dumps(kill))
    (tmp_path / "soak.json").write_text("{not json")
    trials = bench_table.latest_trials(tmp_path)
    assert "details" not in trials["autopilot_kill"]["modes"][0]                  # the table needs no per-trial list
    assert "bench/soak.py --json bench/out/soak.json" in trials["soak"]["missing"]  # unreadable = missing
    assert "missing" in trials["igtl_fuzz"] and "missing" in trials["kill_resume"]
    doc = _doc()
    doc["trials"] = trials
    rows = {r["measure"]: r for r in bench_table.rows(doc)}
    assert rows["SIGKILL trials, headless autopilot: sessions read back complete"]["pass"] is True
    con = rows["SIGKILL trials, console autopilot: sessions read back complete"]
    assert con["value"] == "19/20" and con["pass"] is False
    term = rows["SIGTERM closes the session (console, console autopilot, record)"]
    assert term["value"] == "1/2" and term["pass"] is False
    text = bench_table.format_table(bench_table.rows(doc), bench_table.machine_info(opengl=False))
    assert "| DRR poly 512² (grid, cpu) | 70.0 ms | ≤ 60 | **no** |" in text
    assert "soak (not run yet)" in text and "Machine: " in text


def test_table_only_rereads_the_trials_into_the_last_full_document(tmp_path, capsys):
    import argparse

    import pytest

    from engine.cli import UsageError
    from engine.cli import bench_cmd

    p = argparse.ArgumentParser()
    bench_cmd.add_arguments(p)
    with pytest.raises(UsageError, match="bench_full.json"):
        bench_cmd.run(p.parse_args(["--table-only", "--out-dir", str(tmp_path)]))
    doc = _doc()
    doc["machine"] = bench_table.machine_info(opengl=False)
    (tmp_path / "bench_full.json").write_text(json.dumps(doc))
    (tmp_path / "kill_resume.json").write_text(json.dumps({"trials": 20, "failed": 0, "utc": "now"}))
    assert bench_cmd.run(p.parse_args(["--table-only", "--out-dir", str(tmp_path)])) == 0
    printed = capsys.readouterr().out
    assert "| SIGKILL + resume trials, session writer (now) | 20/20 | 20/20 | yes |" in printed
    again = json.loads((tmp_path / "bench_full.json").read_text())
    assert again["trials"]["kill_resume"]["trials"] == 20 and again["table"]
    assert (tmp_path / "bench_full.md").read_text().startswith("| measure | value | bar | met |")


def test_the_benchmarks_sweep_moves_at_constant_speed_within_its_range():
    from types import SimpleNamespace

    from engine.bench_latency import SWEEP_ANGULAR_DEG_S, SWEEP_ORBITAL_DEG_S, hunting_sweep

    base = SimpleNamespace(orbital=5.0, angular=-3.0, lift=100.0, wigwag=0.0, inout=10.0)
    dt = 1 / 60
    js = [hunting_sweep(base, i * dt) for i in range(60 * 8)]
    orb = [j["orbital"] - 5.0 for j in js]
    ang = [j["angular"] + 3.0 for j in js]
    assert orb[0] == 0.0 and ang[0] == 0.0
    assert max(orb) <= 10.0 + 1e-9 and min(orb) >= -10.0 - 1e-9 and max(orb) > 9.5 and min(orb) < -9.5
    assert max(ang) <= 12.0 + 1e-9 and min(ang) >= -12.0 - 1e-9
    # hand: 25°/s and 15°/s at 60 Hz are 0.4167° and 0.25° per update, except across a turn
    steps = [abs(b - a) for a, b in zip(orb, orb[1:])]
    assert sum(abs(x - 25.0 * dt) < 1e-9 for x in steps) >= len(steps) - 10
    assert max(steps) <= 25.0 * dt + 1e-9 and SWEEP_ORBITAL_DEG_S == 25.0 and SWEEP_ANGULAR_DEG_S == 15.0
    assert all(j["lift"] == 100.0 and j["inout"] == 10.0 and j["wigwag"] == 0.0 for j in js)


def test_the_gui_benchmark_runs_both_phases_and_reports_the_longer_block(monkeypatch):
    """``bench --gui-seconds`` runs the console once hunting and once aligning; its block is
    the longer of the two (a hunt-only figure hid the 60 ms alignment blocks), and a phase that
    failed says which."""
    import subprocess
    from types import SimpleNamespace

    from engine.cli import bench_cmd

    ran = []

    def fake_run(cmd, **kw):
        phase = cmd[cmd.index("--phase") + 1]
        ran.append(phase)
        block = {"hunt": 22.0, "align": 31.0}[phase]
        return SimpleNamespace(returncode=0, stderr="", stdout=json.dumps(
            {"phase": phase, "max_block_ms": block, "preview_fps": 35.0 if phase == "hunt" else 0.0,
             "overlay_events": 1800, "view3d_frames": 90}))

    monkeypatch.setattr(subprocess, "run", fake_run)
    out = bench_cmd._gui_block(SimpleNamespace(gui_seconds=30.0, config=None), lambda msg: None)
    assert ran == ["hunt", "align"]
    assert out["max_block_ms"] == 31.0 and out["preview_fps"] == 35.0
    assert out["phases"]["hunt"]["max_block_ms"] == 22.0 and out["phases"]["align"]["max_block_ms"] == 31.0
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: SimpleNamespace(
        returncode=1 if "align" in cmd else 0, stderr="Traceback\nRuntimeError: no display",
        stdout=json.dumps({"max_block_ms": 20.0, "preview_fps": 30.0})))
    assert bench_cmd._gui_block(SimpleNamespace(gui_seconds=1.0, config=None),
                                lambda msg: None) == {"error": "align: RuntimeError: no display"}
