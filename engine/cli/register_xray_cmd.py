"""``python main.py register-xray --ct CT --shots DIR --init REG.yaml --out REG.yaml [--json]``.

2D/3D registration (DESIGN.md "CLI contract"): finds the ``T_P_Pre`` whose DRRs match the
shots in DIR (``NN.png`` detector intensities + ``NN.json`` with ``K``, size and
``T_P_source``), starting from ``--init``. Writes ``--out`` (``registration: {state: known,
T_P_Pre}``, atomically) only when the result passes the trust checks; a refused result is
exit 2 with its reasons on one line (and, with ``--json``, the document with
``"accepted": false``). Settings: the config's ``registration_xray`` section,
``threads.numba`` and ``drr.backend``; ``--threads`` overrides the thread count.
"""

from __future__ import annotations

import json
import sys
import time

from engine.cli import UsageError, int_at_least


def add_arguments(p) -> None:
    p.add_argument("--ct", required=True, metavar="CT", help="CT file (.nii, .nii.gz, .nrrd) or DICOM folder")
    p.add_argument("--shots", required=True, metavar="DIR", help="folder of NN.png + NN.json shots")
    p.add_argument("--init", required=True, metavar="REG.yaml", help="start: registration: {state: known, T_P_Pre: 4x4}")
    p.add_argument("--out", required=True, metavar="REG.yaml", help="the result, written only when accepted")
    p.add_argument("--json", action="store_true", help="print the register/1 document on stdout")
    p.add_argument("--threads", type=int_at_least(1), default=None, metavar="N",
                   help="CPU threads (default: the config's threads.numba)")


def _check_paths(args):
    from pathlib import Path

    out = Path(args.out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise UsageError(f"--out must be a .yaml file, got {out.name}")
    if not out.parent.is_dir():
        raise UsageError(f"folder does not exist: {out.parent}")
    init = Path(args.init)
    if not init.is_file():
        raise UsageError(f"--init file not found: {init}")
    return init, out


def run(args) -> int:
    from engine.config import Config
    from engine.registration_file import read_registration, write_registration

    t0 = time.monotonic()
    cfg = getattr(args, "cfg", None) or Config()
    init, out = _check_paths(args)
    T0 = read_registration(init)              # ConfigError: unreadable or bad content

    from engine.registration_xray.shots import read_shot_folder
    from engine.xray.source import XRayImportError

    try:
        shots = read_shot_folder(args.shots)  # GeometryError for a bad K / T
    except XRayImportError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot read {args.shots}: {exc.strerror or exc}") from None

    from engine.ct.io import load_ct
    from engine.registration_xray import register_xray

    volume = load_ct(args.ct, nrrd_space=cfg.ct.nrrd_space)   # CTLoadError on a bad CT
    load_s = time.monotonic() - t0
    res = register_xray(volume, shots, T0, cfg.registration_xray,
                        threads=args.threads or cfg.threads.numba, backend=cfg.drr.backend)
    doc = {**res.to_dict(), "load_seconds": round(load_s, 3)}
    if args.json:
        sys.stdout.write(json.dumps(doc) + "\n")
    if not res.accepted:
        raise UsageError("registration refused: " + "; ".join(res.reasons))
    per_shot = ", ".join(f"{s.name} {s.similarity:.3f}" for s in res.shots)
    write_registration(out, res.T_P_Pre, [
        "register-xray: 2D/3D registration from X-rays (research use only)",
        f"similarity {res.similarity:.4f} (per shot: {per_shot}); moved {res.moved_mm:.1f} mm "
        f"from the start; {res.seconds:.1f} s"])
    if not args.json:
        print(f"registered from {len(shots)} shot(s): similarity {res.similarity:.3f} ({per_shot}), "
              f"moved {res.moved_mm:.1f} mm from the start, {res.seconds:.1f} s -> {out}")
    return 0
