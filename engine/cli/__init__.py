"""Command-line subcommands (Qt-free). Each module exposes ``add_arguments(parser)`` and
``run(args) -> int``; ``main.py`` wires them. Heavy imports happen inside ``run``.

Exit codes (DESIGN.md): 0 success; 2 bad input or usage (one ``error: ...`` line on stderr);
1 an unexpected failure (one line plus a log file path).
"""


class UsageError(Exception):
    """Bad input from the user: printed as one ``error: ...`` line, exit code 2."""


def int_at_least(lo: int):
    """argparse type: an integer >= ``lo`` (a bad value is one usage line, exit 2)."""
    import argparse

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {n}")
        return n
    return parse


seed = int_at_least(0)          # --seed: numpy's seeds are unsigned


def non_negative(text: str) -> float:
    """argparse type for durations: a finite number >= 0."""
    import argparse
    import math

    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return x


def output_file(text: str, suffixes: tuple[str, ...] = (".yaml", ".yml")):
    """An output path whose folder exists and whose name ends in one of ``suffixes``
    (a bad one is a UsageError, so nothing is computed for a file that cannot be written)."""
    from pathlib import Path

    p = Path(text)
    if not p.name.lower().endswith(suffixes):
        raise UsageError(f"{p}: the output must end with {' or '.join(suffixes)}")
    if not p.parent.is_dir():
        raise UsageError(f"{p}: folder does not exist: {p.parent}")
    if p.is_dir():
        raise UsageError(f"{p}: is a folder")
    return p


def print_json(obj) -> None:
    """One JSON object on stdout (indented), as every ``--json`` prints it."""
    import json
    import sys

    json.dump(obj, sys.stdout, indent=1, allow_nan=False)
    sys.stdout.write("\n")
