"""X-GuideAR console - command-line entry. Research use only - not for clinical use.

``python main.py`` opens the console on the built-in demo (config/default.yaml).
Subcommands are listed by ``python main.py --help``. Exit codes: 0 success; 2 bad input
or usage (one ``error: ...`` line on stderr); 1 an unexpected failure (one line plus the
path of a log file holding the details).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent
DEFAULT_CONFIG = ROOT / "config" / "default.yaml"

# name -> (module, help). Modules are imported only when their command runs.
COMMANDS = {
    "phantom": ("engine.cli.phantom_cmd", "write the built-in pelvis phantom CT and its S2AI plans"),
    "drr": ("engine.cli.drr_cmd", "render a DRR of a CT for one view"),
    "bench": ("engine.cli.bench_cmd", "DRR and engine speed on this machine"),
    "track": ("engine.cli.track_cmd", "connect to a tracking source and report its health"),
    "autopilot": ("engine.cli.autopilot_cmd", "run a whole simulated procedure"),
    "report": ("engine.cli.report_cmd", "summary of a recorded session"),
    "record": ("engine.cli.record_cmd", "record a session on the configured tracker and C-arm, without the console"),
    "assess": ("engine.cli.assess_cmd", "maximum safe screw diameter along a trajectory"),
    "calibrate-carm": ("engine.cli.calibrate_carm_cmd", "C-arm source calibration (T_C_Source) from X-rays of a tracked sphere phantom"),
    "calibrate-pivot": ("engine.cli.calibrate_pivot_cmd", "cannula tip (pivot) and axis (spin) calibration from tracked poses"),
    "register-markers": ("engine.cli.register_markers_cmd", "CT-to-patient registration from the reference frame's spheres in the CT"),
    "register-xray": ("engine.cli.register_xray_cmd", "register the CT to the patient marker from X-rays (2D/3D)"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with the house rule for usage errors: one line on stderr, exit code 2."""

    def error(self, message):
        sys.stderr.write(f"error: {message} (see: {self.prog} --help)\n")
        raise SystemExit(2)


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    common = _Parser(add_help=False)
    common.add_argument("--config", default=argparse.SUPPRESS, metavar="FILE",
                        help=f"settings file (default: {DEFAULT_CONFIG.relative_to(ROOT)})")
    parser = _Parser(prog="main.py", parents=[common],
                     description="X-GuideAR operator console for S2AI screw placement. "
                                 "Research use only - not for clinical use.")
    parser.add_argument("--screenshot", metavar="PNG", help="open the console, save a screenshot "
                        "(VTK pixels included) once the CT is shown, and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    modules = {}
    for name, (modname, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, parents=[common], description=help_text)
        mod = importlib.import_module(modname)
        mod.add_arguments(p)
        modules[name] = mod
    return parser, modules


def _log_unexpected(exc: BaseException) -> Path:
    """Write the traceback to an owner-only file (tracebacks carry paths) and return its path."""
    import os
    import uuid

    log_dir = Path(tempfile.gettempdir()) / f"xguidear-logs-{os.getuid()}"
    log_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(log_dir, 0o700)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    path = log_dir / f"crash-{stamp}-{os.getpid()}-{uuid.uuid4().hex[:6]}.log"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("".join(traceback.format_exception(exc)))
    return path


def _check_display() -> None:
    """The console needs a display; say so in one line instead of letting Qt abort."""
    import os

    from engine.cli import UsageError

    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("QT_QPA_PLATFORM")):
        raise UsageError("no display: use `make run` (it starts a virtual display), or "
                         "`xvfb-run -a python main.py`, or set DISPLAY")


def main(argv=None) -> int:
    import faulthandler
    import signal

    if hasattr(signal, "SIGUSR1"):             # `kill -USR1 PID`: every thread's stack on stderr
        try:
            faulthandler.register(signal.SIGUSR1, all_threads=True)
        except (AttributeError, ValueError, OSError):   # stderr without a file (captured, closed)
            pass
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    from engine.calibration import CalibrationError
    from engine.cli import UsageError
    from engine.configschema import ConfigError
    from engine.ct.volume import CTLoadError
    from engine.geometry import GeometryError

    try:
        from engine.config import load_config

        args.cfg = load_config(getattr(args, "config", DEFAULT_CONFIG))
        if args.command is None:
            _check_display()
            from console.app import run_console

            return run_console(args.cfg, screenshot=args.screenshot)
        if args.command == "autopilot" and not args.headless:
            if args.skip_setup:                # the console autopilot always runs the lab set-up
                raise UsageError("--skip-setup: only with --headless")
            from console.autopilot import run_console_autopilot   # the console, clicked through

            return run_console_autopilot(args)
        return int(modules[args.command].run(args) or 0)
    except (UsageError, ConfigError, CTLoadError, GeometryError, CalibrationError) as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130
    except Exception as exc:  # the one place an unexpected failure becomes a message
        path = _log_unexpected(exc)
        sys.stderr.write(f"error: unexpected failure: {type(exc).__name__}: {exc} (details: {path})\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
