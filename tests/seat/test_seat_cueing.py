"""Seat cueing (§III.D): the Fig. 16 case through the core, limits on any input, return to neutral below the
rotation threshold, conditions, stop-and-continue, the reused classical washout."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from services.common.params import ConfigError
from services.common.physics import G
from services.cueing import classical
from services.cueing.vestibular import TILT_RATE_THRESHOLD
from services.platform.limits import SEAT_LIMITS
from services.seat import bust
from services.seat import cueing as sc

DT = 0.01
PARAMS = {(part, cond): sc.params_for(part, cond, DT) for part in ("seat", "back")
          for cond in ("full", "W-On", "L-On", "S-On", "W-Off", "L-Off", "S-Off")}
ON = [k for k, p in PARAMS.items() if p.active]
LIM = sc.SeatCueingParams()
# The paper's seat cueing (§III.D, Fig. 16) at the axis's own rate limit (20 °/s); the conditions rotate the seat
# below the 3 °/s canal threshold (issue 14: bust and tilt together), which lowers the bust's washout gain.
PAPER = replace(PARAMS[("seat", "full")], rate_max=SEAT_LIMITS.velocity)
EPS = 1e-9

wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
plateaus = st.builds(
    lambda levels, widths: np.concatenate([np.full(w, lv) for lv, w in zip(levels, widths, strict=False)]),
    st.lists(st.floats(-3 * G, 3 * G), min_size=1, max_size=6), st.lists(st.integers(1, 200), min_size=6, max_size=6))


def _dirty(u: np.ndarray, bad: list[tuple[int, float]]) -> np.ndarray:
    u = u.copy()
    for i, v in bad:
        if i < u.size:
            u[i] = v
    return u


def _steps(p: sc.SeatCueingParams, u: np.ndarray, ap: np.ndarray, s: sc.SeatState | None = None
           ) -> tuple[np.ndarray, sc.SeatState]:
    s = s if s is not None else sc.initial_state(p)
    rows = []
    for x, a in zip(u, ap, strict=True):
        s, cue = sc.step(s, float(x), p, float(a))
        rows.append(cue)
    return np.asarray(rows, dtype=float).reshape(-1, len(sc.SEAT_COLUMNS)), s


def test_fig16_case_through_the_core() -> None:
    """3 m/s² from t = 1 s on the vehicle and the platform (Fig. 16), whole seat, full condition, 100 Hz.

    Onset: the seat's angular acceleration is K·c·3 = 1.2361 rad/s² in continuous time, with c = 0.9349 rad/s² per
    m/s² (eq. (39), appendix B) and K = 0.4407 (the design rule: 90 % of 1.311 rad/s² for a 0.3 g pulse); the
    first sample of the Tustin high-pass is 2.8 % lower, 1.2012 rad/s² (gain 1/((1 + ωb dt/2)(1 + ζωn dt +
    ωn² dt²/4)) = 0.9718 at dt = 0.01 s). It is backwards — the bust rocks opposite to the acceleration; its
    linear acceleration at 0.95 m is −1.1412 m/s² and the bust is subjected to the difference
    3 − 1.1412 = 1.8588 m/s² (in the car, eq. (39) unwashed: 0.3354 m/s²). Then the washout returns the seat to
    neutral and the bust feels the platform alone.
    """
    p = PAPER
    w = sc.washout_params(p)
    gain_k = w.K
    assert gain_k == pytest.approx(0.4407, abs=1e-4)
    assert sc.gain(p) == pytest.approx(0.9349, abs=1e-4)
    n0, n = 100, 6000
    u = np.concatenate((np.zeros(n0), np.full(n, 3.0)))
    out, _ = sc.run(u, p, a_platform=u)
    onset = out[n0]
    c = sc.SeatCue(*onset)
    assert c.bust_target == pytest.approx(2.8048, abs=1e-4)
    tustin = 1 / ((1 + w.omega_b * DT / 2) * (1 + w.zeta * w.omega_n * DT + (w.omega_n * DT) ** 2 / 4))
    assert c.acceleration == pytest.approx(w.K * sc.gain(p) * 3.0 * tustin, rel=1e-9)
    assert c.acceleration == pytest.approx(1.2012, abs=1e-4)
    assert c.acceleration > 0 and c.seat_linear < 0 < 3.0                      # opposite to the acceleration
    assert c.seat_linear == pytest.approx(-0.95 * c.acceleration, rel=1e-12)
    assert c.bust_cue == pytest.approx(1.8588, abs=1e-4)
    assert 0 < c.bust_cue < 3.0                                               # the difference of the two
    assert c.bust_ref == pytest.approx(0.3354, abs=1e-4)
    held = out[n0:]
    assert held[:, 0].max() > math.radians(5.0)                               # the seat tilts back ...
    assert abs(held[-1, 0]) < math.radians(0.05)                              # ... and returns (60 s)
    assert held[-1, 5] == pytest.approx(3.0, abs=1e-3)                        # then the platform alone
    assert np.all(held[:, 0] >= -1e-6)                                        # never a forward (false) tilt


@settings(max_examples=60, deadline=None)
@given(u=plateaus, ap=st.lists(wild, max_size=40), bad=st.lists(st.tuples(st.integers(0, 1199), wild), max_size=10),
       which=st.sampled_from(ON))
def test_angle_rate_and_acceleration_within_limits_on_any_input(u: np.ndarray, ap: list[float],
                                                                bad: list[tuple[int, float]],
                                                                which: tuple[str, str]) -> None:
    p = PARAMS[which]
    ax = _dirty(u, bad)
    a_p = np.resize(np.asarray([*ap, 0.0]), ax.size)
    out, s = sc.run(ax, p, a_platform=a_p)
    looped, _ = _steps(p, ax[:300], a_p[:300])
    for o in (out, looped):
        assert np.all(np.isfinite(o))
        assert np.max(np.abs(o[:, 0])) <= LIM.angle_max + EPS
        assert np.max(np.abs(o[:, 1])) <= LIM.rate_max + EPS
        assert np.max(np.abs(o[:, 2])) <= LIM.accel_max + EPS
    assert s.washout.nonfinite == int(np.sum(~np.isfinite(ax)))


@settings(max_examples=40, deadline=None)
@given(u=plateaus, cut=st.floats(0.0, 1.0), which=st.sampled_from(ON), dt=st.sampled_from([0.01, 0.001]),
       bad=st.lists(st.tuples(st.integers(0, 1199), st.sampled_from([math.nan, math.inf, -math.inf])), max_size=5))
def test_step_equals_run_equals_run_over_halves(u: np.ndarray, cut: float, which: tuple[str, str], dt: float,
                                                bad: list[tuple[int, float]]) -> None:
    p = sc.params_for(which[0], which[1], dt)
    ax = _dirty(u, bad)
    a_p = _dirty(np.roll(u, 7) * 0.5, bad[::-1])
    whole, s_whole = sc.run(ax, p, a_platform=a_p)
    k = int(cut * ax.size)
    first, s1 = sc.run(ax[:k], p, a_platform=a_p[:k])
    second, s2 = sc.run(ax[k:], p, s1, a_platform=a_p[k:])
    looped, s_loop = _steps(p, ax, a_p)
    np.testing.assert_allclose(np.vstack([first, second]), whole, rtol=0, atol=1e-9)
    # the classical core's contract: after a saturation its vectorised envelope may differ by ≤ 8e-9 in a
    # (tests/cueing/test_classical.py), × c ≤ 1.8 here
    np.testing.assert_allclose(looped, whole, rtol=0, atol=2e-8)
    for s in (s2, s_loop):
        assert s.nonfinite_platform == s_whole.nonfinite_platform
        assert s.washout.nonfinite == s_whole.washout.nonfinite
        assert s.last_platform == s_whole.last_platform


@settings(max_examples=50, deadline=None)
@given(amp=st.floats(-2 * G, 2 * G).filter(lambda a: abs(a) > 0.05), hold=st.floats(0.3, 40.0),
       part=st.sampled_from(["seat", "back"]))
@example(amp=19.0, hold=3.0, part="seat")   # the rate limiter still at the threshold after the settling time
def test_return_to_neutral_is_below_the_rotation_threshold(amp: float, hold: float, part: str) -> None:
    """A sustained acceleration (held ``hold`` s, then released). Each change of the input is cued by the onset
    dynamics (the cue, perceived on purpose); once they have died out — T = 5 time constants of the slower
    high-pass pole, 5/(ωn(ζ − √(ζ² − 1))) = 3.1 s — the seat goes back to neutral at less than the 3 °/s rotation
    threshold (Groen & Bles 2004), while held and after the release — at most at it, where a large input keeps the
    rate limiter (set to the threshold) active; 45 s after the release it is at neutral."""
    p = PARAMS[(part, "full")]
    w = sc.washout_params(p)
    settle = round(5 / (w.omega_n * (w.zeta - math.sqrt(w.zeta**2 - 1))) / DT)
    n_on, n_off = round(hold / DT), 4500
    u = np.concatenate((np.zeros(10), np.full(n_on, amp), np.zeros(n_off)))
    out, _ = sc.run(u, p)
    rate = out[:, 1]
    held = rate[10 + settle:10 + n_on]
    released = rate[10 + n_on + settle:]
    for r in (held, released):
        if r.size:
            assert np.max(np.abs(r)) <= TILT_RATE_THRESHOLD * (1 + 1e-12)
    assert abs(out[-1, 0]) < math.radians(0.05)


def test_onset_rate_is_perceived_return_is_not() -> None:
    """The cue itself is the rotation (the driver "perceives the angular acceleration which moves the seat",
    §III.D): at the axis's rate limit, the design pulse's onset exceeds the threshold, its return stays below it.
    In the conditions the rate stays below it throughout (the test after this one)."""
    p = PAPER
    u = np.concatenate((np.zeros(10), np.full(300, classical.DESIGN_PULSE_MPS2), np.zeros(4000)))
    out, _ = sc.run(u, p)
    assert np.max(np.abs(out[:, 1])) > TILT_RATE_THRESHOLD
    assert np.max(np.abs(out[:, 0])) <= 0.9 * LIM.angle_max          # the design pulse fits with the margin
    assert np.max(np.abs(out[:, 2])) <= 0.9 * LIM.accel_max + 1e-9


@settings(max_examples=30, deadline=None)
@given(u=plateaus, cond=st.sampled_from(["W-Off", "L-Off", "S-Off"]), part=st.sampled_from(["seat", "back"]))
def test_conditions_without_the_seat_keep_it_still(u: np.ndarray, cond: str, part: str) -> None:
    p = PARAMS[(part, cond)]
    out, _ = sc.run(u, p, a_platform=u)
    assert not p.active
    assert np.all(out[:, :3] == 0.0) and np.all(out[:, 4] == 0.0)
    np.testing.assert_allclose(out[:, 3], bust.gain(p.bust) * np.clip(u, -sc.INPUT_LIMIT_MPS2, sc.INPUT_LIMIT_MPS2))
    assert sc.step(sc.initial_state(p), 5.0, p, 5.0)[1][:3] == (0.0, 0.0, 0.0)


def test_conditions_with_the_seat_move_it_and_the_rail_counts_only_where_it_moves() -> None:
    u = np.concatenate((np.zeros(10), np.full(300, -3.0), np.zeros(100)))
    for cond in ("W-On", "L-On", "S-On", "full"):
        p = PARAMS[("seat", cond)]
        out, _ = sc.run(u, p, a_platform=u)
        assert p.active and out[:, 0].min() < -math.radians(1.0)           # braking: the bust rocks forward
        expect = (u if p.rail_on else 0.0) + out[:, 4]
        np.testing.assert_allclose(out[:, 5], expect, rtol=0, atol=1e-12)
    assert not PARAMS[("seat", "W-On")].rail_on and PARAMS[("seat", "S-On")].rail_on


def test_the_part_switch_changes_the_bust_and_the_gain() -> None:
    seat, back = PARAMS[("seat", "full")], PARAMS[("back", "full")]
    assert seat.part == "seat" and back.part == "back"
    ks, kb = sc.washout_params(seat).K, sc.washout_params(back).K
    assert kb < ks <= 1.0
    # the limits set K·c: both parts command the same motion per m/s², and restitute different shares of their bust
    assert kb * sc.gain(back) == pytest.approx(ks * sc.gain(seat), rel=1e-6)
    assert sc.washout_params(seat).omega_b == pytest.approx(0.9 * TILT_RATE_THRESHOLD / math.radians(10.0))


def test_config_errors_name_the_field(tmp_path: object) -> None:
    from pathlib import Path

    f = Path(str(tmp_path)) / "seat.toml"
    f.write_text("[seat]\n[back]\n[cueing]\nangle_max_degs = 10\n")
    with pytest.raises(ConfigError, match=r"cueing\.angle_max_degs: unknown key"):
        sc.params_for("seat", None, DT, seat_config=f)
    f.write_text("[seat]\n[back]\nm = -1.0\n")
    with pytest.raises(ConfigError, match="m must be > 0"):
        sc.params_for("back", None, DT, seat_config=f)
    with pytest.raises(ConfigError, match="unknown seat part 'chair'"):
        bust.bust_for("chair")
    with pytest.raises(ConfigError, match="unknown condition 'Moon'"):
        sc.params_for("seat", "Moon", DT)


# --- sustained cues: the cueing's tilt coordination through the seat (issue 14) ---------------------------------

tilts = st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-5.0, 5.0)), min_size=1, max_size=30)


def _tilt_series(pairs: list[tuple[float, float]], n: int) -> np.ndarray:
    return np.resize(np.asarray(pairs, dtype=float), (n, 2))


@settings(max_examples=40, deadline=None)
@given(u=plateaus, pairs=tilts, which=st.sampled_from(ON),
       bad=st.lists(st.tuples(st.integers(0, 1199), st.sampled_from([math.nan, math.inf])), max_size=4))
def test_with_any_tilt_reference_the_seat_keeps_its_limits_and_step_equals_run(
        u: np.ndarray, pairs: list[tuple[float, float]], which: tuple[str, str], bad: list[tuple[int, float]]) -> None:
    p = PARAMS[which]
    tl = _tilt_series(pairs, u.size)
    for i, v in bad:
        if i < u.size:
            tl[i, i % 2] = v
    whole, s_whole = sc.run(u, p, tilt=tl)
    k = u.size // 3
    first, s1 = sc.run(u[:k], p, tilt=tl[:k])
    second, _ = sc.run(u[k:], p, s1, tilt=tl[k:])
    s = sc.initial_state(p)
    rows = []
    for x, (th, w) in zip(u, tl, strict=True):
        s, cue = sc.step(s, float(x), p, 0.0, float(th), float(w))
        rows.append(cue)
    looped = np.asarray(rows, dtype=float)
    assert p.rate_max <= TILT_RATE_THRESHOLD + EPS          # the conditions rotate the driver below the threshold
    for o in (whole, looped):
        assert np.all(np.isfinite(o))
        assert np.max(np.abs(o[:, 0])) <= LIM.angle_max + EPS
        assert np.max(np.abs(o[:, 1])) <= p.rate_max + EPS
        assert np.max(np.abs(o[:, 2])) <= LIM.accel_max + EPS
    np.testing.assert_allclose(np.vstack([first, second]), whole, rtol=0, atol=1e-9)
    np.testing.assert_allclose(looped, whole, rtol=0, atol=2e-8)
    assert s.nonfinite_platform == s_whole.nonfinite_platform == len({i for i, _ in bad if i < u.size})


def test_a_sustained_acceleration_leaves_the_seat_tilted_by_the_cueings_tilt_coordination() -> None:
    """1 m/s² held for 40 s: the bust restitution alone washes out to neutral; with the classical tilt channel the
    seat ends at the cueing's tilt, asin(K_tilt·1/g) = 3.5° backwards (a forward acceleration leans the driver
    back), rate-limited below the 3 °/s canal threshold, and g·sin θ then renders K_tilt of the sustained force."""
    p = replace(PARAMS[("seat", "S-On")], rate_max=SEAT_LIMITS.velocity)  # room for both: they add exactly
    n = round(60.0 / DT)
    ax = np.zeros(n)
    ax[100:4100] = 1.0
    cp = classical.ClassicalParams(dt=DT, tilt=True)
    cues, _ = classical.run(ax, cp)
    bust_only, _ = sc.run(ax, p)
    with_tilt, _ = sc.run(ax, p, tilt=cues[:, 3:5])
    end = 4000                                          # 39 s into the hold
    assert abs(bust_only[end, 0]) < math.radians(0.3)
    # the two channels add: the cueing's tilt (taken half a step back, where the backward-Euler tilt and the seat's
    # constant-acceleration kinematics agree) plus the bust's washout. The tilt's rate steps to 2.7 °/s within one
    # sample, which the seat's 75 °/s² cannot: its envelope joins the ramp a few samples late (< 0.5°), then exactly
    ref = cues[:, 3] - 0.5 * cues[:, 4] * DT + bust_only[:, 0]
    assert np.max(np.abs(with_tilt[:, 0] - ref)) < math.radians(0.5)
    np.testing.assert_allclose(with_tilt[end - 500:end, 0], ref[end - 500:end], rtol=0, atol=1e-9)
    assert with_tilt[end, 0] == pytest.approx(cues[end, 3] + bust_only[end, 0], abs=1e-9)
    assert G * math.sin(with_tilt[end, 0]) == pytest.approx(cp.K_tilt * 1.0, abs=0.01)
    assert np.max(np.abs(cues[:, 4])) <= TILT_RATE_THRESHOLD + EPS
    # and it comes back to neutral after the hold, within the seat's limits all along
    assert abs(with_tilt[-1, 0]) < math.radians(0.5)
    assert np.max(np.abs(with_tilt[:, 0])) <= LIM.angle_max + EPS
    # in the condition itself the sum is held below the canal threshold, and it still ends at the cueing's tilt
    cond, _ = sc.run(ax, PARAMS[("seat", "S-On")], tilt=cues[:, 3:5])
    assert np.max(np.abs(cond[:, 1])) <= TILT_RATE_THRESHOLD + EPS < np.max(np.abs(with_tilt[:, 1]))
    assert cond[end, 0] == pytest.approx(with_tilt[end, 0], abs=math.radians(0.05))


def test_without_the_seat_the_tilt_is_not_rendered() -> None:
    p = PARAMS[("seat", "L-On")] if not PARAMS[("seat", "L-On")].active else PARAMS[("seat", "W-Off")]
    tl = np.tile([math.radians(5.0), 0.0], (500, 1))
    out, _ = sc.run(np.ones(500), p, tilt=tl)
    assert not out[:, :3].any()
