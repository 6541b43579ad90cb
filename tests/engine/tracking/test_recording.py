"""Record and replay: JSON lines flushed per line, bit-identical replays at 1x and as fast as possible."""

import json

import numpy as np
import pytest

from engine.tracking.recording import RecordingSource, ReplayError, ReplaySource, read_recording
from engine.tracking.sim_or import SimOR


def same(a, b, shift=0.0):
    """Same sample; ``shift``: the replay's clock minus the recording's (one clock: DESIGN.md)."""
    return (a.marker == b.marker and abs(a.t + shift - b.t) < 1e-9 and a.valid == b.valid and a.reason == b.reason
            and a.latency_s == b.latency_s
            and (a.T is None and b.T is None or np.array_equal(a.T.matrix, b.T.matrix)))


@pytest.fixture
def recorded(cfg, clock, tmp_path):
    path = tmp_path / "rec.jsonl"
    rec = RecordingSource(SimOR(cfg, clock=clock), path, clock=clock)
    rec.start()
    live = []
    for i in range(50):
        clock.advance(0.013)
        if i == 20:
            rec.inner.set_visible(cfg.markers.tool, False)
        live += rec.poll()
    rec.stop()
    return path, live


def test_recording_is_json_lines_flushed_as_written(cfg, clock, tmp_path):
    path = tmp_path / "r.jsonl"
    rec = RecordingSource(SimOR(cfg, clock=clock), path, clock=clock)
    rec.start()
    clock.advance(0.1)
    n = len(rec.poll())
    lines = path.read_text().splitlines()            # readable before stop(): flushed
    assert len(lines) == n + 1 and json.loads(lines[0])["format"] == "xguidear-track/1"
    d = json.loads(lines[1])
    assert set(d) == {"rx", "marker", "t", "valid", "T", "reason", "latency_s"}
    rec.stop()


def test_fast_replay_is_bit_identical(recorded):
    path, live = recorded
    assert any(not s.valid for s in live)
    rp = ReplaySource(path, speed=None)
    rp.start()
    out = rp.poll()
    assert rp.finished and rp.poll() == []
    assert len(out) == len(live) and all(same(live_s, s, rp.shift_s) for live_s, s in zip(live, out))
    first = rp.shift_s
    # twice, the same (on the clock of the second start)
    rp.start()
    assert all(same(a, b, rp.shift_s - first) for a, b in zip(out, rp.poll()))
    st = rp.stats()
    assert sum(c.invalid for c in st.markers.values()) == 2 * sum(not s.valid for s in live)   # two plays


def test_replay_at_1x_follows_the_clock(recorded, clock):
    path, live = recorded
    items = read_recording(path)
    rx0 = items[0][0]
    rp = ReplaySource(path, clock=clock)
    rp.start()
    got = rp.poll()
    assert len(got) == sum(1 for rx, _ in items if rx == rx0)      # only the first batch at once
    clock.advance(0.2)
    got += rp.poll()
    assert len(got) == sum(1 for rx, _ in items if rx - rx0 <= 0.2 + 1e-12)
    clock.advance(10)
    got += rp.poll()
    assert len(got) == len(live) and all(same(a, b, rp.shift_s) for a, b in zip(live, got))
    # on the replay's clock: the first recorded arrival is the replay's start
    assert rp.shift_s == pytest.approx(clock() - 10.2 - rx0)
    assert got[0].t <= clock() - 10.2 and got[0].t > clock() - 10.2 - 0.1


def test_a_truncated_last_line_is_ignored_and_bad_files_are_refused(recorded, tmp_path):
    path, live = recorded
    text = path.read_text()
    cut = tmp_path / "cut.jsonl"
    cut.write_text(text[: len(text) - 40])             # a crash mid-write
    assert len(read_recording(cut)) == len(live) - 1
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"format": "nope"}\n')
    with pytest.raises(ReplayError, match="not a tracking recording"):
        ReplaySource(bad)
    bad.write_text(text.splitlines()[0] + '\n{"rx": 1}\n{"rx": 2}\n')
    with pytest.raises(ReplayError, match="line 2"):
        ReplaySource(bad)
    with pytest.raises(ReplayError, match="cannot read"):
        ReplaySource(tmp_path / "missing.jsonl")
