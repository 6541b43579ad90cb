"""All-or-nothing outputs (engine/staged_files.py): nothing appears until every file is
written, a failure removes every temporary, and bad targets are refused up front."""

import stat

import numpy as np
import pytest

from engine.staged_files import OutputPathError, StagedFiles, check_target


def test_all_files_appear_together_owner_only(tmp_path):
    (tmp_path / "b.npy").write_bytes(b"old")
    with StagedFiles(mode=0o600) as st:
        a, b = st.temp(tmp_path / "a.png"), st.temp(tmp_path / "b.npy")
        assert a.name.startswith(".a.tmp-") and a.suffix == ".png" and a.parent == tmp_path
        assert b.name.startswith(".b.tmp-") and b.suffix == ".npy"
        a.write_bytes(b"png")
        np.save(b, np.arange(3))                       # numpy keeps the .npy suffix as given
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([a.name, b.name, "b.npy"])
        st.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.npy"]
    assert np.array_equal(np.load(tmp_path / "b.npy"), np.arange(3))
    assert stat.S_IMODE((tmp_path / "a.png").stat().st_mode) == 0o600


def test_a_failure_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with StagedFiles() as st:
            st.temp(tmp_path / "ct.nii.gz").write_bytes(b"ct")
            st.temp(tmp_path / "ct.plans.json").write_bytes(b"{}")
            raise RuntimeError("the third file could not be made")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OSError, match="not written"):   # a staged file never written
        with StagedFiles() as st:
            st.temp(tmp_path / "x.json")
            st.commit()
    assert list(tmp_path.iterdir()) == []


def test_nii_gz_keeps_its_double_suffix(tmp_path):
    with StagedFiles() as st:
        assert st.temp(tmp_path / "ct.nii.gz").name.endswith(".nii.gz")


def test_bad_targets_are_refused_before_any_work(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir.png").mkdir()
    for target, words in ((tmp_path / "none" / "a.png", "does not exist"),
                          (tmp_path / "file" / "a.png", "not a folder"),
                          (tmp_path / "dir.png", "is a folder")):
        with pytest.raises(OutputPathError, match=words):
            check_target(target, "--out")
    assert check_target(tmp_path / "new.png") == tmp_path / "new.png"
