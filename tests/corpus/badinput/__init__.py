"""The bad-input corpus: named cases, each a broken input plus the command a user would type.

Structure (to add cases, write a function in one of the ``cases_*.py`` modules here, or a
new ``cases_<area>.py`` module, which is picked up by name):

    @case("ct-nifti", "header declares 30000^3 voxels", expect=("declares",))
    def nifti_huge_declared(d: Path) -> list[str]:
        ...write the broken input into the empty folder d...
        return ["drr", "--ct", "ct.nii", "--view", VIEW, "--out", "out.png"]

- The function receives an empty folder ``d`` (the case's own), writes its inputs there and
  returns ``main.py``'s argv (paths relative to ``d``, which is the working directory when
  the command runs; ``fixtures.VIEW`` / ``fixtures.CT`` are good shared inputs).
- ``expect``: words, any of which must appear (case-insensitive) in the error line, so the
  case is refused for its own reason and not by accident.
- Every case must end with exit code 2, exactly one stderr line starting with ``error:``,
  no traceback, and the folder exactly as it was before the run (nothing half-written,
  no temporaries); ``test_corpus.py`` checks all of it.
- ``control(...)`` registers the opposite: inputs that must still be accepted (real-CT-like
  volumes, the phantom), so no rule can pass by refusing everything.

``build(root)`` writes every case into ``root/<name>/`` and a ``cases.json`` manifest;
``tests/corpus/make_corpus.py`` does that from the command line.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

CASES: dict[str, "Case"] = {}
CONTROLS: dict[str, "Case"] = {}


@dataclass(frozen=True)
class Case:
    """One corpus entry: ``make(folder) -> argv``; ``expect``: words of the error line."""

    name: str
    group: str
    what: str
    make: Callable[[Path], list]
    expect: tuple[str, ...] = ()


def _register(table: dict, group: str, what: str, expect=(), name: str | None = None):
    def deco(fn):
        key = name or fn.__name__.replace("_", "-")
        if key in CASES or key in CONTROLS:
            raise ValueError(f"corpus case {key!r} defined twice")
        table[key] = Case(key, group, what, fn, tuple(w.lower() for w in expect))
        return fn
    return deco


def case(group: str, what: str, expect=(), name: str | None = None):
    """Register a bad-input case (see the module docstring)."""
    return _register(CASES, group, what, expect, name)


def control(group: str, what: str, name: str | None = None):
    """Register an input that must be accepted: ``make(folder) -> argv`` exits 0."""
    return _register(CONTROLS, group, what, (), name)


def load_all() -> dict[str, Case]:
    """Import every ``cases_*`` module of this package (registering their cases)."""
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("cases_"):
            importlib.import_module(f"{__name__}.{info.name}")
    return CASES


def build(root: Path, names=None) -> dict[str, list]:
    """Write the shared inputs and each case (all, or ``names``) under ``root``; return
    ``{name: argv}`` and write ``root/cases.json`` (name, group, what, expect, argv)."""
    from . import fixtures

    load_all()
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    fixtures.write_shared(root / fixtures.SHARED)
    out, manifest = {}, []
    for table, kind in ((CASES, "bad"), (CONTROLS, "good")):
        for key, c in table.items():
            if names is not None and key not in names:
                continue
            folder = root / key
            folder.mkdir()
            argv = [str(a) for a in c.make(folder)]
            out[key] = argv
            manifest.append({"name": key, "kind": kind, "group": c.group, "what": c.what,
                             "expect": list(c.expect), "argv": argv})
    (root / "cases.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return out
