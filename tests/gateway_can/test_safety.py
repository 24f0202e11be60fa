"""Safety envelope (services/gateway_can/safety.py): invariants over arbitrary setpoints (Hypothesis), watchdog,
quick stop, pass-through of feasible cueing, chunking invariance, the wheel's torque limits, the config file."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.params import ConfigError
from services.gateway_can import safety as sf
from services.gateway_can.safety import AxisLimits, EnvelopeState, TorqueLimits, TorqueState

DT = 0.001
RAIL, SEAT, WHEEL = sf.load_limits()
AXES = [RAIL, SEAT]


def tracking(x0: float = 0.0, v0: float = 0.0) -> EnvelopeState:
    """Tracking, with a valid setpoint x0 just received."""
    return sf.initial_state(x0, v0, mode="track")._replace(setpoint=x0, setpoint_velocity=v0, age=0.0)


def check_invariants(xs: npt.NDArray[np.float64], states: list[EnvelopeState], lim: AxisLimits, x0: float,
                     v0: float = 0.0, a0: float = 0.0) -> None:
    """Limits on the commanded positions' backward differences and on the internal state, at every cycle."""
    tol = 1e-9
    assert np.all(xs >= lim.soft_min) and np.all(xs <= lim.soft_max)
    x = np.concatenate(([x0 - v0 * DT - (v0 - a0 * DT) * DT, x0 - v0 * DT, x0], xs))
    v = np.diff(x) / DT
    a = np.diff(v) / DT
    j = np.diff(a) / DT
    assert np.all(np.abs(v[2:]) <= lim.velocity * (1 + 1e-9) + tol)
    assert np.all(np.abs(a[1:]) <= lim.acceleration * (1 + 1e-7) + 1e-6)
    assert np.all(np.abs(j) <= lim.jerk * (1 + 1e-6) + 1e-3)
    ab = lim.a_brake
    for s, vn, xp in zip(states, v[2:], x[2:-1], strict=True):
        assert abs(s.velocity) <= lim.velocity * (1 + 1e-12) and abs(s.acceleration) <= lim.acceleration * (1 + 1e-12)
        # stopping-distance bound toward the limit in the direction of motion (state and numerical velocity)
        for vel, pos in ((s.velocity, s.position), (vn, max(xp, s.position) if vn > 0 else min(xp, s.position))):
            d = lim.soft_max - pos if vel > 0 else pos - lim.soft_min
            assert vel * vel <= 2 * ab * d + 1e-9


wild = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True),
                 st.floats(-3.0, 3.0), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.55, -0.55]))
# setpoint sequences: wild values, and runs of one value held for a while (so the axis moves far)
segments = st.lists(st.tuples(wild, st.integers(1, 400)), min_size=1, max_size=12)
commands = st.sampled_from([None, None, None, "track", "track", "neutral", "hold", "quick_stop"])


@settings(max_examples=200, deadline=None, derandomize=True)
@given(segs=segments, cmds=st.lists(commands, min_size=12, max_size=12), which=st.integers(0, 1),
       x0=st.floats(-0.5, 0.5), v0=st.floats(-0.5, 0.5))
def test_envelope_keeps_every_limit_whatever_the_setpoints(segs: list[tuple[float | None, int]],
                                                           cmds: list[str | None], which: int, x0: float,
                                                           v0: float) -> None:
    lim = AXES[which]
    scale = 1.0 if which == 0 else lim.soft_max / RAIL.soft_max
    x0, v0 = x0 * scale, v0 * scale * 0.2
    s = tracking(x0, v0)
    xs: list[float] = []
    states = []
    for (sp, n), cmd in zip(segs, cmds, strict=False):
        for k in range(n):
            s, x = sf.step(s, None if sp is None else sp * scale, DT, lim, cmd if k == 0 else None)
            xs.append(x)
            states.append(s)
            assert s.position == x and s.mode in sf.MODES
    check_invariants(np.array(xs), states, lim, x0, v0)


def test_double_integrator_through_the_commands_stays_inside() -> None:
    """An ideal double integrator driven by the commands' second differences (10 sub-samples per cycle)."""
    lim = RAIL
    rng = np.random.default_rng(1)
    sps = np.repeat(rng.uniform(-3, 3, 40), 150)
    s = tracking()
    xs, _ = sf.run(sps, DT, lim, s)
    x = np.concatenate(([0.0, 0.0], xs))
    u = np.diff(x, 2) / DT**2
    pos, vel = 0.0, 0.0
    tau = np.linspace(0.0, DT, 11)[1:]
    worst = 0.0
    for uk in u:
        sub = pos + vel * tau + 0.5 * uk * tau**2
        worst = max(worst, float(np.max(np.abs(sub))))
        pos, vel = pos + vel * DT + 0.5 * uk * DT**2, vel + uk * DT
    assert worst <= lim.soft_max
    assert float(np.max(np.abs(xs))) > 0.54  # it did go to the ends


def test_feasible_cueing_passes_unchanged() -> None:
    # 0.2 m, 0.5 Hz sine (|v| 0.63 m/s, |a| 1.97 m/s², |j| 6.2 m/s³), from its own initial state
    w = 2 * math.pi * 0.5
    t = np.arange(1, 10_001) * DT
    ref = 0.2 * np.sin(w * t)
    out, s = sf.run(ref, DT, RAIL, tracking(0.0, 0.2 * w))
    assert np.max(np.abs(out - ref)) < 1e-9 and s.clamped == 0
    # and faded in from rest (smoothstep over 2 s)
    fade = np.clip(t / 2.0, 0, 1)
    ref2 = ref * fade**3 * (10 - 15 * fade + 6 * fade**2)
    out2, s2 = sf.run(ref2, DT, RAIL, tracking())
    assert np.max(np.abs(out2 - ref2)) < 1e-9 and s2.clamped == 0
    # the seat: 5°, 0.2 Hz
    ref3 = math.radians(5) * np.sin(2 * math.pi * 0.2 * t)
    out3, s3 = sf.run(ref3, DT, SEAT, tracking(0.0, math.radians(5) * 2 * math.pi * 0.2))
    assert np.max(np.abs(out3 - ref3)) < 1e-9 and s3.clamped == 0


@pytest.mark.parametrize("lim", AXES, ids=["rail", "seat"])
def test_watchdog_returns_to_neutral_below_threshold_then_holds(lim: AxisLimits) -> None:
    scale = lim.soft_max / RAIL.soft_max
    w = 2 * math.pi * 0.5
    t = np.arange(1, 1001) * DT
    ref = list(0.3 * scale * np.sin(w * t))  # moving fast when the setpoints stop
    s = tracking(0.0, 0.3 * scale * w)
    for sp in ref:
        s, _ = sf.step(s, sp, DT, lim)
    assert s.mode == "track" and abs(s.velocity) > 0.1 * scale
    xs, states = [s.position], [s]
    for k in range(40_000):
        s, x = sf.step(s, None, DT, lim)
        xs.append(x)
        states.append(s)
        if k == round(lim.watchdog_s / DT) - 1:
            assert s.mode == "track"  # the timeout itself is still fresh
        if k == round(lim.watchdog_s / DT):
            assert s.mode == "neutral" and s.watchdog_trips == 1
        if s.mode == "hold" and abs(s.velocity) < 1e-9:
            break
    assert s.mode == "hold" and abs(s.position - lim.neutral) < 1e-5
    xa = np.array(xs)
    acc = np.diff(xa, 2) / DT**2
    vel = np.diff(xa) / DT
    ret = np.array([st.stopped for st in states])  # the return phase (after the stop)
    first = int(np.argmax(ret))
    assert first > 0
    assert np.max(np.abs(acc[first - 1:])) <= lim.neutral_acceleration * (1 + 1e-6) + 1e-9
    assert np.max(np.abs(vel[first:])) <= lim.neutral_velocity * (1 + 1e-9)
    # a fresh setpoint does not resume; command='track' does, and rejoins within the limits
    for _ in range(50):
        s, x = sf.step(s, 0.1 * scale, DT, lim)
    assert s.mode == "hold" and abs(x - lim.neutral) < 1e-5
    x0, v0, a0 = s.position, s.velocity, s.acceleration
    out, ss = [], []
    s, x = sf.step(s, 0.1 * scale, DT, lim, "track")
    out.append(x)
    ss.append(s)
    for _ in range(4000):
        s, x = sf.step(s, 0.1 * scale, DT, lim)
        out.append(x)
        ss.append(s)
    check_invariants(np.array(out), ss, lim, x0, v0, a0)
    assert abs(out[-1] - 0.1 * scale) < 1e-9 and s.mode == "track"


def test_nonfinite_setpoint_trips_the_watchdog() -> None:
    s = tracking(0.1)
    s, _ = sf.step(s, 0.1, DT, RAIL)
    s, x = sf.step(s, math.nan, DT, RAIL)
    assert s.mode == "neutral" and s.nonfinite == 1 and s.watchdog_trips == 1 and x == pytest.approx(0.1)
    s, _ = sf.step(s, math.inf, DT, RAIL)
    assert s.nonfinite == 2 and s.watchdog_trips == 1


@pytest.mark.parametrize("v0", [2.0, -1.2, 0.5, 0.05])
def test_quick_stop_reaches_standstill_in_time(v0: float) -> None:
    lim = RAIL
    s = tracking(0.0, v0)
    s, _ = sf.step(s, v0 * DT, DT, lim, "quick_stop")
    a_qs = lim.quick_stop_deceleration
    # v/a_qs, plus the jerk-limited ramps in and out, plus the linear tail below 1e-4 m/s (rate 20/s)
    budget = abs(v0) / a_qs + 2 * a_qs / lim.jerk + 0.25
    n = 0
    while abs(s.velocity) > 1e-4:
        s, _ = sf.step(s, 0.4, DT, lim)
        n += 1
        assert n * DT <= budget
    assert s.mode == "quick_stop"
    x_stop = s.position
    for _ in range(500):
        s, _ = sf.step(s, 0.4, DT, lim)
    assert s.mode == "quick_stop" and abs(s.velocity) < 1e-5 and abs(s.position - x_stop) < 1e-4


def test_run_equals_loop_and_two_halves() -> None:
    rng = np.random.default_rng(7)
    sps: list[float | None] = [float(v) for v in np.repeat(rng.uniform(-1, 1, 30), 40)]
    for k in range(0, len(sps), 97):
        sps[k] = None
    sps[500] = math.nan
    cmds: list[str | None] = [None] * len(sps)
    cmds[600] = "track"
    s0 = tracking()
    whole, sw = sf.run(sps, DT, RAIL, s0, cmds)
    loop, s = [], s0
    for sp, c in zip(sps, cmds, strict=True):
        s, x = sf.step(s, sp, DT, RAIL, c)
        loop.append(x)
    a, sa = sf.run(sps[:555], DT, RAIL, s0, cmds[:555])
    b, sb = sf.run(sps[555:], DT, RAIL, sa, cmds[555:])
    assert np.array_equal(whole, np.array(loop)) and np.array_equal(whole, np.concatenate([a, b]))
    assert sw == s == sb
    assert sw.nonfinite == 1 and sw.watchdog_trips >= 1 and sw.clamped > 0


def test_hold_is_the_initial_mode_and_does_not_move() -> None:
    s = sf.initial_state(0.2)
    out, s = sf.run([0.4] * 100, DT, RAIL, s)
    assert s.mode == "hold" and np.all(out == 0.2)
    with pytest.raises(ValueError):
        sf.step(s, 0.0, DT, RAIL, "dance")


def test_torque_is_clamped_rate_limited_and_ramps_to_zero_when_stale() -> None:
    lim = WHEEL
    s = TorqueState()
    s, tq = sf.torque_step(s, 100.0, DT, lim)
    assert tq == pytest.approx(lim.max_rate * DT) and s.clamped == 1
    for _ in range(100):
        s, tq = sf.torque_step(s, 100.0, DT, lim)
    assert tq == lim.max_torque
    outs = []
    for _ in range(200):
        s, tq = sf.torque_step(s, None, DT, lim)
        outs.append(tq)
    o = np.array(outs)
    assert np.all(o[:20] == lim.max_torque) and o[-1] == 0.0 and s.watchdog_trips == 1
    assert np.all(np.abs(np.diff(o)) <= lim.max_rate * DT * (1 + 1e-12))
    s, _ = sf.torque_step(s, 2.0, DT, lim)
    s, tq = sf.torque_step(s, math.nan, DT, lim)  # non-finite: ramps to 0 at once
    assert s.nonfinite == 1 and tq == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(seq=st.lists(st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)), max_size=300))
def test_torque_never_exceeds_its_limits(seq: list[float | None]) -> None:
    s = TorqueState()
    last = 0.0
    for tq in seq:
        s, out = sf.torque_step(s, tq, DT, WHEEL)
        assert abs(out) <= WHEEL.max_torque and abs(out - last) <= WHEEL.max_rate * DT * (1 + 1e-12)
        last = out


def test_config_file_and_errors(tmp_path: Path) -> None:
    rail, seat, wheel = sf.load_limits()
    assert (rail.soft_min, rail.soft_max, rail.velocity, rail.jerk) == (-0.55, 0.55, 2.0, 60.0)
    assert rail.acceleration == pytest.approx(0.66 * sf.G) and rail.neutral_acceleration == 0.08
    assert seat.soft_max == pytest.approx(math.radians(10)) and seat.neutral_velocity < math.radians(3)
    assert rail.watchdog_s == seat.watchdog_s == wheel.watchdog_s == 0.050
    assert isinstance(wheel, TorqueLimits)
    f = tmp_path / "g.toml"
    f.write_text("[rail]\nvelocity_mps = 'fast'\n")
    with pytest.raises(ConfigError, match=r"\[rail\]\.velocity_mps"):
        sf.load_limits(f)
    f.write_text("[seat]\nsoft_max_m = 1.0\n")
    with pytest.raises(ConfigError, match=r"\[seat\]\.soft_max_m: unknown key"):
        sf.load_limits(f)
    f.write_text("[rail]\nneutral_acceleration_mps2 = 100.0\n")
    with pytest.raises(ConfigError, match="neutral_acceleration"):
        sf.load_limits(f)
    f.write_text("[watchdog]\ntimeout_ms = 30\n")
    assert sf.load_limits(f)[0] == dataclasses.replace(sf.RAIL_LIMITS, watchdog_s=0.03)


@pytest.mark.parametrize("text,match", [
    ("[rail]\nsoft_min_m = -50.0\nsoft_max_m = 50.0\n", r"\[rail\] soft limits \[-50, 50\] reach beyond 0.57"),
    ("[seat]\nsoft_max_deg = 11.9\n", r"\[seat\] soft limits .* reach beyond"),
    ("[rail]\nvelocity_mps = 5.0\n", r"no-load speed at its bus voltage, 4.32 m/s"),       # 1400 V / 324 V per m/s
    ("[rail]\nacceleration_g = 1.5\n", r"peak current gives the moving mass, 1.28 g"),
    ("[wheel]\nmax_torque_nm = 12.0\n", r"motor's peak, 10 N·m"),                          # 0.5 N·m/A × 20 A
])
def test_limits_the_hardware_cannot_honour_are_refused(tmp_path: Path, text: str, match: str) -> None:
    """Issue 13, hole 5: a limits file with the soft limits at ±50 m (end stops ±0.6 m) was accepted."""
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        sf.load_limits(f)
