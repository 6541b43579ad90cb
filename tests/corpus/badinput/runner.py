"""Run ``main.py`` commands fast and as a user would: a fork server for the corpus.

``python runner.py ROOT`` imports ROOT's ``main`` (and the file readers) once, then reads one
JSON request per line on stdin (``{"argv": [...], "cwd": DIR}``) and answers one JSON line
(``{"rc", "stdout", "stderr", "maxrss_kb"}``). Each request runs in a child forked from this
clean, single-Python-thread process: the child has its own stdin (/dev/null), stdout and
stderr file descriptors (so anything a library writes to fd 2 is caught, as in a terminal),
calls ``main.main(argv)``, and prints an escaping exception's traceback exactly as the
interpreter would, exit code 1. So a case costs ~50 ms instead of a ~0.4 s interpreter start.

Limits per child: ``ADDRESS_SPACE_GB`` above the server's own size (an attempt to allocate
what a header merely claims fails loudly, MemoryError, instead of swapping), and
``TIMEOUT_S`` of wall time (SIGALRM). ``test_corpus.py`` also runs a sample of cases as real
``python main.py`` processes and checks the answers are the same.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import sys
import tempfile
import traceback

ADDRESS_SPACE_GB = 2.0
TIMEOUT_S = 60


def _vm_size_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _child(main, argv: list, cwd: str, out_fd: int, err_fd: int, limit: int) -> None:
    """In the forked child: set up fds and limits, run main, never return."""
    rc = 1
    try:
        os.chdir(cwd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", closefd=False)
        sys.stderr = open(2, "w", closefd=False)
        if limit:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        signal.alarm(TIMEOUT_S)
        sys.argv = ["main.py", *argv]
        try:
            rc = int(main.main(argv) or 0)
        except SystemExit as exc:          # argparse's usage errors and --help
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if exc.code is not None and not isinstance(exc.code, int):
                sys.stderr.write(f"{exc.code}\n")
        except BaseException:              # what the interpreter does with an uncaught one
            traceback.print_exc()
            rc = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(rc)


def serve(root: str) -> None:
    sys.path.insert(0, root)
    import main

    main.build_parser()                     # imports every command module once
    import importlib

    # What the commands import lazily, imported once here (none starts a thread).
    for name in ("nibabel", "nrrd", "pydicom", "cv2", "engine.config", "engine.ct.io",
                 "engine.ct.phantom", "engine.drr.projector", "engine.drr.cpu_kernel",
                 "engine.drr.display", "engine.drr.noise", "engine.session", "engine.report",
                 "engine.report_html"):
        importlib.import_module(name)

    limit = int(_vm_size_bytes() + ADDRESS_SPACE_GB * 2**30)
    for line in sys.stdin:
        req = json.loads(line)
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
            pid = os.fork()
            if pid == 0:
                _child(main, req["argv"], req["cwd"], out.fileno(), err.fileno(), limit)
            _, status, usage = os.wait4(pid, 0)
            rc = os.waitstatus_to_exitcode(status)
            out.seek(0)
            err.seek(0)
            reply = {"rc": rc, "stdout": out.read().decode("utf-8", "replace"),
                     "stderr": err.read().decode("utf-8", "replace"), "maxrss_kb": usage.ru_maxrss}
        sys.stdout.write(json.dumps(reply) + "\n")
        sys.stdout.flush()


class Client:
    """The test side: start the server once, ``run(argv, cwd) -> dict``, ``close()``."""

    def __init__(self, root, python=sys.executable, env=None):
        import subprocess

        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1", **(env or {}))
        self._p = subprocess.Popen([python, __file__, str(root)], stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, text=True, env=env, cwd=str(root))

    def run(self, argv, cwd) -> dict:
        self._p.stdin.write(json.dumps({"argv": [str(a) for a in argv], "cwd": str(cwd)}) + "\n")
        self._p.stdin.flush()
        line = self._p.stdout.readline()
        if not line:
            raise RuntimeError(f"corpus runner died (exit {self._p.poll()})")
        return json.loads(line)

    def close(self) -> None:
        self._p.stdin.close()
        self._p.wait(timeout=30)


if __name__ == "__main__":
    serve(sys.argv[1])
