"""A sender's clock onto ours: running minimum of receive - send (known answers)."""

import numpy as np
import pytest

from engine.clock_sync import ClockOffset


def test_an_hour_ahead_with_jitter_maps_onto_our_clock():
    rng = np.random.default_rng(3)
    off = ClockOffset(window_s=30.0)
    true_offset = -3600.0                       # ours = theirs - 3600 s
    mapped, acquired = [], []
    for k in range(600):                         # 10 s at 60 Hz
        t_acq = 100.0 + k / 60.0                 # acquisition, on our clock
        delay = 0.003 + rng.exponential(0.004)   # transport: never negative, sometimes long
        t, latency = off.map(t_acq - true_offset, t_acq + delay)
        mapped.append(t)
        acquired.append(t_acq)
    err = np.array(mapped) - np.array(acquired)
    # after the first second the error is the smallest delay seen (about 3 ms), never the jitter
    assert np.all(err[60:] >= 0) and np.all(err[60:] < 0.0035)
    # the spacing is the tracker's own (acquisition), not the arrivals': exact, except where
    # a faster message lowered the minimum (by well under a millisecond here)
    d = np.diff(mapped[60:]) - 1 / 60.0
    assert np.mean(np.abs(d) < 1e-9) > 0.95 and np.abs(d).max() < 1e-3
    st = off.status()
    assert st.mode == "sender" and st.offset_s == pytest.approx(true_offset + 0.003, abs=5e-4)
    assert 0.005 < st.jitter_s < 0.03 and st.samples == 600 and st.steps == 0


def test_no_timestamps_fall_back_to_arrival():
    off = ClockOffset()
    assert off.map(None, 42.0) == (42.0, None)
    assert off.status().mode == "receive" and off.status().offset_s is None


def test_a_step_of_the_sender_clock_restarts_the_estimate():
    off = ClockOffset(window_s=30.0, step_s=1.0, step_samples=5)
    for k in range(20):
        off.map(1000.0 + k * 0.1, 10.0 + k * 0.1 + 0.002)
    assert off.offset_s == pytest.approx(-990.0 + 0.002)
    # the sender's clock jumps back by an hour (receive - send grows by 3600 s)
    for k in range(20, 30):
        t, _ = off.map(1000.0 - 3600.0 + k * 0.1, 10.0 + k * 0.1 + 0.002)
    assert off.status().steps == 1
    assert off.offset_s == pytest.approx(-990.0 + 3600.0 + 0.002)
    assert t == pytest.approx(10.0 + 29 * 0.1 + 0.002)


def test_the_window_follows_a_slow_drift():
    off = ClockOffset(window_s=5.0)
    for k in range(2000):                          # 200 s, the sender's clock runs 100 ppm fast
        t_ours = k * 0.1
        off.map(t_ours * 1.0001 + 50.0, t_ours + 0.001)
    t_ours = 199.9
    assert off.offset_s == pytest.approx(t_ours + 0.001 - (t_ours * 1.0001 + 50.0), abs=1e-3)
