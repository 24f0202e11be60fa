"""Fixed-rate loops on absolute deadlines, with period-jitter and overrun statistics.

Deadline ``k`` is ``t0 + k·period`` computed in integer nanoseconds from the start time, so the loop never
drifts, however long it runs (a loop that adds the period to the wake-up time would accumulate every
wake-up latency).

Overruns. After an iteration, :meth:`RateLoop.wait` waits for the next deadline. When the iteration ran so
long that one or more *whole* deadlines have already passed, those ticks are **skipped**, not caught up
in a burst: the tick index jumps by the number of missed deadlines, each one is counted in ``overruns``,
and the most recent passed deadline runs at once (late by less than one period). A caller that needs
simulated time keeps it from the tick index (``k · period``), so it stays locked to the wall clock.

Catch-up. With ``catch_up = n > 0`` a loop that fell behind by at most ``n`` whole periods does not skip:
it runs the overdue ticks one after the other, at once, until it is back on its deadlines (each tick that
starts a whole period or more after its deadline is counted in ``late``). Only a lag of more than ``n``
periods is skipped (and counted in ``overruns``). A SYNC master uses it so that every cycle reaches the
drives — a SYNC-driven drive advances one period per SYNC, and a skipped SYNC would be a lost cycle.

Sleeping is hybrid: ``time.sleep`` until ``spin_us`` before the deadline, then a busy wait, which gives
tens-of-µs accuracy at 1 kHz for a bounded CPU cost (``spin_us=0`` sleeps only).

The clock is injectable (:class:`Clock`): tests drive the loop with :class:`FakeClock`, which makes the
behaviour exact and fast; real-clock jitter figures belong to ``make bench``.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from services.common.messages import LoopStats


class Clock(Protocol):
    """Monotonic time in ns and a way to wait until a given time."""

    def now_ns(self) -> int: ...

    def sleep_until_ns(self, deadline_ns: int) -> None: ...


TIMER_SLACK_NS = 1000
"""Timer slack of a thread that runs a RateLoop [ns]. Linux's default 50 µs makes every sleep wake that much later;
at 1 µs the wake-up lateness under load was p50 45 µs instead of 94 µs (DESIGN.md), without spinning."""

PR_SET_TIMERSLACK = 29


def set_timer_slack(ns: int = TIMER_SLACK_NS) -> bool:
    """Set the calling thread's timer slack (Linux ``prctl``); False where it is not available."""
    try:
        import ctypes

        return int(ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, ns, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
REALTIME_PRIORITY = 50
"""SCHED_FIFO priority ``minisim up --realtime`` gives the loops of the gateway and the vehicle (below the kernel's
own interrupt threads at 50 on PREEMPT_RT kernels' defaults, above every normal process)."""


def set_realtime(priority: int) -> str:
    """SCHED_FIFO at ``priority`` for every thread of the process (threads started later inherit it), and the
    process's memory locked as it is touched (Linux ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``: pages
    are locked when they fault in, so Zenoh's large virtual reservations, ~1.5 GB per process here, do not become
    resident). Every thread, not only the loop's: the loop needs the GIL, and a thread at normal priority holding
    it (a Zenoh callback, the status reply) while a CPU hog preempts it stalled a SYNC loop at SCHED_FIFO for
    114 ms (a heartbeat fault) — priority inversion. Returns '' or why not (the caller logs it and runs at normal
    priority)."""
    if priority <= 0:
        return ""
    try:
        param = os.sched_param(priority)
        os.sched_setscheduler(0, os.SCHED_FIFO, param)
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
            except ProcessLookupError:
                pass              # a thread that ended meanwhile
    except (AttributeError, OSError) as exc:
        return f"SCHED_FIFO {priority} refused: {exc}"
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if int(libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)) != 0:
            return f"SCHED_FIFO {priority} set, mlockall refused: {os.strerror(ctypes.get_errno())}"
    except (OSError, AttributeError) as exc:
        return f"SCHED_FIFO {priority} set, mlockall unavailable: {exc}"
    return ""


def go_realtime(priority: int, log: logging.Logger) -> None:
    """:func:`set_realtime` for the calling thread, saying in ``log`` what it did."""
    if priority <= 0:
        return
    why = set_realtime(priority)
    if why:
        log.warning("%s: running at normal priority", why)
    else:
        log.info("loop at SCHED_FIFO %d, memory locked", priority)


class SystemClock:
    """``time.monotonic_ns`` with hybrid sleep: ``time.sleep`` then a busy wait for the last ``spin_us``.

    No busy wait by default: measured here at 1 kHz, a 100 µs spin cost 5.1 % of a core against 2.6 % without it
    (a bare sleep loop 1.8 %); with the 1 µs timer slack that :meth:`RateLoop.start` sets, 1.5 %."""

    def __init__(self, spin_us: float = 0.0) -> None:
        self.spin_ns = int(spin_us * 1000)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        spin = self.spin_ns
        while True:
            remaining = deadline_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            if remaining > spin:
                time.sleep((remaining - spin) / 1e9)
            # else: busy-wait the last few µs


class FakeClock:
    """A clock for tests: ``sleep_until_ns`` jumps to the deadline plus an injected wake-up latency."""

    def __init__(self, start_ns: int = 0, wake_latency_ns: Callable[[], int] | None = None) -> None:
        self.t = start_ns
        self._latency = wake_latency_ns or (lambda: 0)
        self.sleeps = 0

    def now_ns(self) -> int:
        return self.t

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self.sleeps += 1
        if deadline_ns > self.t:
            self.t = deadline_ns
        self.t += int(self._latency())

    def advance(self, dt_ns: int) -> None:
        """Simulate work that takes ``dt_ns``."""
        self.t += int(dt_ns)


def percentile_stats(values_ns: np.ndarray) -> tuple[float, float, float]:
    """(p50, p99, max) of ``values_ns`` in µs (zeros when empty); numpy's linear-interpolation percentile."""
    if values_ns.size == 0:
        return 0.0, 0.0, 0.0
    v = values_ns.astype(np.float64) / 1000.0
    p50, p99 = np.percentile(v, [50.0, 99.0])
    return float(p50), float(p99), float(v.max())


class RateLoop:
    """A loop at ``rate_hz`` on absolute deadlines. Use :meth:`wait` in a ``while`` or :meth:`run`.

    Statistics cover the last ``window`` ticks (``max`` of the period jitter is over the whole run).
    """

    def __init__(self, rate_hz: float, clock: Clock | None = None, *, window: int = 10_000,
                 spin_us: float = 0.0, catch_up: int = 0, phase_s: float | None = None) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be positive, got {rate_hz!r}")
        if catch_up < 0:
            raise ValueError(f"catch_up must be >= 0, got {catch_up!r}")
        self.catch_up = catch_up
        self.rate_hz = float(rate_hz)
        self.period_ns = round(1e9 / rate_hz)
        # the busy-wait never exceeds a tenth of the period (a 10 kHz loop must not spin all the time)
        self.clock: Clock = clock if clock is not None else SystemClock(min(spin_us, self.period_ns / 10_000))
        self.t0_ns: int | None = None
        self.tick = -1
        self.ticks = 0
        self.overruns = 0
        self.late = 0
        self._window = window
        self._lateness = np.zeros(window, dtype=np.int64)
        self._jitter = np.zeros(window, dtype=np.int64)
        self._n = 0          # samples written into the rings
        self._nj = 0
        self._last_wake: int | None = None
        self._max_jitter_ns = 0
        self._lock = threading.Lock()
        self.timer_slack = False
        """The loop thread's timer slack was set (:data:`TIMER_SLACK_NS`)."""
        self.phase_ns = round(phase_s * 1e9) if phase_s is not None else None
        """Deadlines at ``phase + k·period`` of the clock itself (CLOCK_MONOTONIC: machine-wide), so loops of
        different processes on one machine keep a fixed order within a period; None: from the start."""

    def deadline_ns(self, k: int) -> int:
        """Absolute deadline of tick ``k``."""
        assert self.t0_ns is not None, "loop not started"
        return self.t0_ns + k * self.period_ns

    def start(self) -> None:
        """Fix ``t0`` now (tick 0's deadline); on the system clock, the calling thread's timer slack to 1 µs.
        Called by the first :meth:`wait` if not before (so by the loop's own thread)."""
        if isinstance(self.clock, SystemClock):
            self.timer_slack = set_timer_slack()
        now = self.clock.now_ns()
        if self.phase_ns is not None:
            now += (self.phase_ns - now) % self.period_ns      # the next deadline on the machine's grid
        self.t0_ns = now
        self.tick = -1

    def wait(self) -> int:
        """Wait for the next deadline and return its tick index (0, 1, 2, … with gaps after overruns)."""
        if self.t0_ns is None:
            self.start()
        nxt = self.tick + 1
        now = self.clock.now_ns()
        deadline = self.deadline_ns(nxt)
        if now > deadline:
            missed = (now - deadline) // self.period_ns
            if missed and missed <= self.catch_up:
                self.late += 1                     # run this overdue tick now; the next ones catch up
            elif missed:
                nxt += missed
                self.overruns += missed
                deadline = self.deadline_ns(nxt)
        else:
            self.clock.sleep_until_ns(deadline)
        wake = self.clock.now_ns()
        self._record(wake, deadline, nxt - self.tick)
        self.tick = nxt
        return nxt

    def _record(self, wake: int, deadline: int, periods: int) -> None:
        with self._lock:
            self._lateness[self._n % self._window] = wake - deadline
            self._n += 1
            if self._last_wake is not None:
                # after skipped ticks the nominal interval spans several periods (overruns count the skip)
                j = abs((wake - self._last_wake) - periods * self.period_ns)
                self._jitter[self._nj % self._window] = j
                self._nj += 1
                self._max_jitter_ns = max(self._max_jitter_ns, j)
            self._last_wake = wake
            self.ticks += 1

    def run(self, body: Callable[[int], None], stop: threading.Event, max_ticks: int | None = None) -> None:
        """Call ``body(tick)`` at every deadline until ``stop`` is set (or ``max_ticks`` iterations)."""
        done = 0
        while not stop.is_set() and (max_ticks is None or done < max_ticks):
            k = self.wait()
            if stop.is_set():
                break
            body(k)
            done += 1

    def lateness_ns(self) -> np.ndarray:
        """Wake-up time minus deadline of the ticks in the window, oldest first."""
        with self._lock:
            return _ring(self._lateness, self._n, self._window)

    def period_jitter_ns(self) -> np.ndarray:
        """|actual − nominal interval| between consecutive wake-ups in the window, oldest first.

        The nominal interval is one period, or ``n`` periods when ``n − 1`` ticks were skipped in between.
        """
        with self._lock:
            return _ring(self._jitter, self._nj, self._window)

    def stats(self) -> LoopStats:
        jit = self.period_jitter_ns()
        late = self.lateness_ns()
        p50, p99, _ = percentile_stats(jit)
        _, late99, _ = percentile_stats(late)
        return LoopStats(
            rate_hz=self.rate_hz,
            ticks=self.ticks,
            overruns=self.overruns,
            period_jitter_p50_us=p50,
            period_jitter_p99_us=p99,
            period_jitter_max_us=self._max_jitter_ns / 1000.0,
            lateness_p99_us=max(late99, 0.0),
        )


def _ring(buf: np.ndarray, n: int, size: int) -> np.ndarray:
    if n <= size:
        return buf[:n].copy()
    i = n % size
    return np.concatenate((buf[i:], buf[:i]))


@dataclass
class SampleClock:
    """How many steps of period ``dt`` an event-driven algorithm owes for a sample stamped ``t``.

    The cueing and seat nodes step once per ``dt`` of the vehicle's simulated time, however the samples arrive:
    samples missed while busy are stepped with the newest input (up to ``max_catch_up``; beyond, the clock jumps and
    the steps are counted in ``skipped``); a faster input than the rate gives 0 steps."""

    dt: float
    max_catch_up: int
    last: float | None = None
    skipped: int = 0
    restarts: int = 0
    """Times the input's clock went back by more than ``max_catch_up`` steps and the clock started again from it."""

    def due(self, t: float) -> tuple[int, float]:
        """(steps to run now, the time to stamp the result with: ``t``, or the clock's own for a non-finite one)."""
        if self.last is None:
            t = t if math.isfinite(t) else 0.0
            self.last = t
            return 1, t
        if not math.isfinite(t):
            t = self.last + self.dt
        n = round((t - self.last) / self.dt)
        if n < -self.max_catch_up:
            # the publisher restarted (or one sample came stamped far ahead): follow the clock as it is now. Waiting
            # for it to catch up once froze the cueing for good after a single sample stamped t = 1e7
            self.restarts += 1
            self.last = t
            return 1, t
        if n < 1:
            return 0, t
        if n > self.max_catch_up:
            self.skipped += n - self.max_catch_up
            n = self.max_catch_up
            self.last = t - n * self.dt
        self.last += n * self.dt
        return n, t
