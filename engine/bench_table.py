"""``bench --full``'s one table: the machine, the long trials' latest results, the rows and bars.

- :func:`machine_info`: CPU model, cores, RAM, OS, Python / numba / numpy / torch versions,
  the GPU (or none) and the OpenGL renderer the console's 3D view gets (asked of VTK in a
  child process, ``bench/gl_info.py``, under ``xvfb-run`` without a display: ``engine/``
  never imports VTK).
- :func:`latest_trials`: the slow trials are not run by ``bench``; each bench script writes
  its latest result as JSON into ``bench/out/`` (``autopilot_kill.json``, ``kill_resume.json``,
  ``soak.json``, ``igtl_fuzz.json``) and the table reads those, saying when and by which
  command each was made; a missing one is listed with the command that makes it.
- :func:`rows` / :func:`format_table`: one row per figure with its bar (the quality bars of
  DESIGN.md, the bench targets, the issue's numbers) and whether it is met.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRIALS = {"autopilot_kill": "bench/autopilot_kill.py --json bench/out/autopilot_kill.json",
          "kill_resume": "bench/kill_resume.py --json bench/out/kill_resume.json",
          "soak": "bench/soak.py --json bench/out/soak.json",
          "igtl_fuzz": "bench/igtl_fuzz.py --json bench/out/igtl_fuzz.json"}


def _read(path: str, key: str) -> str | None:
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                if line.startswith(key):
                    return line.split(":", 1)[1].strip() if ":" in line else line.split("=", 1)[1].strip('"\n ')
    except OSError:
        return None
    return None


def _child_json(cmd: list[str], timeout_s: float) -> dict:
    """Run a helper script; its last stdout line as JSON, or ``{"error": ...}``."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        if shutil.which("xvfb-run") is None:
            return {"error": "no display and no xvfb-run"}
        cmd = ["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24"] + cmd
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout_s:g} s"}
    lines = r.stdout.strip().splitlines()
    if r.returncode not in (0, 1) or not lines:
        return {"error": (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1]}
    try:
        return json.loads(lines[-1])
    except ValueError:
        return {"error": f"unreadable output: {lines[-1][:200]}"}


def machine_info(opengl: bool = True) -> dict:
    """What this machine is (see the module doc)."""
    import numba
    import numpy

    out = {"cpu": _read("/proc/cpuinfo", "model name") or platform.processor() or platform.machine(),
           "logical_cpus": os.cpu_count(), "physical_cores": None, "ram_gb": None,
           "os": (_read("/etc/os-release", "PRETTY_NAME") or platform.system()) + f" (kernel {platform.release()})",
           "python": platform.python_version(), "numba": numba.__version__, "numpy": numpy.__version__,
           "torch": None, "gpu": "none", "opengl_renderer": None}
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cores = {line.split(":")[1].strip() for line in f if line.startswith("core id")}
        out["physical_cores"] = len(cores) or None
        kb = _read("/proc/meminfo", "MemTotal")
        out["ram_gb"] = round(int(kb.split()[0]) / 2 ** 20, 1) if kb else None
    except (OSError, ValueError):
        pass
    try:
        import torch

        out["torch"] = torch.__version__
        if torch.cuda.is_available():
            out["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:
        out["torch"] = "not installed"
    if opengl:
        gl = _child_json([sys.executable, str(ROOT / "bench" / "gl_info.py")], 120)
        out["opengl_renderer"] = gl.get("renderer") or gl.get("error")
        out["opengl_version"] = gl.get("version")
    return out


def first_preview(timeout_s: float = 300) -> dict:
    """``bench/first_preview.py`` (the console opening a 512×512×133 CT) in its own process."""
    return _child_json([sys.executable, str(ROOT / "bench" / "first_preview.py")], timeout_s)


def latest_trials(out_dir: Path) -> dict:
    """Each slow trial's latest result from ``out_dir`` (see the module doc)."""
    out = {}
    for name, cmd in TRIALS.items():
        path = Path(out_dir) / f"{name}.json"
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            out[name] = {"missing": f"run `.venv/bin/python {cmd}`"}
            continue
        doc.pop("samples", None)
        for m in doc.get("modes", []):
            m.pop("details", None)
        out[name] = {"file": str(path), **doc}
    return out


def _row(measure, value, unit="", bar=None, ok=None, note=""):
    return {"measure": measure, "value": value, "unit": unit, "bar": bar, "pass": ok, "note": note}


def _asked(per_s) -> str:
    """The note of a preview-rate row: how many frames the C-arm's motion asked for."""
    return "" if per_s is None else f"the sweep asked for {per_s:.0f} frames/s"


def _le(v, limit):
    return None if v is None else v <= limit


def rows(doc: dict) -> list[dict]:
    """The table's rows from a ``bench --full`` document."""
    out = []
    grid = doc["cts"][-1]
    ms = {(r["mode"], r["size"]): r for r in grid["results"]}
    for mode in ("mono", "poly"):
        for size in (256, 512):
            r = ms[(mode, size)]
            bar = {("mono", 256): 35.0, ("mono", 512): 110.0, ("poly", 512): 60.0}.get((mode, size))
            out.append(_row(f"DRR {mode} {size}² ({grid['name']}, {grid['backend']})", round(r["ms_median"], 1),
                            "ms", bar and f"≤ {bar:g}", _le(r["ms_median"], bar) if bar else None))
    out.append(_row("DRR poly ÷ mono, 512²", round(grid["poly_over_mono"]["512"], 2), "", "≤ 1.4",
                    _le(grid["poly_over_mono"]["512"], 1.4)))
    errs = [r["rel_rms_percent"] for r in grid["results"] if r["rel_rms_percent"] is not None]
    if errs:
        out.append(_row("DRR error vs 0.25 mm reference (worst)", round(max(errs), 4), "%", "≤ 0.1",
                        _le(max(errs), 0.1)))
    for r in (doc.get("torch") or {}).get("results", []):
        out.append(_row(f"DRR {r['mode']} {r['size']}² (torch backend, {doc['torch']['backend']})",
                        round(r["ms_median"], 1), "ms", None, None, "informative: the GPU backend on the CPU"))
    lat = doc.get("preview_latency") or {}
    if "latency_ms_p95" in lat:
        out.append(_row("preview fps during motion (engine)", round(lat["fps_moving"], 1), "fps", "≥ 30",
                        lat["fps_moving"] >= 30, _asked(lat.get("requests_per_s"))))
        out.append(_row("tracking → preview latency p50", round(lat["latency_ms_p50"], 1), "ms"))
        out.append(_row("tracking → preview latency p95", round(lat["latency_ms_p95"], 1), "ms", "≤ 50",
                        _le(lat["latency_ms_p95"], 50)))
    gui = doc.get("gui") or {}
    if "max_block_ms" in gui:
        ph = gui.get("phases") or {}
        note = (f"hunting {ph['hunt']['max_block_ms']:.1f} ms, aligning {ph['align']['max_block_ms']:.1f} ms"
                if {"hunt", "align"} <= ph.keys() else "hunting only")
        out.append(_row("GUI thread's longest block (console, software OpenGL)", round(gui["max_block_ms"], 1),
                        "ms", "≤ 33", _le(gui["max_block_ms"], 33), note))
        out.append(_row("preview fps in the console during motion", round(gui["preview_fps"], 1), "fps", "≥ 30",
                        gui["preview_fps"] >= 30, _asked(gui.get("preview_requests_per_s"))))
    fp = doc.get("first_preview") or {}
    if fp.get("first_preview_after_ct_s") is not None:
        out.append(_row(f"first preview after the CT is read ({'×'.join(map(str, fp['shape']))})",
                        fp["first_preview_after_ct_s"], "s", "≤ 1", _le(fp["first_preview_after_ct_s"], 1.0)))
    mem = doc.get("memory") or {}
    if mem:
        out.append(_row("peak RSS, 512×512×400 CT rendered", round(mem["peak_rss_mb"]), "MB", "≤ 2048",
                        _le(mem["peak_rss_mb"], 2048)))
    out += _trial_rows(doc.get("trials") or {})
    return out


def _trial_rows(trials: dict) -> list[dict]:
    out = []
    ak = trials.get("autopilot_kill") or {}
    for m in ak.get("modes", []):
        ok = m["failed"] == 0 and m["killed"] >= 20
        out.append(_row(f"SIGKILL trials, {m['mode']} autopilot: sessions read back complete",
                        f"{m['trials'] - m['failed']}/{m['trials']}", "", "≥ 20 kills, 0 lost", ok,
                        f"{m['killed']} killed ({m.get('resumed', 0)} resumed), {m['finished']} finished first; "
                        f"{m['shots_on_disk']} shots, "
                        f"{m['decisions_logged']} logged decisions{', none lost' if ok else ''} "
                        f"({ak.get('utc', '?')})"))
    terms = ak.get("sigterm") or []
    if terms:
        good = sum("failed" not in t for t in terms)
        out.append(_row("SIGTERM closes the session (console, console autopilot, record)", f"{good}/{len(terms)}",
                        "", "all", good == len(terms),
                        "exit within " + f"{max((t.get('exit_s', 0) for t in terms), default=0):.1f} s"))
    kr = trials.get("kill_resume") or {}
    if "trials" in kr:
        out.append(_row("SIGKILL + resume trials, session writer", f"{kr['trials'] - kr['failed']}/{kr['trials']}",
                        "", "20/20", kr["failed"] == 0 and kr["trials"] >= 20, kr.get("utc", "")))
    so = trials.get("soak") or {}
    if "rss_growth_percent" in so:
        v = so["verdict"]
        out.append(_row(f"soak {so['minutes']:g} min: RSS growth after warm-up", so["rss_growth_percent"], "%",
                        "< 5", v["rss_growth_below_5_percent"],
                        f"{so['rss_mb_after_warmup']:.0f} → {so['rss_mb_end']:.0f} MB with {so['shots']} shots; "
                        f"{so['rss_per_shot_mb']:.1f} MB a shot kept, {so['rss_growth_percent_without_shots']:.1f} % "
                        f"without ({so.get('utc', '')})"))
        out.append(_row("soak: latency p95 first → last quarter",
                        f"{so['latency_ms_p95_first_quarter']:.0f} → {so['latency_ms_p95_last_quarter']:.0f}", "ms",
                        "stable", v["latency_p95_stable"]))
        out.append(_row("soak: queues, file descriptors, threads", "no growth" if v["no_queue_growth"] and
                        v["no_fd_growth"] and v["no_thread_growth"] else "growth", "", "no growth",
                        v["no_queue_growth"] and v["no_fd_growth"] and v["no_thread_growth"],
                        f"fd {so['fd_growth']:+d}, threads {so['native_thread_growth']:+d}"))
    fz = trials.get("igtl_fuzz") or {}
    for r in fz.get("runs", []):
        out.append(_row(f"OpenIGTLink fuzz, {'IgtlClient' if r['mode'] == 'tracking' else 'IgtlImageSource'}: "
                        "mutated messages, crashes", f"{r['mutated']}, {r['crashes']}", "", "≥ 100000, 0",
                        r["mutated"] >= 100_000 and r["crashes"] == 0 and r["passed"],
                        f"valid ratio {r['valid_ratio']:.3f}, traced peak {r['traced_peak_mib']:.2f} MiB, "
                        f"every rejection counted by kind ({fz.get('utc', '')})"))
    for name, t in trials.items():
        if "missing" in t:
            out.append(_row(f"{name} (not run yet)", "—", "", None, None, t["missing"]))
    return out


def format_table(table: list[dict], machine: dict) -> str:
    """The rows as a Markdown table, the machine under it."""
    lines = ["| measure | value | bar | met |", "|---|---|---|---|"]
    for r in table:
        met = "—" if r["pass"] is None else ("yes" if r["pass"] else "**no**")
        val = f"{r['value']} {r['unit']}".strip()
        note = f" ({r['note']})" if r["note"] else ""
        lines.append(f"| {r['measure']}{note} | {val} | {r['bar'] or '—'} | {met} |")
    m = machine
    lines.append("")
    lines.append(f"Machine: {m['cpu']}, {m['physical_cores']} cores / {m['logical_cpus']} logical CPUs, "
                 f"{m['ram_gb']} GB RAM, {m['os']}; Python {m['python']}, numba {m['numba']}, numpy {m['numpy']}, "
                 f"torch {m['torch']}; GPU: {m['gpu']}; OpenGL: {m['opengl_renderer']}.")
    return "\n".join(lines)
