"""Shared fixtures: a steppable clock, the demo config; every test must leave no Python
thread of its own running."""

import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(Path(__file__).parent) not in sys.path:      # tests/peers: devices that behave like real ones
    sys.path.insert(0, str(Path(__file__).parent))


class FakeClock:
    """A clock tests step by hand (seconds); safe to read from other threads."""

    def __init__(self, t: float = 100.0):
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture(scope="session")
def cfg():
    from engine.config import load_config

    return load_config(ROOT / "config" / "default.yaml")

# threads owned by libraries that live for the whole process, not by a test
_LIBRARY_THREADS = ("pydevd", "QDBus", "asyncio_")


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 2.0   # a stopped thread gets 2 s to finish joining
    while True:
        extra = [t for t in threading.enumerate()
                 if t not in before and t.is_alive() and not t.name.startswith(_LIBRARY_THREADS)]
        if not extra or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    assert not extra, f"test leaked threads: {[t.name for t in extra]}"

