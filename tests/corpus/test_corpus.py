"""Every bad input in the corpus gets exactly one ``error:`` line, exit code 2, no traceback,
and leaves nothing behind; every control input is still accepted.

The corpus is generated once per session into a temporary folder (``badinput.build``).
Commands run through ``badinput.runner`` (forked ``main.main`` with real file descriptors,
an address-space limit and a timeout); ``test_runner_matches_a_real_process`` checks that a
sample gives the same answer as ``python main.py`` started from scratch.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import badinput
from badinput import fixtures
from badinput.runner import Client

ROOT = Path(__file__).resolve().parents[2]
CASES = badinput.load_all()
CONTROLS = badinput.CONTROLS


def _tree(folder: Path) -> dict:
    """Every entry under ``folder``: relative path -> (kind, size, mtime_ns)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            out[str(p.relative_to(folder))] = ("d" if p.is_dir() else "f", st.st_size if not p.is_dir() else 0,
                                               st.st_mtime_ns if not p.is_dir() else 0)
    return out


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # pydicom warns while writing the broken tags
        argvs = badinput.build(root)
    home = tmp_path_factory.mktemp("home")           # a phantom cache or a session would land here
    client = Client(ROOT, env={"HOME": str(home)})
    shared = _tree(root / fixtures.SHARED)
    yield root, argvs, client, shared
    client.close()


def run_case(corpus, name):
    root, argvs, client, shared = corpus
    folder = root / name
    before = _tree(folder)
    result = client.run(argvs[name], folder)
    return result, before, _tree(folder), _tree(root / fixtures.SHARED) == shared


def assert_one_error_line(result, expect=()):
    err = result["stderr"]
    lines = err.strip().splitlines()
    assert result["rc"] == 2, f"exit {result['rc']}: {err[-1500:]}"
    assert len(lines) == 1, f"{len(lines)} stderr lines: {err[-1500:]}"
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in err and "MemoryError" not in err, err
    if expect:
        assert any(w in lines[0].lower() for w in expect), f"none of {expect} in: {lines[0]}"
    return lines[0]


def test_the_corpus_is_large_and_covers_every_area():
    groups = {c.group for c in CASES.values()}
    assert len(CASES) >= 150
    assert {"ct-nifti", "ct-nrrd", "ct-dicom", "ct-content", "config", "view", "drr-output",
            "phantom", "report"} <= groups
    assert all(c.expect for c in CASES.values()), "every case names the words of its refusal"


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_is_one_line_exit_2_and_nothing_written(corpus, name):
    result, before, after, shared_same = run_case(corpus, name)
    assert_one_error_line(result, CASES[name].expect)
    assert result["stdout"] == ""
    added = sorted(set(after) - set(before))
    changed = sorted(k for k in before if k in after and before[k] != after[k])
    assert not added and not changed and set(after) == set(before), \
        f"left behind: {added}, changed: {changed}, removed: {sorted(set(before) - set(after))}"
    assert shared_same, "a case changed the shared inputs"


@pytest.mark.parametrize("name", sorted(CONTROLS))
def test_real_inputs_are_still_accepted(corpus, name):
    result, before, after, _ = run_case(corpus, name)
    assert result["rc"] == 0, result["stderr"][-2000:]
    assert "error" not in result["stderr"].lower(), result["stderr"]
    argv = corpus[1][name]
    if "--out" in argv:
        assert (corpus[0] / name / argv[argv.index("--out") + 1]).is_file()
        assert not [k for k in after if ".tmp-" in k], "a temporary was left"


def test_refusals_happen_before_allocation(corpus):
    """The lying headers are refused by the size check itself, in a child that could not
    have allocated what they declare (``runner.ADDRESS_SPACE_GB``), using little memory."""
    for name in ("nifti-huge-declared-raw", "nifti-huge-declared-gz", "nrrd-huge-declared-raw",
                 "nrrd-huge-declared-gzip", "dicom-huge-declared", "nifti-gz-declares-more"):
        result, *_ = run_case(corpus, name)
        line = assert_one_error_line(result, ("declares",))
        assert "holds" in line or "supports" in line, line
        assert result["maxrss_kb"] < 600_000, (name, result["maxrss_kb"])


@pytest.mark.parametrize("name", ["nifti-huge-declared-raw", "content-photo-uint8", "config-duplicate-section",
                                  "view-reflection", "phantom-plans-is-folder", "report-header-garbage"])
def test_runner_matches_a_real_process(corpus, name):
    root, argvs, client, _ = corpus
    forked = client.run(argvs[name], root / name)
    real = subprocess.run([sys.executable, str(ROOT / "main.py"), *argvs[name]], cwd=root / name,
                          capture_output=True, text=True, timeout=120)
    assert (real.returncode, real.stderr, real.stdout) == (forked["rc"], forked["stderr"], forked["stdout"])
