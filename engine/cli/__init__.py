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


def vector(n: int):
    """argparse type: ``n`` finite numbers in one comma-separated value (``--entry=-12.5,40,-3``)."""
    import argparse
    import math

    def parse(text: str) -> tuple[float, ...]:
        parts = [p.strip() for p in text.split(",")]
        try:
            v = tuple(float(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {n} comma-separated numbers, got {text!r}") from None
        if len(v) != n:
            raise argparse.ArgumentTypeError(f"must be {n} comma-separated numbers, got {len(v)} in {text!r}")
        if not all(math.isfinite(x) for x in v):
            raise argparse.ArgumentTypeError(f"must be finite numbers, got {text!r}")
        return v
    return parse


def positive_list(text: str) -> tuple[float, ...]:
    """argparse type: one or more comma-separated finite numbers > 0 (``--lengths 60,90``)."""
    import argparse
    import math

    try:
        v = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated numbers, got {text!r}") from None
    if not v or not all(math.isfinite(x) and x > 0 for x in v):
        raise argparse.ArgumentTypeError(f"must be finite numbers > 0, got {text!r}")
    return v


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
