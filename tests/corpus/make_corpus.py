"""Write the bad-input corpus: ``python tests/corpus/make_corpus.py OUT_DIR [--list] [NAME ...]``.

Every case is generated here (no binary is committed): ``OUT_DIR/<case>/`` holds its inputs,
``OUT_DIR/_shared/`` the good CT, view and session the cases refer to, and
``OUT_DIR/cases.json`` the manifest (name, kind bad|good, group, what, expected words, argv).
Run a case by hand from its folder: ``cd OUT_DIR/<case> && python ROOT/main.py <argv>``.
The cases themselves are in ``tests/corpus/badinput/cases_*.py``; ``test_corpus.py`` runs them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def main(argv=None) -> int:
    for p in (str(HERE), str(ROOT)):
        if p not in sys.path:
            sys.path.insert(0, p)
    import badinput

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", help="folder to write (must not exist)")
    ap.add_argument("names", nargs="*", help="only these cases")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    args = ap.parse_args(argv)
    cases = badinput.load_all()
    if args.list or not args.out:
        for table, kind in ((cases, "bad"), (badinput.CONTROLS, "good")):
            for name, c in table.items():
                print(f"{kind:4} {c.group:12} {name:36} {c.what}")
        print(f"{len(cases)} bad-input cases, {len(badinput.CONTROLS)} controls")
        return 0
    out = Path(args.out)
    if out.exists():
        ap.error(f"{out} exists; give a new folder")
    built = badinput.build(out, set(args.names) if args.names else None)
    print(f"wrote {len(built)} cases under {out} (manifest: {out / 'cases.json'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
