"""Adaptive washout (paper eq. 33–36): limits, stop-and-continue, sensitivities, bounds, closeness to fixed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import signal

from services.common.physics import G
from services.cueing import adaptive as ad
from services.cueing.base import MotionLimits, load_conditions

CONDS = load_conditions()
LIMITS = [MotionLimits(), CONDS["L-Off"].limits, CONDS["S-Off"].limits]
trace = st.lists(st.floats(-G, G, allow_nan=False), min_size=1, max_size=250)


def _fixed(p: ad.AdaptiveParams) -> ad.AdaptiveParams:
    """Eq. (33) with K0, ζ0, ωn0 frozen (no adaptation)."""
    return dataclasses.replace(p, gamma_K=0.0, gamma_zeta=0.0, gamma_omega_n=0.0)


def _pulse(dt: float = 0.01, amp: float = -3.0, dur: float = 3.0, total: float = 15.0) -> NDArray[np.float64]:
    n = round(total / dt)
    return np.where(np.arange(n) < round(dur / dt), amp, 0.0)


@settings(max_examples=60, deadline=None)
@given(u=trace, which=st.integers(0, 2), tilt=st.booleans(), dt=st.sampled_from([0.01, 0.001]),
       steps=st.booleans())
def test_limits_hold_on_any_trace(u: list[float], which: int, tilt: bool, dt: float, steps: bool) -> None:
    lim = LIMITS[which]
    p = ad.AdaptiveParams(dt=dt, tilt=tilt, limits=lim)
    ax = np.array(u)
    if steps:  # hold each value for 50 samples: steps and plateaus, not only noise
        ax = np.repeat(ax[:20], 50)
    out, s = ad.run(ax, p)
    tol = 1e-9
    assert np.isfinite(out).all()
    assert np.abs(out[:, 0]).max() <= lim.position_m + tol
    assert np.abs(out[:, 1]).max() <= lim.velocity_mps + tol
    assert np.abs(out[:, 2]).max() <= lim.acceleration_mps2 + tol
    assert np.abs(out[:, 3]).max() <= lim.tilt_rad + tol
    assert np.abs(out[:, 4]).max() <= lim.tilt_rate_radps + tol
    if not tilt:
        assert not out[:, 3:].any()
    a_b = 0.9 * lim.acceleration_mps2
    assert (out[:, 1] ** 2 <= 2 * a_b * (lim.position_m - np.sign(out[:, 1]) * out[:, 0]) + 1e-6).all()
    assert s.nonfinite == 0


@settings(max_examples=50, deadline=None)
@given(u=trace, cut=st.integers(0, 250), tilt=st.booleans(), which=st.integers(0, 2))
def test_run_equals_halves_equals_step_loop(u: list[float], cut: int, tilt: bool, which: int) -> None:
    p = ad.AdaptiveParams(tilt=tilt, limits=LIMITS[which], gamma_K=1.0, gamma_zeta=1.0, gamma_omega_n=1.0)
    ax = np.array(u)
    cut = min(cut, ax.size)
    whole, s_whole = ad.run(ax, p)
    first, s1 = ad.run(ax[:cut], p)
    second, s2 = ad.run(ax[cut:], p, s1)
    np.testing.assert_allclose(np.vstack([first, second]), whole, rtol=0, atol=1e-9)
    s = ad.initial_state(p)
    rows = []
    for v in ax:
        s, c = ad.step(s, float(v), p)
        rows.append(c)
    np.testing.assert_allclose(np.array(rows).reshape(-1, 5), whole, rtol=0, atol=1e-9)
    for a, b in ((s, s_whole), (s2, s_whole)):
        np.testing.assert_allclose([a.x, a.v, a.K, a.zeta, a.omega_n, *a.sens, a.tilt],
                                   [b.x, b.v, b.K, b.zeta, b.omega_n, *b.sens, b.tilt], rtol=0, atol=1e-12)
        assert a.env.limited == b.env.limited


def test_nonfinite_samples_are_held_and_counted() -> None:
    p = ad.AdaptiveParams(tilt=True)
    ax = np.sin(np.arange(400) * 0.02) * 3.0
    bad = ax.copy()
    bad[[0, 1, 50, 51, 52, 399]] = [np.nan, np.inf, -np.inf, np.nan, np.nan, np.inf]
    held = bad.copy()
    held[[0, 1]] = 0.0  # before any valid sample: the state's last_input (0)
    held[[50, 51, 52]] = ax[49]
    held[399] = ax[398]
    out_bad, s_bad = ad.run(bad, p)
    out_held, s_held = ad.run(held, p)
    assert np.isfinite(out_bad).all()
    np.testing.assert_array_equal(out_bad, out_held)
    assert s_bad.nonfinite == 6 and s_held.nonfinite == 0
    s = ad.initial_state(p)
    for v in bad:
        s, c = ad.step(s, float(v), p)
        assert all(math.isfinite(f) for f in c)
    assert s.nonfinite == 6
    assert s.last_input == ax[398]


@settings(max_examples=50, deadline=None)
@given(u=trace, g=st.sampled_from([0.1, 10.0, 1000.0]), dt=st.sampled_from([0.01, 0.001]))
def test_parameters_stay_within_bounds(u: list[float], g: float, dt: float) -> None:
    p = ad.AdaptiveParams(dt=dt, gamma_K=g, gamma_zeta=g, gamma_omega_n=g, K_min=0.3, K_max=0.8, zeta_min=1.05,
                          zeta_max=1.5, omega_n_min=2.0, omega_n_max=3.0)
    s = ad.initial_state(p)
    for v in np.repeat(np.array(u), 4):
        s, _ = ad.step(s, float(v), p)
        assert p.K_min <= s.K <= p.K_max
        assert p.zeta_min <= s.zeta <= p.zeta_max
        assert p.omega_n_min <= s.omega_n <= p.omega_n_max
        assert all(math.isfinite(f) for f in (s.x, s.v, *s.sens))


def test_sensitivities_are_the_derivatives_of_the_filter() -> None:
    """With adaptation frozen, σ_p and σ̇_p equal the central finite difference of x_s, ẋ_s in p0."""
    p = _fixed(ad.AdaptiveParams(limits=MotionLimits(position_m=100.0, velocity_mps=100.0,
                                                       acceleration_mps2=100.0)))
    ax = 2.0 * np.sin(np.arange(300) * 0.03) + 1.0
    _, s = ad.run(ax, p)
    eps = 1e-6
    for i, name in enumerate(("K0", "zeta0", "omega_n0")):
        v0 = getattr(p, name)
        _, sp = ad.run(ax, dataclasses.replace(p, **{name: v0 + eps}))
        _, sm = ad.run(ax, dataclasses.replace(p, **{name: v0 - eps}))
        assert s.sens[2 * i] == pytest.approx((sp.x - sm.x) / (2 * eps), rel=1e-6, abs=1e-9)
        assert s.sens[2 * i + 1] == pytest.approx((sp.v - sm.v) / (2 * eps), rel=1e-6, abs=1e-9)
    # and σ_K = x_s / K for frozen parameters (x_s is linear in K)
    assert s.sens[0] == pytest.approx(s.x / p.K0, rel=1e-9)


def test_adaptation_follows_the_gradient_and_lowers_the_cost() -> None:
    """A sustained input with a heavy displacement weight: K must fall (∂J/∂K > 0 there) and ωn rise
    (a higher ωn holds the platform nearer neutral); the accumulated cost eq. (34) is lower than fixed."""
    base = ad.AdaptiveParams(w_x=100.0, w_v=10.0, gamma_K=1.0, gamma_zeta=1.0, gamma_omega_n=1.0,
                             limits=MotionLimits(position_m=100.0, velocity_mps=100.0))
    ax = np.full(500, 2.0)
    s = ad.initial_state(base)
    costs = {}
    for label, p in (("adaptive", base), ("fixed", _fixed(base))):
        s = ad.initial_state(p)
        j = 0.0
        for v in ax:
            s, c = ad.step(s, float(v), p)
            j += 0.5 * (p.w_a * (v - c.a) ** 2 + p.w_v * c.v**2 + p.w_x * c.x**2 + p.w_K * (s.K - p.K0) ** 2
                        + p.w_zeta * (s.zeta - p.zeta0) ** 2 + p.w_omega_n * (s.omega_n - p.omega_n0) ** 2)
        costs[label] = j
        if label == "adaptive":
            assert s.K < p.K0 - 0.05
            assert s.omega_n > p.omega_n0 + 0.05
    assert costs["adaptive"] < 0.9 * costs["fixed"]


def test_square_pulse_adaptive_close_to_fixed_filter() -> None:
    """Paper §IV.A / Fig. 14, 18, 21: without tilt, classical and adaptive perform close. On the −3 m/s²,
    3 s braking pulse the adaptive cue stays within 0.15 m/s² RMS of fixed eq. (33) with K0, ζ0, ωn0, its
    specific-force error is within 2 %, it uses no more travel, both stay inside ±0.6 m without touching
    the envelope, and both wash out."""
    p = ad.AdaptiveParams()
    ax = _pulse()
    out_a, s_a = ad.run(ax, p)
    out_f, s_f = ad.run(ax, _fixed(p))
    assert np.sqrt(np.mean((out_a[:, 2] - out_f[:, 2]) ** 2)) < 0.15
    err_a = np.sqrt(np.mean((ax - out_a[:, 2]) ** 2))
    err_f = np.sqrt(np.mean((ax - out_f[:, 2]) ** 2))
    assert err_a == pytest.approx(err_f, rel=0.02)
    assert np.abs(out_a[:, 0]).max() <= np.abs(out_f[:, 0]).max()
    assert np.abs(out_a[:, 0]).max() < 0.3  # inside L-Off's ±0.30 m too
    assert s_a.env.limited == 0 and s_f.env.limited == 0
    assert abs(out_a[-1, 0]) < 1e-3 and abs(out_f[-1, 0]) < 1e-3
    # onset: the first sample cues ≈ K0·u in both (the filter starts at K0)
    assert out_a[0, 2] == pytest.approx(out_f[0, 2], rel=1e-9)
    assert out_f[0, 2] == pytest.approx(p.K0 * ax[0], rel=0.05)


def _frozen_matrix(zeta: float, w: float, dt: float) -> NDArray[np.float64]:
    """The discrete filter's (x, v) → (x', v') map with frozen parameters (input 0)."""
    p = _fixed(ad.AdaptiveParams(dt=dt, zeta0=zeta, omega_n0=w, zeta_min=min(zeta, 1.0), zeta_max=max(zeta, 3.0),
                                 omega_n_min=min(w, 1.0), omega_n_max=max(w, 6.0)))
    c = ad._consts(p)
    cols = []
    for x0, v0 in ((1.0, 0.0), (0.0, 1.0)):
        st0 = (x0, v0, p.K0, zeta, w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        _, st1 = ad._kernel([0.0], st0, c)
        cols.append(st1[:2])
    return np.array(cols).T


@pytest.mark.parametrize("dt", [0.01, 0.001])
def test_integrator_is_stable_and_accurate(dt: float) -> None:
    # A-stable: spectral radius < 1 at 100 Hz and 1 kHz for every (ζ, ωn) in and beyond the bounds,
    # up to ωn·dt = 100
    for zeta in (0.05, 1.0, 1.1, 3.0):
        for w in (0.1, 1.0, 2.5, 6.0, 60.0, 100.0 / dt):
            rho = max(abs(np.linalg.eigvals(_frozen_matrix(zeta, w, dt))))
            assert rho < 1.0
    # accurate: frozen filter vs the continuous eq. (33) (scipy.signal.lsim, ZOH input) within 0.2 % at 100 Hz
    p = _fixed(ad.AdaptiveParams(dt=dt, limits=MotionLimits(position_m=100.0, velocity_mps=100.0)))
    n = round(10.0 / dt)
    ax = _pulse(dt, amp=2.0, dur=2.0, total=10.0)
    out, _ = ad.run(ax, p)
    t = np.arange(n) * dt
    sys = signal.lti([p.K0], [1.0, 2 * p.zeta0 * p.omega_n0, p.omega_n0**2])
    _, x, _ = signal.lsim(sys, ax, t, interp=False)
    # the core's sample k is the state at the END of sample k, i.e. x(t_{k+1})
    err = np.abs(out[:-1, 0] - x[1:]).max() / np.abs(x).max()
    assert err < (2e-3 if dt == 0.01 else 2e-5)


def test_tilt_channel_builds_a_sustained_cue_below_the_rate_threshold() -> None:
    p = ad.AdaptiveParams(tilt=True)
    out, _ = ad.run(np.full(2000, 1.0), p)
    assert np.abs(out[:, 4]).max() <= p.tilt_rate_max + 1e-12
    final_force = out[-1, 2] + G * math.sin(out[-1, 3])
    assert final_force == pytest.approx(p.K_tilt * 1.0, rel=0.02)  # the tilt carries the sustained part


def test_params_validation() -> None:
    with pytest.raises(ValueError):
        ad.AdaptiveParams(zeta_min=0.0)
    with pytest.raises(ValueError):
        ad.AdaptiveParams(K0=1.5)
    with pytest.raises(ValueError):
        ad.AdaptiveParams(dt=0.0)
