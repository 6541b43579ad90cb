"""All-or-nothing output files: write each to a temporary beside its target, then rename all.

A command that writes several files (an image and its raw array; a CT and its plans) must
leave either all of them or none: a failure while writing any one removes every temporary,
and no target is touched until all are written. ``check_target`` refuses, before any work,
a target that cannot be a file (an existing folder, a missing or non-folder parent).

Temporaries are ``.<name>.tmp-<pid><suffix>`` so that writers which choose the format by the
suffix (OpenCV, numpy) still do. ``mode`` (e.g. 0o600, owner-only) is set on each file before
it is renamed into place; None leaves the writer's (umask) mode.
"""

from __future__ import annotations

import os
from pathlib import Path


class OutputPathError(ValueError):
    """A target path that cannot be written as a file; the message names it and why."""


def check_target(path, what: str = "output") -> Path:
    """Refuse (``OutputPathError``) a target that is a folder or whose parent is not one."""
    path = Path(path)
    parent = path.parent
    if not parent.exists():
        raise OutputPathError(f"{what}: folder does not exist: {parent}")
    if not parent.is_dir():
        raise OutputPathError(f"{what}: {parent} is not a folder")
    if path.is_dir():
        raise OutputPathError(f"{what}: {path} is a folder, not a file")
    return path


class StagedFiles:
    """``with StagedFiles() as st: write(st.temp(target)); ...`` then ``st.commit()``.

    Leaving the block without ``commit`` (an exception included) removes the temporaries.
    ``commit`` renames them in the order they were staged; each rename is atomic.
    """

    def __init__(self, mode: int | None = 0o600):
        self._mode = mode
        self._staged: list[tuple[Path, Path]] = []
        self._done = False

    def temp(self, target) -> Path:
        target = Path(target)
        suffix = "".join(target.suffixes[-2:]) if target.name.endswith(".nii.gz") else target.suffix
        stem = target.name[: len(target.name) - len(suffix)] if suffix else target.name
        tmp = target.with_name(f".{stem}.tmp-{os.getpid()}{suffix}")
        self._staged.append((tmp, target))
        return tmp

    def commit(self) -> list[Path]:
        for tmp, _ in self._staged:
            if not tmp.is_file():
                raise OSError(f"{tmp.name} was not written")
            if self._mode is not None:
                os.chmod(tmp, self._mode)
        for tmp, target in self._staged:
            os.replace(tmp, target)
        self._done = True
        return [target for _, target in self._staged]

    def __enter__(self) -> "StagedFiles":
        return self

    def __exit__(self, *exc) -> None:
        if not self._done:
            for tmp, _ in self._staged:
                try:
                    tmp.unlink(missing_ok=True)
                except OSError:
                    pass       # a temp we cannot remove is left for the user to see; never raise over exc
