"""Classical washout (paper §III.A, eq. 23–30): limits, stop-and-continue, washout, onset, continuous model, tilt."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from services.common.physics import G
from services.cueing import classical as c
from services.cueing.base import MotionLimits, load_conditions
from services.cueing.vestibular import TILT_RATE_THRESHOLD

CONDS = load_conditions()
LIMITS = [MotionLimits(), CONDS["L-Off"].limits, CONDS["S-Off"].limits]
TOL = 1e-9


def _steps(p: c.ClassicalParams, u: np.ndarray, s: c.ClassicalState | None = None
           ) -> tuple[np.ndarray, c.ClassicalState]:
    s = s if s is not None else c.initial_state(p)
    rows = []
    for x in u:
        s, cue = c.step(s, float(x), p)
        rows.append(cue)
    return np.asarray(rows, dtype=float).reshape(-1, 5), s


def _assert_step_equals_run(looped: np.ndarray, whole: np.ndarray, saturated: bool) -> None:
    """x, v, tilt, tilt rate to 1e-9; the acceleration too unless the envelope saturated somewhere.

    After a saturation, envelope_run re-enters its fast path (output = reference) once its state is within
    tol = 1e-9 of the reference, where envelope_step would still add the correction ω_c²·Δx + 2ω_c·Δv
    (ω_c = 2 rad/s): up to (ω_c² + 2ω_c)·1e-9 = 8e-9 in a — base.envelope_run's contract (test_base: 1e-7).
    """
    np.testing.assert_allclose(looped[:, [0, 1, 3, 4]], whole[:, [0, 1, 3, 4]], rtol=0, atol=TOL)
    np.testing.assert_allclose(looped[:, 2], whole[:, 2], rtol=0, atol=1e-8 if saturated else TOL)


def _assert_within(cues: np.ndarray, lim: MotionLimits) -> None:
    assert np.all(np.isfinite(cues))
    assert np.max(np.abs(cues[:, 0])) <= lim.position_m + TOL
    assert np.max(np.abs(cues[:, 1])) <= lim.velocity_mps + TOL
    assert np.max(np.abs(cues[:, 2])) <= lim.acceleration_mps2 + TOL
    assert np.max(np.abs(cues[:, 3])) <= lim.tilt_rad + TOL
    assert np.max(np.abs(cues[:, 4])) <= lim.tilt_rate_radps + TOL


# random traces up to ±1 g: a few held levels (steps) plus noise, NaN-free
traces = st.builds(
    lambda levels, widths, noise, seed: _trace(levels, widths, noise, seed),
    st.lists(st.floats(-G, G), min_size=1, max_size=6),
    st.lists(st.integers(1, 150), min_size=6, max_size=6),
    st.floats(0.0, 3.0),
    st.integers(0, 2**31 - 1),
)


def _trace(levels: list[float], widths: list[int], noise: float, seed: int) -> np.ndarray:
    u = np.concatenate([np.full(w, lv) for lv, w in zip(levels, widths, strict=False)])
    u = u + noise * np.random.default_rng(seed).normal(size=u.size)
    out: np.ndarray = np.clip(u, -G, G)
    return out


@settings(max_examples=60, deadline=None)
@given(u=traces, which=st.integers(0, 2), tilt=st.booleans(), tuned=st.booleans())
def test_limits_hold_for_any_trace(u: np.ndarray, which: int, tilt: bool, tuned: bool) -> None:
    """Issue 3 invariant: x, v, a, tilt, tilt rate within the limits in force (default, L-Off, S-Off)."""
    lim = LIMITS[which]
    p = c.params_for(lim, 0.01, tilt) if tuned else c.ClassicalParams(tilt=tilt, limits=lim)
    cues, s = c.run(u, p)
    _assert_within(cues, lim)
    # the step API goes through the same envelope
    cues_step, _ = _steps(p, u[:200])
    _assert_within(cues_step, lim)
    assert s.nonfinite == 0


@settings(max_examples=40, deadline=None)
@given(u=traces, tilt=st.booleans(), cut=st.floats(0.0, 1.0), dt=st.sampled_from([0.01, 0.001]))
def test_run_equals_halves_equals_step_loop(u: np.ndarray, tilt: bool, cut: float, dt: float) -> None:
    p = c.ClassicalParams(tilt=tilt, dt=dt, limits=LIMITS[1])
    whole, s_whole = c.run(u, p)
    k = int(cut * u.size)
    first, s1 = c.run(u[:k], p)
    second, s2 = c.run(u[k:], p, s1)
    np.testing.assert_allclose(np.vstack([first, second]), whole, rtol=0, atol=TOL)
    looped, s_loop = _steps(p, u)
    _assert_step_equals_run(looped, whole, s_whole.env.limited > 0)
    for a, b in ((s2, s_whole), (s_loop, s_whole)):
        np.testing.assert_allclose(a.hp + a.q + a.lp + (a.tilt,), b.hp + b.q + b.lp + (b.tilt,), rtol=1e-12, atol=TOL)
        np.testing.assert_allclose(a.env[:3], b.env[:3], atol=TOL)
        assert a.env.limited == b.env.limited


@settings(max_examples=40, deadline=None)
@given(u=traces, tilt=st.booleans(), bad=st.lists(st.tuples(st.integers(0, 899), st.sampled_from(
    [math.nan, math.inf, -math.inf])), min_size=1, max_size=8))
def test_nonfinite_input_is_held_and_counted(u: np.ndarray, tilt: bool, bad: list[tuple[int, float]]) -> None:
    p = c.ClassicalParams(tilt=tilt)
    dirty = u.copy()
    held = u.copy()
    idx = sorted({i for i, _ in bad if i < u.size})
    for i, val in bad:
        if i < u.size:
            dirty[i] = val
    for i in idx:  # hold the last valid input (0 before any: the initial state's last_input)
        held[i] = held[i - 1] if i > 0 else 0.0
    cues, s = c.run(dirty, p)
    ref, _ = c.run(held, p)
    assert np.all(np.isfinite(cues))
    np.testing.assert_allclose(cues, ref, rtol=0, atol=1e-12)
    assert s.nonfinite == len(idx)
    cues_step, s_step = _steps(p, dirty)
    _assert_step_equals_run(cues_step, ref, s.env.limited > 0)
    assert s_step.nonfinite == len(idx)


def test_washout_returns_to_neutral() -> None:
    """Sustained 2 m/s² for 10 s, then 0: the 3rd-order washout brings the platform home (eq. 23 × s/(s+ωb))."""
    p = c.ClassicalParams()
    dt = p.dt
    u = np.concatenate([np.zeros(100), np.full(1000, 2.0), np.zeros(6000)])
    cues, s = c.run(u, p)
    assert s.env.limited == 0  # the default design stays inside the default limits on this manoeuvre
    # during the sustained input it already returns: τ = 1/ωb ≈ 3.3 s; lsim of position_tf gives 0.0127 m
    # at 10 s against a 0.125 m peak (the 2nd-order-only eq. 23 would sit at K·a/ωn² = 0.19 m)
    assert abs(cues[1099, 0]) < 0.015 and np.max(np.abs(cues[:1100, 0])) > 0.1
    # 40 s after the release (≈ 12 time constants of ωb): back to neutral
    tail = cues[int(50 / dt):]
    assert np.max(np.abs(tail[:, 0])) < 1e-3
    assert np.max(np.abs(tail[:, 1])) < 1e-3
    assert abs(cues[-1, 0]) < 1e-6 and abs(cues[-1, 1]) < 1e-6


def test_onset_cue_has_the_vehicle_sign_and_gain_k() -> None:
    """At a step the high-pass passes it (HP(∞) = 1): the first sample is ≈ K·a, same sign (eq. 23)."""
    for amp in (-3.0, 2.0):
        p = c.ClassicalParams()
        u = np.concatenate([np.zeros(10), np.full(200, amp)])
        cues, _ = c.run(u, p)
        a0 = cues[10, 2]
        # Tustin of the high-pass at the step sample: c·1 with c = K·g1·g2 (≈ 0.97 K at 100 Hz)
        assert np.sign(a0) == np.sign(amp)
        assert a0 == pytest.approx(p.K * amp, rel=0.05)
        # and then it washes out monotonically while the step lasts (over-damped ζ > 1: no reversal early)
        assert np.all(np.sign(cues[10:40, 2]) == np.sign(amp))


def test_position_matches_the_continuous_transfer_function() -> None:
    """Reference vs scipy.signal.lsim of X/u = K s/((s² + 2ζωn s + ωn²)(s + ωb)) (module docstring).

    Tolerance: the Tustin map and the sampled step differ from the continuous step by about half a sample
    of time shift, i.e. |x error| ≲ max|v|·dt/2 (+ O(dt²)); at 100 Hz and a 1 m/s² step that is
    ≈ 0.09 m/s × 0.005 s ≈ 0.5 mm. We allow 0.6 mm at 100 Hz and check it shrinks ~10× at 1 kHz.
    """
    errs = []
    for dt in (0.01, 0.001):
        p = c.ClassicalParams(dt=dt)
        t = np.arange(0.0, 30.0, dt)
        u = np.where(t >= 1.0, 1.0, 0.0)
        cues, s = c.run(u, p)
        assert s.env.limited == 0
        _, x_ref, _ = signal.lsim(c.position_tf(p), u, t)
        num_v = [p.K, 0.0, 0.0]
        _, v_ref, _ = signal.lsim((num_v, c.position_tf(p)[1]), u, t)
        e = float(np.max(np.abs(cues[:, 0] - x_ref)))
        vmax = float(np.max(np.abs(v_ref)))
        assert e < 1.2 * vmax * dt / 2 + 1e-6
        assert np.max(np.abs(cues[:, 1] - v_ref)) < 0.05 * vmax if dt == 0.01 else True
        errs.append(e)
    assert errs[1] < errs[0] / 5
    # the continuous model itself: peak of a unit step, eq. (23) with the 3rd-order pole — a number to fail
    p = c.ClassicalParams()
    t = np.arange(0.0, 30.0, 0.001)
    _, x_ref, _ = signal.lsim(c.position_tf(p), np.ones_like(t), t)
    assert 0.05 < x_ref.max() < p.K / p.omega_n**2  # below the 2nd-order-only final value K/ωn² = 0.096 m


def test_acceleration_matches_the_continuous_transfer_function() -> None:
    p = c.ClassicalParams(dt=0.001)
    t = np.arange(0.0, 20.0, p.dt)
    u = np.where(t >= 1.0, 1.0, 0.0)
    cues, _ = c.run(u, p)
    _, a_ref, _ = signal.lsim(c.accel_tf(p), u, t)
    away = np.abs(t - 1.0) > 0.01  # the jump itself is a sample wide in either
    assert np.max(np.abs(cues[away, 2] - a_ref[away])) < 0.01 * p.K


def test_default_design_keeps_a_platoon_brake_inside_l_off() -> None:
    """−3 m/s² for 3 s: inside ±0.30 m / 0.4 g (L-Off) with the defaults, no envelope saturation."""
    u = np.concatenate([np.zeros(100), np.full(300, -3.0), np.zeros(3000)])
    for lim in (MotionLimits(), CONDS["L-Off"].limits):
        for tilt in (False, True):
            p = c.ClassicalParams(tilt=tilt, limits=lim)
            cues, s = c.run(u, p)
            assert s.env.limited == 0
            assert np.max(np.abs(cues[:, 0])) < 0.2  # 0.19 m (ClassicalParams docstring)
            assert cues[100, 2] < 0  # braking: the platform brakes too


def test_params_for_fits_the_design_pulse() -> None:
    for name in ("full", "L-Off", "S-Off", "W-Off"):
        lim = CONDS[name].limits
        p = c.params_for(lim, 0.01, False)
        assert 0.0 <= p.K <= c.ClassicalParams().K
        u = np.concatenate([np.zeros(10), np.full(300, -c.DESIGN_PULSE_MPS2), np.zeros(3000)])
        cues, s = c.run(u, p)
        assert s.env.limited == 0, name
        assert np.max(np.abs(cues[:, 0])) <= c.TRAVEL_MARGIN * lim.position_m + 1e-9
    assert c.params_for(CONDS["full"].limits, 0.01, False).K == 0.6
    k_s = c.params_for(CONDS["S-Off"].limits, 0.01, False).K
    assert 0.1 < k_s < 0.4
    # the K found is the largest: 5 % more breaks the 90 % rule for S-Off
    p = replace(c.params_for(CONDS["S-Off"].limits, 0.01, False), K=k_s * 1.05)
    assert not c._design_pulse_fits(p)
    assert c.params_for(CONDS["W-Off"].limits, 0.01, True).K == 0.0


def test_tilt_reaches_asin_of_the_scaled_force_and_respects_the_rate() -> None:
    """Sustained a: θ → asin(K_tilt·a/g) (tilt coordination, g·sin θ = K_tilt·a); rate ≤ 3 °/s always."""
    p = c.ClassicalParams(tilt=True)
    t = np.arange(0.0, 40.0, p.dt)
    for amp in (1.0, -1.8):  # asin(0.8·1.8/g) = 8.4°: inside the seat's 10°
        u = np.where(t >= 1.0, amp, 0.0)
        cues, _ = c.run(u, p)
        expect = math.asin(p.K_tilt * amp / G)
        assert cues[-1, 3] == pytest.approx(expect, rel=1e-4)
        assert np.max(np.abs(cues[:, 4])) <= TILT_RATE_THRESHOLD
        # the 4.8 Hz low-pass would turn at (θ/e)·ωlp, far above 3 °/s: the limiter shapes the tilt (issue 14),
        # a ramp at tilt_rate_max until the target is reached
        assert np.max(np.abs(cues[:, 4])) == pytest.approx(p.tilt_rate_max, rel=1e-6)
        ramp = np.abs(cues[:, 4]) > 0.5 * p.tilt_rate_max
        assert np.count_nonzero(ramp) * p.dt == pytest.approx(abs(expect) / p.tilt_rate_max, abs=0.05)
        # total felt force settles at K_tilt·a: the rail has washed out and hands the cue to the tilt
        f = cues[:, 2] + G * np.sin(cues[:, 3])
        assert f[-1] == pytest.approx(p.K_tilt * amp, rel=1e-3)
        # the washout's return lobe (the high-pass's opposite-sign acceleration, ≈ 0.5 s after the onset) is
        # filled by the tilt: without tilt the felt force reverses (by 0.09 and 0.16 m/s² for 1 and 1.8 m/s²); with
        # it, it does not reverse at all (rev ≤ 0: the point of the combination, module docstring)
        rev = -np.min(f[t >= 1.0] * np.sign(amp))
        cues0, _ = c.run(u, replace(p, tilt=False))
        rev0 = -np.min(cues0[t >= 1.0, 2] * np.sign(amp))
        assert rev0 > 0 and rev <= 0.0
    # a force beyond the seat's 10°: the angle limit holds, and the rate is still below threshold
    u = np.where(t >= 1.0, G, 0.0)
    cues, _ = c.run(u, p)
    assert np.max(np.abs(cues[:, 3])) == pytest.approx(p.limits.tilt_rad)
    assert np.max(np.abs(cues[:, 4])) <= TILT_RATE_THRESHOLD


def test_no_tilt_means_zero_tilt() -> None:
    u = np.sin(np.arange(500) * 0.05) * 3.0
    cues, _ = c.run(u, c.ClassicalParams(tilt=False))
    assert np.all(cues[:, 3] == 0.0) and np.all(cues[:, 4] == 0.0)


def test_rate_limiter_equals_a_plain_loop() -> None:
    rng = np.random.default_rng(3)
    target = np.cumsum(rng.normal(size=3000)) * 0.002 + np.where(np.arange(3000) % 500 < 200, 0.1, -0.05)
    d = 0.0005
    got = c._rate_limit(target, 0.02, d)
    th, ref = 0.02, []
    for tg in target:
        th = th + min(max(tg - th, -d), d)
        ref.append(th)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert np.max(np.abs(np.diff(got))) <= d * (1 + 1e-12)


def test_input_saturation_bounds_the_onset() -> None:
    u = np.concatenate([np.zeros(10), np.full(100, 8.0)])
    for soft in (True, False):
        p = c.ClassicalParams(input_limit_mps2=3.0, soft_limit=soft)
        cues, _ = c.run(u, p)
        assert np.max(np.abs(cues[:, 2])) <= p.K * 3.0 + 1e-9
        cues_step, _ = _steps(p, u)
        np.testing.assert_allclose(cues_step, cues, rtol=0, atol=TOL)
    p = c.ClassicalParams(input_limit_mps2=3.0)
    first = c.run(u, p)[0][10, 2]  # the onset sample is c·u_sat, c = K·g1·g2 (the Tustin gain at the jump)
    assert first == pytest.approx(c._design(p).c * 3.0 * math.tanh(8.0 / 3.0), rel=1e-9)


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="zeta"):
        c.ClassicalParams(zeta=0.0)
    with pytest.raises(ValueError, match="dt"):
        c.ClassicalParams(dt=-1.0)
    with pytest.raises(ValueError, match="K"):
        c.ClassicalParams(K=math.nan)
