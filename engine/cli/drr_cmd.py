"""``python main.py drr --ct CT --view VIEW.json --out IMG.png``: render one DRR.

Options (DESIGN.md, "CLI contract"): ``--raw RAW.npy`` (float32 H×W: mono ∫μ dl, poly
−ln(I/I0) of the noise-free intensity), ``--mode poly|mono`` (default poly), ``--step MM``
(default 1), ``--noise`` with ``--seed N`` (the PNG only), ``--repeat N`` (render N
times in one process, for timing from outside). Settings not given here (backend,
threads, kVp, thresholds, polarity) come from the config when main.py passed one.
"""

from __future__ import annotations

import sys
from pathlib import Path

from engine.cli import UsageError, int_at_least, seed
from engine.ct.io_common import one_line
from engine.staged_files import OutputPathError, StagedFiles, check_target


def add_arguments(p) -> None:
    p.add_argument("--ct", required=True, metavar="CT", help="CT file (.nii, .nii.gz, .nrrd) or DICOM folder")
    p.add_argument("--view", required=True, metavar="VIEW.json",
                   help='{"K": 3x3, "width": W, "height": H, "T_pre_source": 4x4}')
    p.add_argument("--out", required=True, metavar="IMG.png", help="8-bit display-windowed image")
    p.add_argument("--raw", metavar="RAW.npy", help="also save the raw float32 image")
    p.add_argument("--mode", choices=("poly", "mono"), default=None, help="default: poly (or the config's)")
    p.add_argument("--step", type=float, default=None, metavar="MM",
                   help="sampling step: spacing of the sampling planes along the volume axis the "
                        "rays run most nearly along (default 1 mm)")
    p.add_argument("--noise", action="store_true", help="add quantum and electronic noise to the PNG")
    p.add_argument("--seed", type=seed, default=None, metavar="N",
                   help="noise seed (only used with --noise)")
    p.add_argument("--repeat", type=int_at_least(1), default=1, metavar="N", help="render N times")
    p.add_argument("--backend", choices=("auto", "cpu", "torch"), default=None,
                   help="default: the config's (auto)")
    p.add_argument("--threads", type=int_at_least(1), default=None, metavar="N",
                   help="CPU threads (default: the config's threads.numba, 2)")
    p.add_argument("--kvp", type=int, choices=(60, 90, 120), default=None, help="tube voltage (poly)")
    p.add_argument("--bone-bright", action="store_true", help="radiograph look (default: bone dark, as a fluoroscope)")


def _settings(args) -> dict:
    cfg = getattr(args, "cfg", None)
    drr = getattr(cfg, "drr", None)
    threads = getattr(getattr(cfg, "threads", None), "numba", 2)

    def pick(cli, name, default):
        return cli if cli is not None else getattr(drr, name, default)

    return dict(mode=pick(args.mode, "mode", "poly"), step_mm=pick(args.step, "step_mm", 1.0),
                backend=pick(args.backend, "backend", "auto"), kvp=pick(args.kvp, "kvp", 90),
                threads=args.threads or threads,
                air_hu=getattr(drr, "air_threshold_hu", -800.0),
                bone_hu=getattr(drr, "bone_threshold_hu", 200.0),
                bone_dark=(not args.bone_bright) and getattr(drr, "bone_dark", True))


def _check_outputs(args) -> Path:
    """Refuse, before any work, outputs that cannot be written (wrong suffix, no folder)."""
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UsageError(f"--out must be a .png file, got {out.name}")
    if args.raw and Path(args.raw).suffix.lower() != ".npy":
        raise UsageError(f"--raw must be a .npy file, got {Path(args.raw).name}")
    if args.raw and Path(args.raw).resolve() == out.resolve():
        raise UsageError("--raw and --out name the same file")
    try:
        for p, what in [(out, "--out")] + ([(args.raw, "--raw")] if args.raw else []):
            check_target(p, what)
    except OutputPathError as exc:
        raise UsageError(str(exc)) from None
    return out


def run(args) -> int:
    import numpy as np

    from engine.drr.view import View

    s = _settings(args)
    if not (np.isfinite(s["step_mm"]) and 0.01 <= s["step_mm"] <= 50):
        raise UsageError(f"--step must be between 0.01 and 50 mm, got {s['step_mm']}")
    out = _check_outputs(args)
    view_path = Path(args.view)
    if not view_path.is_file():
        raise UsageError(f"view file not found: {view_path}" if not view_path.exists()
                         else f"view file is not a file: {view_path}")
    try:
        view = View.from_json(view_path)          # GeometryError on bad content
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {view_path}: {one_line(exc)}") from None

    from engine.ct.io import load_ct

    cfg_ct = getattr(getattr(args, "cfg", None), "ct", None)
    volume = load_ct(args.ct, nrrd_space=getattr(cfg_ct, "nrrd_space", None),
                     allow_non_ct=getattr(cfg_ct, "allow_non_ct", False))   # CTLoadError on a bad CT

    import cv2

    from engine.drr.display import DisplaySettings, to_display
    from engine.drr.noise import NoiseSettings, add_noise
    from engine.drr.physics import MaterialModel
    from engine.drr.projector import Projector

    try:
        materials = MaterialModel(air_below_hu=s["air_hu"], bone_from_hu=s["bone_hu"])
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        proj = Projector(volume, backend=s["backend"], threads=s["threads"], mode=s["mode"],
                         step_mm=s["step_mm"], kvp=s["kvp"], materials=materials)
    except ValueError as exc:                    # e.g. NaN in a float CT
        from engine.ct.volume import CTLoadError

        raise CTLoadError(args.ct, str(exc)) from None
    with proj:
        times = []
        for _ in range(args.repeat):
            img = proj.render(view)
            times.append(img.render_ms)
    shown = img.raw
    if args.noise:
        shown = add_noise(img.raw, NoiseSettings(), np.random.default_rng(args.seed))
    png = to_display(shown, DisplaySettings(bone_dark=s["bone_dark"]))
    # Derived from a patient's CT: owner-only, as sessions are; both files or neither.
    try:
        with StagedFiles(mode=0o600) as staged:
            if not cv2.imwrite(str(staged.temp(out)), png):
                raise OSError("the PNG encoder failed")
            if args.raw:
                np.save(staged.temp(args.raw), img.raw.astype(np.float32))
            staged.commit()
    except OSError as exc:
        raise UsageError(f"cannot write {out}{' / ' + str(args.raw) if args.raw else ''} "
                         f"({exc.strerror or exc})") from None
    if args.repeat > 1:
        sys.stderr.write(f"{args.repeat} renders ({img.backend}): median "
                         f"{float(np.median(times)):.1f} ms, first {times[0]:.1f} ms\n")
    return 0
