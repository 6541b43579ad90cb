"""DICOM X-ray source: import a file on demand, or watch the C-arm's export folder.

Watching is polling (``os.scandir`` every ``xray.dicom.scan_interval_s`` of the injectable
``clock``; no inotify, so network shares work). A file is read once its size and mtime
have not changed for ``settle_s`` — an exporter writing it in pieces is waited for — and
each file (name + inode) is read exactly once, good or bad: a bad file is counted, logged
(under an anonymous tag: exporters put patient names in file names) and never retried.
Files already in the folder when watching starts are earlier exports and are skipped;
hidden files (``.name``) and empty files are not candidates.

``t_exposure`` of a watched file (DESIGN.md "Time"): when the scan first saw it — even
half-written — minus the configured export delay ``xray.latency_s``, on ``clock`` (the
console's clock, which every tracking sample is on). A multi-frame file read frame by
frame (``xray.dicom.multiframe: each``) gives one image per frame, timed back from there.
An imported file (``import_file``) is stamped now, with a warning: its poses are those at
import.

Threads: everything runs on the owner's thread inside ``poll()`` / ``import_file()``.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from engine.config import Config
from engine.xray.dicom_read import read_dicom, read_dicom_frames
from engine.xray.source import XRayImage, XRayImportError, XRaySource, XRaySourceError, anonymous_name

log = logging.getLogger(__name__)


@dataclass
class _Pending:
    signature: tuple[int, int]      # (size, mtime_ns)
    first_seen: float
    stable_since: float


class DicomSource(XRaySource):
    """DICOM files in, :class:`XRayImage`s out (``poll()`` for the watched folder)."""

    def __init__(self, cfg: Config, clock: Callable[[], float] = time.monotonic,
                 folder: str | os.PathLike | None = None):
        super().__init__("dicom")
        self.cfg = cfg
        self.settings = cfg.xray.dicom
        self.clock = clock
        name = folder if folder is not None else self.settings.folder
        self.folder = cfg.resolve(str(name)) if name else None
        self._pending: dict[tuple[str, int], _Pending] = {}
        self._done: set[tuple[str, int]] = set()
        self._last_scan = -float("inf")
        self._scan_failing = False
        self._started = False
        self.skipped_at_start = 0

    # -- XRaySource ----------------------------------------------------------------------
    def start(self) -> None:
        """Begin watching (if a folder is configured): what is there now is skipped.
        Raises XRaySourceError if the folder does not exist."""
        if self._started:
            return
        if self.folder is not None:
            if not self.folder.is_dir():
                raise XRaySourceError(self.name, f"watch folder {self.folder} is not a folder")
            existing = self._entries()
            self._done.update(existing)
            self.skipped_at_start = len(existing)
            if existing:
                log.info("%s: %d file(s) already in the watch folder left alone", self.name, len(existing))
        self._started = True

    def stop(self) -> None:
        self._started = False
        self._pending.clear()

    def poll(self) -> list[XRayImage]:
        if self._started and self.folder is not None:
            now = self.clock()
            if now - self._last_scan >= self.settings.scan_interval_s:
                self._last_scan = now
                self._scan(now)
        return super().poll()

    # -- on demand -----------------------------------------------------------------------
    def import_file(self, path) -> XRayImage:
        """Read one file now (not queued); raises XRayImportError (counted) if unusable."""
        try:
            img = read_dicom(path, self.cfg, self.clock())
        except XRayImportError as exc:
            self._reject(exc.reason, anonymous_name(Path(path).name))
            raise
        img.warnings.append("imported file: exposure time unknown, poses taken at import")
        return self._deliver(img, queue=False)

    # -- watching ------------------------------------------------------------------------
    def _entries(self) -> dict[tuple[str, int], tuple[int, int]]:
        """Candidate files: key (name, inode) -> (size, mtime_ns). Scan errors are logged once."""
        out = {}
        try:
            with os.scandir(self.folder) as it:
                for e in it:
                    if e.name.startswith("."):
                        continue
                    try:
                        if not e.is_file():
                            continue
                        st = e.stat()
                    except OSError:
                        continue                     # vanished or unreadable between listing and stat
                    out[(e.name, e.inode())] = (st.st_size, st.st_mtime_ns)
        except OSError as exc:
            if not self._scan_failing:
                log.warning("%s: cannot scan the watch folder (%s)", self.name, exc.strerror or exc)
            self._scan_failing = True
            return {}
        if self._scan_failing:
            log.info("%s: watch folder readable again", self.name)
        self._scan_failing = False
        return out

    def _scan(self, now: float) -> None:
        entries = self._entries()
        for key in [k for k in self._pending if k not in entries]:
            del self._pending[key]                   # deleted before it settled
        ready = []
        for key, sig in entries.items():
            if key in self._done or sig[0] == 0:
                continue
            p = self._pending.get(key)
            if p is None:
                self._pending[key] = _Pending(sig, now, now)
            elif p.signature != sig:
                p.signature, p.stable_since = sig, now
            elif now - p.stable_since >= self.settings.settle_s:
                ready.append((p.first_seen, key))
        for first_seen, key in sorted(ready):
            del self._pending[key]
            self._done.add(key)                      # before reading: a bad file is never retried
            path = self.folder / key[0]
            try:
                imgs = read_dicom_frames(path, self.cfg, first_seen - self.cfg.xray.latency_s)
            except XRayImportError as exc:
                self._reject(exc.reason, anonymous_name(key[0]))
                continue
            for img in imgs:
                img.meta["file_tag"] = anonymous_name(key[0])
                self._deliver(img)
