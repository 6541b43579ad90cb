"""``python main.py assess --ct CT --entry=X,Y,Z --target=X,Y,Z``: maximum safe screw diameter.

Entry and target in the CT's LPS mm; the screw starts at the entry and points at the
target (DESIGN.md, "assess"). ``--lengths`` (default: the config's, 60,90 mm). ``--ct
phantom`` takes the built-in phantom at the config's voxel size. The CT's distance map is
built once (seconds) and cached in ``assessment.cache_folder``; ``--json`` prints one
``assess/1`` object (resources/schemas/assess.schema.json).
"""

from __future__ import annotations

import json
import sys

from engine.cli import UsageError, positive_list, vector


def add_arguments(p) -> None:
    p.add_argument("--ct", required=True, metavar="CT",
                   help="CT file (.nii, .nii.gz, .nrrd), DICOM folder, or 'phantom'")
    p.add_argument("--entry", required=True, type=vector(3), metavar="X,Y,Z", help="entry point, LPS mm")
    p.add_argument("--target", required=True, type=vector(3), metavar="X,Y,Z",
                   help="a point the screw points at, LPS mm")
    p.add_argument("--lengths", type=positive_list, default=None, metavar="L1,L2",
                   help="screw lengths in mm (default: the config's assessment.lengths_mm, 60,90)")
    p.add_argument("--json", action="store_true", help="print an assess/1 JSON object")
    p.add_argument("--no-cache", action="store_true", help="build the distance map without the cache")


def _volume(args):
    import dataclasses

    cfg = args.cfg
    if args.ct == "phantom":
        from engine.ct.source import load_configured_ct

        return load_configured_ct(dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, path="phantom")),
                                  register=False).volume
    from engine.ct.io import load_ct

    return load_ct(args.ct, nrrd_space=cfg.ct.nrrd_space)      # CTLoadError on a bad CT


def run(args) -> int:
    import time

    from engine.assessment import AssessmentError, Assessor, MaskParams, load_or_build, unit_axis

    a = args.cfg.assessment
    lengths = args.lengths or tuple(a.lengths_mm)
    try:
        unit_axis(args.entry, args.target)
    except AssessmentError as exc:
        raise UsageError(str(exc)) from None
    short = [L for L in lengths if L <= a.exclude_mm]
    if short:
        raise UsageError(f"--lengths: a screw of {short[0]:g} mm is not longer than the "
                         f"{a.exclude_mm:g} mm that are not assessed")
    volume = _volume(args)
    t0 = time.perf_counter()
    cache = None if args.no_cache else args.cfg.resolve(a.cache_folder)
    try:
        dmap, cached = load_or_build(volume, MaskParams.from_config(a), cache, args.cfg.threads.numba)
        result = Assessor.from_config(dmap, a).assess(args.entry, args.target, lengths)
    except AssessmentError as exc:
        raise UsageError(f"{args.ct}: {exc}") from None
    seconds = time.perf_counter() - t0
    if args.json:
        doc = {"schema": "assess/1", "ct_sha256": dmap.key.get("ct_sha256", ""),
               "entry": list(result.entry), "target": [float(v) for v in args.target],
               "direction": [round(v, 6) for v in result.direction],
               "results": [r.to_json() for r in result.results],
               "distance_map": {"cached": cached, "seconds": round(seconds, 3)}}
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    e = ", ".join(f"{v:.1f}" for v in result.entry)
    print(f"screw from ({e}) mm toward the target; first {a.exclude_mm:g} mm not assessed")
    for r in result.results:
        note = " (beyond the CT: counted as no bone)" if r.beyond_ct else ""
        verdict = "breach: the axis enters the cortex" if r.breach else \
            f"max safe diameter {r.max_safe_diameter_mm:.2f} mm"
        print(f"  {r.length_mm:g} mm: {verdict}, narrowest at {r.narrowest_at_mm:.1f} mm{note}")
    print(f"distance map: {'cached' if cached else 'built'} ({seconds:.1f} s)")
    return 0
