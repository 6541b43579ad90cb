"""The headless autopilot run: a whole simulated procedure on the engine alone, its files.

:func:`run_headless` checks that the config describes the simulated OR (``tracking.source``
and ``xray.source`` ``sim``, a CT with S2AI plans: the built-in phantom; the registration
known, from the CT's markers, or unknown: then registered from X-rays in the procedure),
builds the stack on a
:class:`~engine.autopilot.headless.ManualClock` with its session in ``OUT/session``, runs the
lab set-up first (:class:`~engine.autopilot.calibration_run.LabSetup`: C-arm, cannula and
registration measured in the simulated OR and used for the procedure; ``calibrate=False``
skips it), then :class:`~engine.autopilot.script.ProcedureScript` for the sides asked,
stops the stack (closing the session) and writes ``OUT/report.json`` (``report/1``, from the
session as recorded, read back like ``main.py report`` does), ``OUT/autopilot.json`` (the
script's decisions: every preview look, shot verdict and alignment check, with the
criteria's measures; ``setup``: the set-up's errors and their comparison with the simulated
truth; ``registration_xray``: the registration from X-rays, when the procedure made one, and
its errors against the truth) and the set-up's results as calibration files a config can load
(``OUT/calibration/{SOURCE,TOOL,REG}.yaml``). The report is written even when the script
stops early (the session holds what was done). Blocks the calling thread; seconds to minutes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from engine.autopilot.operator import AutopilotError
from engine.config import Config

SCHEMA = "autopilot/1"


class AutopilotSetupError(Exception):
    """The config or the output folder cannot host a simulated procedure (one line)."""


@dataclass
class AutopilotResult:
    """``report``: the report/1 dict; ``summary``: the autopilot/1 dict (also in
    autopilot.json); ``error``: why the script stopped early (None: it finished)."""

    report: dict
    summary: dict
    error: Optional[str]


def check_config(cfg: Config) -> None:
    """Raise AutopilotSetupError unless ``cfg`` is a simulated OR the autopilot can drive."""
    if cfg.tracking.source != "sim":
        raise AutopilotSetupError(f"autopilot needs tracking.source 'sim', not {cfg.tracking.source!r}")
    if cfg.xray.source != "sim":
        raise AutopilotSetupError(f"autopilot needs xray.source 'sim', not {cfg.xray.source!r}")


def check_out(out: Path) -> Path:
    """The session folder ``out/session``; AutopilotSetupError when ``out`` is a file or
    already holds a session."""
    if out.exists() and not out.is_dir():
        raise AutopilotSetupError(f"--out {out} is a file, not a folder")
    session = out / "session"
    if session.exists() and (not session.is_dir() or any(session.iterdir())):
        raise AutopilotSetupError(f"--out {out} already holds a session ({session}); choose a new folder")
    return session


def _write_json(path: Path, data: dict) -> None:
    from engine.session_store import atomic_write, to_json

    atomic_write(path, to_json(data))


def prepare(cfg: Config, out, sides: Sequence[str]):
    """Check the setup and load the CT: ``(ct, out, session_dir)``. AutopilotSetupError
    before anything is written when the config, the CT's plans or ``out`` will not do."""
    from engine.ct.source import load_configured_ct

    check_config(cfg)
    out = Path(out).expanduser()
    session_dir = check_out(out)
    ct = load_configured_ct(cfg)
    if ct.registration is not None and not ct.registration.known:     # state markers, no frame found
        raise AutopilotSetupError(f"autopilot needs a registered CT: {ct.registration.details.get('error')}")
    if not ct.plans or any(s not in ct.plans for s in sides):
        raise AutopilotSetupError(f"autopilot needs S2AI plans for {', '.join(sides)} beside the CT "
                                  f"({ct.label} has none): use the built-in phantom")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AutopilotSetupError(f"cannot create --out {out} ({exc.strerror or exc})") from None
    return ct, out, session_dir


def run_script(op, plans, sides: Sequence[str], seed: int, calibrate: bool = True):
    """Run the lab set-up (unless ``calibrate`` is False) and then the procedure script on an
    operator with a stack: ``(error or None, decisions log)``; the set-up's summary is the
    log's ``{"event": "setup", ...}`` entry (``finish`` moves it to autopilot.json's ``setup``);
    its files go to ``calibration/`` beside the session folder (``OUT/calibration``)."""
    from engine.autopilot.calibration_run import LabSetup
    from engine.autopilot.script import ProcedureScript

    log: list[dict] = []
    if calibrate:
        lab = LabSetup(op, seed, files_dir=Path(op.stack.session.folder).parent / "calibration")
        try:
            log = lab.log + [lab.run()]
        except AutopilotError as exc:
            return f"set-up: {exc.reason}", lab.log
    script = ProcedureScript(op, plans, np.random.default_rng(seed))
    try:
        return None, log + script.run(sides)
    except AutopilotError as exc:
        return exc.reason, log + script.log


def finish(cfg: Config, out: Path, session_dir: Path, sides, seed: int, error, log, simulated_s: float,
           wall_s: float, **extra) -> AutopilotResult:
    """Read the session back (as ``main.py report`` does) and write report.json and autopilot.json."""
    from engine.report import build_report
    from engine.session import Session

    session = Session.open(session_dir, readonly=True)
    report = build_report(session, include_patient_identity=cfg.report.include_patient_identity)
    setup = next((d for d in log if d.get("event") == "setup"), None)
    xreg = [d for d in log if d.get("event") == "xray_registration"]
    summary = {"schema": SCHEMA, "research_use_only": True, "out": str(out), "session": str(session_dir),
               "sides": list(sides), "seed": int(seed), "finished": error is None, "error": error,
               "clock": "simulated", "simulated_s": round(simulated_s, 3), "wall_s": round(wall_s, 3),
               **extra, "setup": None,
               "registration_xray": {k: v for k, v in xreg[-1].items() if k != "event"} if xreg else None,
               "decisions": [d for d in log if d is not setup]}
    if setup is not None:
        summary["setup"] = {k: v for k, v in setup.items() if k != "event"}
    _write_json(out / "report.json", report)
    _write_json(out / "autopilot.json", summary)
    return AutopilotResult(report, summary, error)


def run_headless(cfg: Config, out, sides: Sequence[str] = ("left", "right"), seed: int = 0,
                 calibrate: bool = True) -> AutopilotResult:
    """Run the procedure (see the module doc). Raises AutopilotSetupError before anything
    is written when the setup is wrong; a script that stops early (AutopilotError) still
    yields the report, with ``error`` set."""
    from engine.autopilot.headless import HeadlessOperator, ManualClock
    from engine.session_store import SessionError
    from engine.stack import build_stack

    ct, out, session_dir = prepare(cfg, out, sides)
    t0 = time.perf_counter()
    clock = ManualClock()
    try:
        stack = build_stack(cfg, session_dir, clock=clock, ct=ct)
    except SessionError as exc:                 # e.g. < session.min_free_gb free
        raise AutopilotSetupError(str(exc)) from None
    error, log = None, []
    try:
        stack.start()
        op = HeadlessOperator(stack, clock)
        try:
            error, log = run_script(op, stack.plans.as_dicts(), sides, seed, calibrate)   # the plans in use
        finally:
            op.close()
    finally:
        stack.stop()
    return finish(cfg, out, session_dir, sides, seed, error, log, clock(), time.perf_counter() - t0)
