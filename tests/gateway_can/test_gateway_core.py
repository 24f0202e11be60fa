"""The gateway's pure parts: the setpoint jitter buffer (no CAN, no Zenoh)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.gateway_can import safety
from services.gateway_can.gateway import SetpointInput

DT = 0.001


def _play(rate_hz: float, jitter_s: float, seconds: float = 3.0, seed: int = 1,
          with_rate: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Samples of 0.2·sin(πt) at ``rate_hz`` arriving with uniform random delays up to ``jitter_s``; returns the
    played values and their playback times, one per 1 ms cycle."""
    rng = np.random.default_rng(seed)
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    ts = np.arange(n) * period
    arrive = ts + rng.uniform(0, jitter_s, n)
    inp = SetpointInput(delay=0.005, horizon=0.010, dt=DT)
    out, taus = [], []
    j = 0
    latest: tuple[int, float, float, float] | None = None
    for k in range(int(seconds / DT)):
        now = k * DT
        while j < n and arrive[j] <= now:          # newest wins: a mailbox keeps only the last one
            latest = (j, ts[j], 0.2 * math.sin(math.pi * ts[j]), 0.2 * math.pi * math.cos(math.pi * ts[j]))
            j += 1
        if latest is not None:
            c, t, x, v = latest
            inp.push(c, t, x, v if with_rate else 0.0, now)
        y = inp.play(now)
        if y is not None and inp.tau is not None:
            out.append(y)
            taus.append(inp.tau)
    return np.array(out), np.array(taus)


# without the stream's rates the slopes are central differences, which need the next sample within the delay
# (jitter ≤ delay − period); with rates any jitter up to the delay is absorbed
@pytest.mark.parametrize(("rate", "jitter", "with_rate"), [(1000, 0.003, True), (500, 0.004, True),
                                                            (500, 0.001, False), (200, 0.003, True)])
def test_jitter_buffer_plays_a_smooth_delayed_copy(rate: float, jitter: float, with_rate: bool) -> None:
    y, tau = _play(rate, jitter, with_rate=with_rate)
    ok = tau > 0.5                                              # after the start
    err = y[ok] - 0.2 * np.sin(np.pi * tau[ok])
    assert np.abs(err).max() < 2e-5                             # the function at the playback time
    jerk = np.diff(y[ok], 3) / DT ** 3
    assert np.abs(jerk).max() < 60.0                            # passes the rail envelope's jerk limit as it is


def test_jittered_setpoints_pass_the_envelope_unclamped() -> None:
    y, _ = _play(500, 0.004)
    lim = safety.AxisLimits()
    s = safety.initial_state(float(y[0]), 0.0, mode="track")
    out, s = safety.run(list(y[:20]), DT, lim, s)               # settle the differences on the first samples
    s = s._replace(position=float(y[19]), velocity=float((y[19] - y[18]) / DT),
                   acceleration=float((y[19] - 2 * y[18] + y[17]) / DT ** 2), clamped=0)
    out, s = safety.run(list(y[20:]), DT, lim, s)
    assert s.clamped == 0 and np.array_equal(out, y[20:])


def test_stale_stream_gives_none_and_the_clock_runs_on() -> None:
    inp = SetpointInput(delay=0.005, horizon=0.010, dt=DT)
    inp.push(1, 1.0, 0.1, 0.0, now=0.0)
    assert inp.play(0.001) is not None
    tau = inp.tau
    assert tau is not None
    assert inp.play(0.0115) is None and inp.tau == pytest.approx(tau + DT)
    assert inp.play(0.5) is None and inp.tau == pytest.approx(tau + 2 * DT)     # no re-seed while stale
    inp.push(2, 1.5, 0.2, 0.0, now=0.5)                                         # fresh again, far ahead
    assert inp.play(0.501) == pytest.approx(0.2) and inp.resyncs == 2


def test_hold_plays_the_newest_value_without_delay() -> None:
    inp = SetpointInput(delay=0.005, horizon=0.010, dt=DT, hold=True)
    inp.push(1, 0.0, 1.5, 0.0, now=0.0)
    assert inp.play(0.001) == 1.5
    inp.push(2, 0.001, -2.0, 0.0, now=0.002)
    assert inp.play(0.002) == -2.0 and inp.play(0.02) is None
