"""Benchmark: OpenIGTLink fuzzing — 100 000 mutated messages into the tracking client and the IMAGE source.

    .venv/bin/python bench/igtl_fuzz.py [--mutated 100000] [--seed 0] [--mode tracking|image|both]
                                        [--json bench/out/igtl_fuzz.json]

The peer (``tests/peers/igtl_fuzzer.py``) runs in its own process and sends valid traffic
mixed with mutations (random and garbage headers, wrong CRCs, wrong and huge declared body
sizes, unknown types, NaN, non-rigid and short TRANSFORMs and TDATA, random bytes, cut-off
messages, stalls, dropped and reset connections), keeping books of what it sent. The
receiver (``IgtlClient`` or ``IgtlImageSource``, the real classes) runs here, under
``tracemalloc``, polled every few milliseconds, and must:

- never crash (its reader thread alive at the end, no uncaught exception in any thread);
- never hold what a header merely claims: the peak of traced Python memory above the start
  stays under ``--memory-limit-mb`` (4 MiB) while headers claim up to 2**63 bytes and
  bodies of up to 24 MiB are streamed past it; peak RSS is reported too;
- count every rejection by kind exactly as the peer's books expect;
- reconnect after every broken stream (connections equal the peer's);
- deliver exactly the valid poses (images) sent, in order, none invented, each on our
  clock (mutated messages carry wild timestamps, which must never move it).

Exit 1 on any failure. ``fuzz`` is also used by ``tests/engine/tracking/test_igtl_fuzz.py``
with a small count. Results: printed, and with ``--json`` written there (``bench/out/`` is
where ``main.py bench --full`` reads the latest).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

PEER = ROOT / "tests" / "peers" / "igtl_fuzzer.py"
KINDS = ("bad_header", "oversize", "truncated", "bad_crc", "malformed", "nan", "non_rigid")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def fast_settings():
    from engine.config import IgtlTracking

    return IgtlTracking(reconnect_min_s=0.002, reconnect_max_s=0.02, read_timeout_s=0.2, connect_timeout_s=1.0)


class Receiver:
    """The receiver under test with the counters read the same way for both modes."""

    def __init__(self, mode: str, port: int, settings):
        from peers.igtl_fuzzer import DEVICES, IMAGE_DEVICE

        import pyigtl  # noqa: F401 - imported lazily by the IMAGE decoder; not part of the measurement

        self.mode = mode
        if mode == "tracking":
            from engine.tracking.igtl_client import IgtlClient

            self.src = IgtlClient("127.0.0.1", port, settings, devices=DEVICES)
            self.devices = DEVICES
        else:
            import dataclasses

            from engine.config import load_config
            from engine.xray.igtl_image import IgtlImageSource

            cfg = load_config(ROOT / "config" / "default.yaml")
            cfg = dataclasses.replace(cfg, tracking=dataclasses.replace(cfg.tracking, igtl=settings))
            self.src = IgtlImageSource("127.0.0.1", port, cfg, device=IMAGE_DEVICE)
            self.devices = (IMAGE_DEVICE,)

    def counters(self) -> dict:
        if self.mode == "tracking":
            st = self.src.stats()
            out = {k: int(v) for k, v in st.extra.items() if k.startswith(("rejected_", "ignored"))}
            out["connects"] = int(st.extra.get("connects", 0))
            out["connect_failures"] = int(st.extra.get("connect_failures", 0))
            out["overflows"] = st.overflows
            out["invisible"] = {m: c.invalid for m, c in st.markers.items() if c.invalid}
            return out
        out = {f"rejected_{k}": v for k, v in self.src.reject_kinds.items() if v}
        out["skipped"] = self.src.skipped
        return out

    def reconnecting(self) -> bool:
        """True once the reader finished its last connection (the peer has gone) and tries again."""
        if self.mode == "tracking":
            return self.src.stats().extra.get("connect_failures", 0) > 0
        return not self.src.connected


class Deliveries:
    """What the receiver delivered, kept in memory allocated before the measurement starts
    (a bitmap per device), so the books do not show up in the traced peak."""

    def __init__(self, devices, capacity: int):
        self.bits = {d: np.zeros(capacity, bool) for d in devices}
        self.last = dict.fromkeys(devices, 0)
        self.count = dict.fromkeys(devices, 0)
        self.invisible = 0
        self.bad: list[str] = []

    def problem(self, text: str) -> None:
        if len(self.bad) < 20:
            self.bad.append(text)

    def take(self, dev: str, x: float, tagged: bool) -> None:
        """A delivered pose (image) tagged ``x``: must be a valid one sent, after the last."""
        if not (tagged and 0 < x < len(self.bits[dev]) and x == int(x) and x > self.last[dev]):
            self.problem(f"{dev}: delivered a pose that was not sent validly, or out of order (x={x})")
            return
        self.count[dev] += 1
        self.last[dev] = int(x)
        self.bits[dev][int(x)] = True

    def drain(self, rx: "Receiver", t_lo: float) -> None:
        """Poll the receiver and check each delivery (sent validly, in order, on our clock)."""
        now = time.monotonic()
        if rx.mode == "tracking":
            for s in rx.src.poll():
                if not s.valid:
                    self.invisible += 1
                    continue
                self.take(s.marker, float(s.T.t[0]), rx.devices.index(s.marker) * 1000.0 == float(s.T.t[1]))
                if not (t_lo <= s.t <= now + 0.01):
                    self.problem(f"{s.marker} sample at t={s.t:.3f}, outside {t_lo:.3f}..{now:.3f} (our clock)")
        else:
            for img in rx.src.poll():
                a = img.image
                self.take(rx.devices[0], float(int(a[0, 0]) | (int(a[0, 1]) << 16)), True)
                if not (t_lo <= img.t_exposure <= now + 0.01):
                    self.problem(f"image at t={img.t_exposure:.3f}, outside {t_lo:.3f}..{now:.3f}")


def fuzz(mutated: int, seed: int = 0, mode: str = "tracking", settings=None, memory_limit_mb: float = 4.0,
         timeout_s: float = 1800.0, log=lambda msg: None) -> dict:
    """One fuzz run; returns the figures and ``failures`` (empty: passed)."""
    settings = settings or fast_settings()
    errors: list[str] = []
    old_hook = threading.excepthook
    threading.excepthook = lambda a: errors.append(f"{a.thread.name}: {a.exc_type.__name__}: {a.exc_value}")
    books_file = Path(tempfile.mkdtemp(prefix="igtl-fuzz-")) / "books.json"
    peer = subprocess.Popen([sys.executable, str(PEER), "--mutated", str(mutated), "--seed", str(seed),
                             "--mode", mode, "--books", str(books_file)], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    try:
        port = json.loads(peer.stdout.readline())["port"]
        rx = Receiver(mode, port, settings)
        got = Deliveries(rx.devices, 3 * mutated + 10_000)
        rss0 = rss_mb()
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        rss_peak = rss0
        t0 = time.monotonic()
        rx.src.start()
        last_log = t0
        while peer.poll() is None and time.monotonic() - t0 < timeout_s:
            got.drain(rx, t0)
            time.sleep(0.005)
            if time.monotonic() - last_log > 2.0:
                rss_peak = max(rss_peak, rss_mb())
                last_log = time.monotonic()
                log(f"  {time.monotonic() - t0:.0f} s: {sum(got.count.values())} valid deliveries, "
                    f"{rx.counters().get('connects', '?')} connections")
        end = time.monotonic() + 5.0
        while not rx.reconnecting() and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.05)
        got.drain(rx, t0)
        seconds = time.monotonic() - t0
        alive = rx.src._thread is not None and rx.src._thread.is_alive()
        traced_peak = (tracemalloc.get_traced_memory()[1] - base) / 2 ** 20
        tracemalloc.stop()
        rss_peak = max(rss_peak, rss_mb())
        counters = rx.counters()
        rx.src.stop()
        books = json.loads(books_file.read_text()) if books_file.exists() else {}
    finally:
        threading.excepthook = old_hook
        if peer.poll() is None:
            peer.kill()
        peer.wait(10)
        peer.stdout.close()
        shutil.rmtree(books_file.parent, ignore_errors=True)
    return _judge(mode, books, counters, got, errors, alive, seconds, traced_peak, rss0, rss_peak,
                  memory_limit_mb)


def _judge(mode, books, counters, got, errors, alive, seconds, traced_peak, rss0, rss_peak, limit) -> dict:
    fails = list(errors) + got.bad
    if not books:
        fails.append("the peer did not report its books (timed out?)")
        books = {"expected": {}, "valid": {}, "invisible": {}, "connections": 0}
    if not alive:
        fails.append("the receiver's reader thread is not running")
    exp = dict(books["expected"])
    for k in sorted(set(exp) | {k for k in counters if k.startswith(("rejected_", "ignored", "skipped"))}):
        if exp.get(k, 0) != counters.get(k, 0):
            fails.append(f"counter {k}: receiver {counters.get(k, 0)}, peer's books {exp.get(k, 0)}")
    sent_valid = sum(len(v) for v in books["valid"].values())
    delivered = 0
    for dev, seqs in books["valid"].items():
        have = got.bits[dev][np.asarray(seqs, int)]
        missing = int((~have).sum())
        delivered += int(have.sum())
        if got.count[dev] != int(have.sum()):
            fails.append(f"{dev}: {got.count[dev]} delivered, {int(have.sum())} of them sent validly")
        if missing:
            fails.append(f"{dev}: {missing} of {len(seqs)} valid poses sent were not delivered")
    if mode == "tracking":
        inv_sent = sum(books["invisible"].values())
        if got.invisible != inv_sent:
            fails.append(f"not-visible reports: {got.invisible} delivered, {inv_sent} sent")
        # one more is allowed: a last connect that lands while the peer shuts its port
        if not 0 <= counters.get("connects", 0) - books["connections"] <= 1:
            fails.append(f"connections: receiver {counters.get('connects')}, peer {books['connections']}")
        if counters.get("overflows"):
            fails.append(f"{counters['overflows']} queue overflows (the harness polled too slowly)")
    if traced_peak > limit:
        fails.append(f"traced memory peaked {traced_peak:.1f} MiB above the start (limit {limit:g} MiB)")
    ratio = delivered / sent_valid if sent_valid else None
    if ratio is None or ratio < 0.9:
        fails.append(f"valid-pose ratio {ratio} below 0.9")
    cs = books.get("connected_s") or 0.0
    return {"mode": mode, "mutated": books.get("mutated"), "valid_messages": books.get("valid_messages"),
            "messages": books.get("messages"), "dropped_connections": books.get("dropped"),
            "connections": books["connections"], "bytes_sent": books.get("bytes_sent"),
            "seconds": round(seconds, 2), "kinds_sent": books.get("kinds", {}), "counters": counters,
            "valid_poses_sent": sent_valid, "valid_poses_delivered": delivered, "valid_ratio": ratio,
            "valid_rate_sent_hz": round(sent_valid / cs, 1) if cs else None,
            "valid_rate_delivered_hz": round(delivered / cs, 1) if cs else None,
            "connected_s": cs, "traced_peak_mib": round(traced_peak, 3), "memory_limit_mib": limit,
            "rss_start_mb": round(rss0, 1), "rss_peak_mb": round(rss_peak, 1),
            "reader_alive": alive, "crashes": len(errors),
            "failures": fails, "passed": not fails}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutated", type=int, default=100_000, help="mutated messages per mode")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", default="both", choices=("tracking", "image", "both"))
    ap.add_argument("--memory-limit-mb", type=float, default=4.0)
    ap.add_argument("--json", type=Path, help="write the results here (e.g. bench/out/igtl_fuzz.json)")
    a = ap.parse_args(argv)
    runs = []
    for mode in (("tracking", "image") if a.mode == "both" else (a.mode,)):
        print(f"{mode}: {a.mutated} mutated messages, seed {a.seed}...", flush=True)
        r = fuzz(a.mutated, a.seed, mode, memory_limit_mb=a.memory_limit_mb, log=lambda m: print(m, flush=True))
        runs.append(r)
        print(f"{mode}: {r['mutated']} mutated + {r['valid_messages']} valid messages over "
              f"{r['connections']} connections ({r['dropped_connections']} dropped) in {r['seconds']:.0f} s; "
              f"valid poses {r['valid_poses_delivered']}/{r['valid_poses_sent']} delivered "
              f"(ratio {r['valid_ratio']}); traced memory peak {r['traced_peak_mib']:.2f} MiB, RSS "
              f"{r['rss_start_mb']:.0f} -> {r['rss_peak_mb']:.0f} MB; {r['crashes']} crashes", flush=True)
        print("  counters: " + ", ".join(f"{k} {v}" for k, v in sorted(r["counters"].items())), flush=True)
        for f in r["failures"]:
            print(f"  FAILED: {f}", flush=True)
    doc = {"schema": "igtl_fuzz/1", "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "command": "bench/igtl_fuzz.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "seed": a.seed, "runs": runs, "passed": all(r["passed"] for r in runs)}
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.json.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        tmp.replace(a.json)
    return 0 if doc["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
