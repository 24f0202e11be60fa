"""Fixed-rate loop on absolute deadlines, driven by a fake clock (exact; real-clock figures: make bench)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.loop import FakeClock, RateLoop, percentile_stats

PERIOD = 1_000_000  # 1 kHz in ns


def test_no_drift_after_1e5_periods_with_random_wake_latency() -> None:
    rng = np.random.default_rng(7)
    latencies = rng.integers(0, 300_000, size=200_000)  # up to 0.3 ms late at every wake-up
    it = iter(latencies)
    clock = FakeClock(start_ns=5_000, wake_latency_ns=lambda: int(next(it)))
    loop = RateLoop(1000.0, clock)
    n = 100_000
    for _ in range(n + 1):
        k = loop.wait()
        clock.advance(200_000)  # 0.2 ms of work: with 0.3 ms lateness never reaches the next deadline
    assert k == n
    assert loop.deadline_ns(n) == 5_000 + n * PERIOD          # absolute grid, integer ns
    # The last wake-up is late by its own latency only, not by the sum of all latencies (that would be ~15 s).
    assert 0 <= clock.now_ns() - 200_000 - loop.deadline_ns(n) < 300_000
    assert loop.overruns == 0
    assert loop.ticks == n + 1


def test_overruns_are_counted_and_skipped_not_caught_up() -> None:
    clock = FakeClock()
    loop = RateLoop(1000.0, clock)
    assert loop.wait() == 0
    clock.advance(3_500_000)       # iteration 0 takes 3.5 periods: deadlines 1, 2 and 3 have passed
    assert loop.wait() == 3        # 1 and 2 are skipped, 3 runs at once (0.5 period late)
    assert loop.overruns == 2
    assert clock.now_ns() == 3_500_000
    assert loop.wait() == 4        # back on the grid
    assert clock.now_ns() == 4 * PERIOD
    clock.advance(1_200_000)       # late for 5 by 0.2 period: runs at once, nothing skipped
    assert loop.wait() == 5
    assert loop.overruns == 2
    assert loop.wait() == 6 and clock.now_ns() == 6 * PERIOD


def test_catch_up_runs_every_overdue_tick_within_its_bound() -> None:
    clock = FakeClock()
    loop = RateLoop(1000.0, clock, catch_up=3)
    assert loop.wait() == 0
    clock.advance(3_500_000)       # 3.5 periods: 3 whole periods behind, within the bound: nothing skipped
    assert [loop.wait() for _ in range(3)] == [1, 2, 3]
    assert clock.now_ns() == 3_500_000            # 1, 2 and 3 ran at once (overdue), without sleeping
    assert loop.late == 2 and loop.overruns == 0  # 1 and 2 started ≥ one period late; 3 only 0.5 period
    assert loop.wait() == 4 and clock.now_ns() == 4 * PERIOD    # back on the grid
    clock.advance(5_500_000)       # 5 periods behind: more than 3 → skipped as without catch-up
    assert loop.wait() == 9 and loop.overruns == 4 and loop.late == 2
    with pytest.raises(ValueError):
        RateLoop(1000.0, clock, catch_up=-1)


def test_jitter_statistics_match_numpy_on_a_known_sequence() -> None:
    latencies = [0, 10_000, 0, 50_000, 20_000, 0, 0, 90_000, 5_000, 0] * 30
    it = iter(latencies)
    clock = FakeClock(wake_latency_ns=lambda: next(it))
    loop = RateLoop(1000.0, clock)
    loop.start()
    wakes = []
    for _ in range(len(latencies)):
        loop.wait()
        wakes.append(clock.now_ns())
    lateness = np.asarray(wakes) - np.asarray([loop.deadline_ns(k) for k in range(len(latencies))])
    assert lateness.tolist() == latencies
    jitter = np.abs(np.diff(wakes) - PERIOD)
    s = loop.stats()
    assert s.period_jitter_p50_us == pytest.approx(np.percentile(jitter, 50) / 1000)
    assert s.period_jitter_p99_us == pytest.approx(np.percentile(jitter, 99) / 1000)
    assert s.period_jitter_max_us == pytest.approx(90.0)  # 0 → 90 µs late: one period 90 µs longer
    assert s.lateness_p99_us == pytest.approx(np.percentile(lateness, 99) / 1000)
    assert s.ticks == len(latencies) and s.rate_hz == 1000.0


def test_statistics_window_keeps_the_newest_samples() -> None:
    values = iter([0] * 50 + [40_000] * 50)
    clock = FakeClock(wake_latency_ns=lambda: next(values))
    loop = RateLoop(1000.0, clock, window=20)
    for _ in range(100):
        loop.wait()
    assert loop.lateness_ns().tolist() == [40_000] * 20      # oldest samples have left the window
    assert loop.period_jitter_ns().tolist() == [0] * 20       # constant lateness → exact periods


@settings(max_examples=60, deadline=None)
@given(work=st.lists(st.integers(0, 5_000_000), min_size=1, max_size=200))
def test_ticks_stay_on_the_grid_whatever_the_work(work: list[int]) -> None:
    """Property: every tick wakes at or after its deadline and less than a period after it."""
    clock = FakeClock()
    loop = RateLoop(1000.0, clock)
    last = -1
    skipped = 0
    for w in work:
        k = loop.wait()
        assert k > last
        skipped += k - last - 1
        assert 0 <= clock.now_ns() - loop.deadline_ns(k) < PERIOD
        last = k
        clock.advance(w)
    assert skipped == loop.overruns


def test_run_stops_on_event() -> None:
    clock = FakeClock()
    loop = RateLoop(500.0, clock)
    stop = threading.Event()
    seen: list[int] = []

    def body(k: int) -> None:
        seen.append(k)
        if k == 9:
            stop.set()

    loop.run(body, stop)
    assert seen == list(range(10))
    assert clock.now_ns() == 9 * 2_000_000


def test_percentile_stats_empty_and_invalid_rate() -> None:
    assert percentile_stats(np.array([], dtype=np.int64)) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        RateLoop(0.0)


def test_sample_clock_steps_whole_periods_catches_up_and_skips_beyond_the_bound() -> None:
    from services.common.loop import SampleClock

    c = SampleClock(dt=0.01, max_catch_up=5)
    assert c.due(1.0) == (1, 1.0)                  # the first sample: one step, its own time
    assert c.due(1.004)[0] == 0                    # faster than the rate: nothing yet
    assert c.due(1.01) == (1, 1.01)
    assert c.due(1.04) == (3, 1.04)                # two samples missed: stepped with the newest input
    assert c.due(1.14) == (5, 1.14) and c.skipped == 5   # 10 periods behind, 5 at most: 5 skipped, clock jumps
    assert c.due(1.15) == (1, 1.15)                # and it is on the sample's clock again
    n, t = c.due(float("nan"))                     # a non-finite stamp: one period on the clock's own time
    assert n == 1 and t == pytest.approx(1.16)
    assert c.due(1.13)[0] == 0 and c.restarts == 0   # a little back (reordered): nothing
    # one sample stamped far ahead, then the real clock again: followed at once, not waited for (a single
    # t = 1e7 once froze the cueing for good), and the same when the publisher restarts from 0
    assert c.due(1e7) == (5, 1e7) and c.skipped == 5 + round((1e7 - 1.16) / 0.01) - 5
    assert c.due(1.17) == (1, 1.17) and c.restarts == 1
    assert c.due(1.18) == (1, 1.18)
    assert c.due(0.0) == (1, 0.0) and c.restarts == 2


def test_a_loop_on_the_system_clock_sleeps_with_1_us_timer_slack_in_its_own_thread() -> None:
    import ctypes
    import sys
    import threading

    from services.common.loop import TIMER_SLACK_NS, RateLoop

    if not sys.platform.startswith("linux"):
        pytest.skip("prctl(PR_SET_TIMERSLACK) is Linux's")
    libc = ctypes.CDLL(None)
    seen: list[int] = []

    def body() -> None:
        loop = RateLoop(1000.0)
        loop.wait()
        seen.append(int(libc.prctl(30, 0, 0, 0, 0)))        # PR_GET_TIMERSLACK of this thread
        seen.append(int(loop.timer_slack))

    before = int(libc.prctl(30, 0, 0, 0, 0))
    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    assert seen == [TIMER_SLACK_NS, 1]
    assert int(libc.prctl(30, 0, 0, 0, 0)) == before       # per thread: the caller's is untouched


def test_set_realtime_says_what_it_did() -> None:
    """In a child (mlockall is process-wide): '' means every thread runs SCHED_FIFO with memory locked; a
    reason names what the system refused, and a refused policy leaves the thread as it was."""
    import subprocess
    import sys

    # a thread started before the call (as Zenoh's are) gets the policy too: it may hold the GIL the loop needs
    code = ("import os, json, threading; from services.common.loop import set_realtime\n"
            "go = threading.Event(); t = threading.Thread(target=go.wait); t.start()\n"
            "why = set_realtime(10)\n"
            "other = os.sched_getscheduler(t.native_id) == os.SCHED_FIFO; go.set(); t.join()\n"
            "print(json.dumps([why, os.sched_getscheduler(0) == os.SCHED_FIFO, other, set_realtime(0)]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    why, fifo, other, off = json.loads(out.stdout)
    assert off == ""
    if why == "":
        assert fifo and other
    elif why.startswith("SCHED_FIFO 10 refused"):
        assert not fifo
    else:
        assert fifo and "mlockall" in why, why


def test_a_phased_loop_keeps_its_deadlines_on_the_machine_wide_grid() -> None:
    """phase_s: deadlines at phase + k·period of the clock itself, whenever the loop starts (so loops of two
    processes keep their order within a period)."""
    for start_ns in (0, 1, 12_345_678, 4_000_000, 4_999_999, 5_000_001):
        clock = FakeClock(start_ns=start_ns)
        loop = RateLoop(250.0, clock, phase_s=0.001)
        ticks = [loop.wait() for _ in range(3)]
        t0 = loop.deadline_ns(0)
        assert t0 % 4_000_000 == 1_000_000 and start_ns <= t0 < start_ns + 4_000_000, (start_ns, t0)
        assert ticks == [0, 1, 2] and clock.now_ns() == t0 + 2 * 4_000_000
