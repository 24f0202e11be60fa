"""Optimal washout (Sivan 1982 / Telban & Cardullo 2005, paper eq. 31–32): Riccati solution, stability of W,
washout, limits on any input, stop-and-continue, and the paper's comparison with the classical filter."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.physics import G
from services.cueing import optimal as opt
from services.cueing.base import MotionLimits, load_conditions
from services.cueing.vestibular import Vestibular

DT = 0.01
CONDS = load_conditions()
LIMITS = {"default": MotionLimits(), "L-Off": CONDS["L-Off"].limits, "S-Off": CONDS["S-Off"].limits}


def _params(which: str, tilt: bool) -> opt.OptimalParams:
    return opt.params_for(LIMITS[which], DT, tilt)


def _pulse(amp: float, length: float, duration: float = 30.0, start: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration, DT)
    return t, np.where((t >= start) & (t < start + length), amp, 0.0)


# --- the Riccati solution and W ---------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["default", "L-Off", "S-Off"])
@pytest.mark.parametrize("tilt", [False, True])
def test_riccati_solution_satisfies_the_equation_and_is_psd(which: str, tilt: bool) -> None:
    d = opt.design(_params(which, tilt))
    assert opt.riccati_residual(d) < 1e-8
    np.testing.assert_allclose(d.P, d.P.T, atol=1e-12 * np.abs(d.P).max())
    eig = np.linalg.eigvalsh(d.P)
    assert eig.min() >= -1e-9 * eig.max()
    # K is R⁻¹(BᵀP + Nᵀ) and makes the augmented closed loop stable (all of A − BK, not only W)
    np.testing.assert_allclose(d.K, np.linalg.solve(d.R, d.B.T @ d.P + d.N.T), rtol=1e-12, atol=1e-12)
    assert np.linalg.eigvals(d.A - d.B @ d.K).real.max() < 0


def test_residual_detects_a_wrong_solution() -> None:
    d = opt.design(opt.OptimalParams())
    assert opt.riccati_residual(replace(d, P=d.P * 1.01)) > 1e-4


@pytest.mark.parametrize("tilt", [False, True])
def test_w_is_stable_continuous_and_discrete(tilt: bool) -> None:
    d = opt.design(opt.OptimalParams(tilt=tilt))
    assert d.w_poles.real.max() < 0
    assert np.abs(d.wd_poles).max() < 1.0
    for num, den in d.w_tf:  # the transfer-function form has the same (stable) poles
        assert np.roots(den).real.max() < 0
        assert len(num) == len(den)
    # the a output is high-pass of order m (2 zeros, 3 with the ∫x state) at s = 0: no DC acceleration
    num_a, _ = d.w_tf[0]
    assert abs(num_a[-1]) < 1e-9 * np.abs(num_a).max()


@pytest.mark.parametrize("tilt", [False, True])
def test_realisation_equals_the_discrete_state_space(tilt: bool) -> None:
    """The SOS/FIR realisation (step 8) reproduces W(z) of step 7: a, θ̇ and the filter's own x, v."""
    p = opt.OptimalParams(tilt=tilt)
    d = opt.design(p)
    ad, bd, cd, dd = d.wd_ss
    rng = np.random.default_rng(3)
    u = rng.normal(0.0, 2.0, 2000)
    z = np.zeros(ad.shape[0])
    ix, iv = d.state_names.index("x"), d.state_names.index("v")
    rows = []
    for uk in u:
        us = cd @ z + dd[:, 0] * uk
        z = ad @ z + bd[:, 0] * uk
        rows.append((*us, z[ix], z[iv]))
    ss = np.asarray(rows)
    ref, _ = opt._reference(u, p, opt.initial_state(p))
    scale = np.abs(ss[:, 0]).max()
    np.testing.assert_allclose(ref[:, 2], ss[:, 0], atol=1e-9 * scale)
    np.testing.assert_allclose(ref[:, 0], ss[:, -2], atol=1e-9)  # x of the model at the end of the sample
    np.testing.assert_allclose(ref[:, 1], ss[:, -1], atol=1e-9)
    if tilt:
        np.testing.assert_allclose(ref[:, 4], ss[:, 1], atol=1e-9)


# --- behaviour ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("tilt", [False, True])
def test_design_brake_stays_inside_the_rail(tilt: bool) -> None:
    """The defaults' sizing: a firm brake (−3 m/s², 3 s) keeps the *reference* within 90 % of ±0.6 m."""
    p = opt.OptimalParams(tilt=tilt)
    _, u = _pulse(-3.0, 3.0, duration=40.0)
    ref, _ = opt._reference(u, p, opt.initial_state(p))
    assert np.abs(ref[:, 0]).max() <= 0.9 * 0.6
    cues, s = opt.run(u, p)
    assert s.env.limited == 0 or tilt  # without tilt the envelope never has to act
    # the brake is cued the right way round (forward platform deceleration → negative a first)
    assert cues[0 + int(1.0 / DT), 2] < 0


@pytest.mark.parametrize("tilt", [False, True])
def test_onset_has_the_sign_of_the_input_and_q_force_is_why(tilt: bool) -> None:
    """Step 4 of the docstring: without the raw force weight the optimum jerks the wrong way at an onset."""
    _, u = _pulse(2.0, 4.0)
    k = int(1.0 / DT)
    p = opt.OptimalParams(tilt=tilt)
    ref, _ = opt._reference(u, p, opt.initial_state(p))
    # +2 m/s² cued forward from the first sample and for the first half second (measured: a = 0.14 m/s²
    # without tilt, where the restrictive position cost leaves little travel; 0.32 m/s² with tilt)
    assert ref[k, 2] > 0.05 * 2.0 and ref[k:k + 50, 2].min() > 0
    bad = replace(p, q_force=0.0)
    ref0, _ = opt._reference(u, bad, opt.initial_state(bad))
    assert ref0[k, 2] < -1.0  # a wrong-way spike (−22 m/s² here): what q_force removes


@pytest.mark.parametrize("tilt", [False, True])
def test_platform_returns_to_neutral_after_a_sustained_input(tilt: bool) -> None:
    """The ∫x state gives a washout: after 1 m/s² held for 40 s, x comes back to 0; without it, an offset."""
    t = np.arange(0.0, 120.0, DT)
    u = np.where(t >= 1.0, 1.0, 0.0)
    p = opt.OptimalParams(tilt=tilt)
    ref, _ = opt._reference(u, p, opt.initial_state(p))
    peak = np.abs(ref[:, 0]).max()
    assert abs(ref[-1, 0]) < 0.01 * peak and abs(ref[-1, 1]) < 1e-4
    no_int = replace(p, r_int_position=0.0)
    ref0, _ = opt._reference(u, no_int, opt.initial_state(no_int))
    assert abs(ref0[-1, 0]) > 0.05 * np.abs(ref0[:, 0]).max()  # W(s) of eq. (32) alone: a standing offset
    assert abs(ref0[-1, 1]) < 1e-4  # ... but at rest
    if tilt:  # the sustained part goes to tilt (g·θ ≈ the otolith's share of 1 m/s²)
        assert 0.01 < ref[-1, 3] < math.radians(10.0)


# --- invariants (the shared brief) ------------------------------------------------------------------------

traces = st.lists(st.floats(-G, G, allow_nan=False, allow_infinity=False), min_size=1, max_size=250)


@settings(max_examples=60, deadline=None)
@given(seq=traces, which=st.sampled_from(["default", "L-Off", "S-Off"]), tilt=st.booleans(),
       hold=st.integers(1, 40))
def test_limits_hold_on_any_input(seq: list[float], which: str, tilt: bool, hold: int) -> None:
    """Random traces up to ±1 g (each value held ``hold`` samples: steps as well as noise)."""
    p = _params(which, tilt)
    lim = p.limits
    u = np.repeat(np.asarray(seq), hold)
    cues, s = opt.run(u, p)
    tol = 1e-9
    assert np.all(np.isfinite(cues))
    assert np.abs(cues[:, 0]).max() <= lim.position_m + tol
    assert np.abs(cues[:, 1]).max() <= lim.velocity_mps + tol
    assert np.abs(cues[:, 2]).max() <= lim.acceleration_mps2 + tol
    assert np.abs(cues[:, 3]).max() <= lim.tilt_rad + tol
    assert np.abs(cues[:, 4]).max() <= lim.tilt_rate_radps + tol
    if not tilt:
        assert not cues[:, 3:].any()
    assert s.nonfinite == 0


@settings(max_examples=40, deadline=None)
@given(seq=st.lists(st.one_of(st.floats(-G, G), st.sampled_from([math.nan, math.inf, -math.inf])),
                    min_size=1, max_size=200),
       tilt=st.booleans())
def test_nonfinite_samples_are_held_and_counted(seq: list[float], tilt: bool) -> None:
    p = opt.OptimalParams(tilt=tilt)
    u = np.asarray(seq)
    bad = ~np.isfinite(u)
    clean = u.copy()
    last = 0.0
    for i, v in enumerate(u):
        if bad[i]:
            clean[i] = last
        else:
            last = v
    cues, s = opt.run(u, p)
    ref, s_ref = opt.run(clean, p)
    assert s.nonfinite == int(bad.sum()) and s_ref.nonfinite == 0
    assert np.all(np.isfinite(cues))
    np.testing.assert_array_equal(cues, ref)
    st_ = opt.initial_state(p)
    for v in u:
        st_, c = opt.step(st_, float(v), p)
        assert all(math.isfinite(x) for x in c)
    assert st_.nonfinite == int(bad.sum())


@pytest.mark.parametrize("which", ["default", "S-Off"])
@pytest.mark.parametrize("tilt", [False, True])
@pytest.mark.parametrize("amp", [1.0, 8.0])
def test_run_equals_halves_equals_step_loop(which: str, tilt: bool, amp: float) -> None:
    """amp 1: mostly inside the limits (fast path); amp 8 ≈ 0.8 g: the envelope saturates (step path)."""
    p = _params(which, tilt)
    rng = np.random.default_rng(7)
    n = 1500
    u = amp * np.repeat(rng.uniform(-1, 1, n // 50), 50) + 0.2 * rng.normal(size=n)
    u[[100, 733]] = [math.nan, math.inf]
    whole, s_whole = opt.run(u, p)
    h1, s1 = opt.run(u[:611], p)
    h2, s2 = opt.run(u[611:], p, s1)
    np.testing.assert_allclose(np.vstack([h1, h2]), whole, rtol=0, atol=1e-9)
    s = opt.initial_state(p)
    rows = []
    for v in u:
        s, c = opt.step(s, float(v), p)
        rows.append(c)
    np.testing.assert_allclose(np.asarray(rows), whole, rtol=0, atol=1e-9)
    for a, b in ((s2, s_whole), (s, s_whole)):
        np.testing.assert_allclose(a.za, b.za, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(a.qa, b.qa, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(a.env[:3], b.env[:3], atol=1e-9)
        assert a.nonfinite == b.nonfinite == 2 and a.env.limited == b.env.limited and a.last_input == b.last_input
    # a step loop continued after a run equals the run (the state is the same representation)
    s_mid = s1
    rows = []
    for v in u[611:]:
        s_mid, c = opt.step(s_mid, float(v), p)
        rows.append(c)
    np.testing.assert_allclose(np.asarray(rows), h2, rtol=0, atol=1e-9)


# --- the cost of eq. (32) ---------------------------------------------------------------------------------


def test_cost_counts_what_it_says() -> None:
    p = opt.OptimalParams(tilt=True)
    n = 500
    assert opt.cost(np.zeros(n), np.zeros((n, 5)), p) == 0.0
    # a motionless platform under a constant vehicle force: only the two force errors
    u = np.full(n, 1.0)
    ves = Vestibular.at(DT)
    pv, _ = ves.perceive_force(u)
    expect = DT * np.sum(p.q_perceived_force * pv**2 + p.q_force * 1.0)
    assert opt.cost(u, np.zeros((n, 5)), p) == pytest.approx(expect, rel=1e-12)
    # a platform held at x = 0.1 m with the vehicle at rest: the position terms (∫x grows linearly)
    cues = np.zeros((n, 5))
    cues[:, 0] = 0.1
    ix = np.cumsum(cues[:, 0]) * DT
    expect = DT * np.sum(p.r_position * 0.01 + p.r_int_position * ix**2)
    assert opt.cost(np.zeros(n), cues, p) == pytest.approx(expect, rel=1e-12)
    with pytest.raises(ValueError, match="shape"):
        opt.cost(np.zeros(n), np.zeros((n, 4)), p)


# --- the paper's comparison with the classical filter (Figs. 10–12) --------------------------------------


def _onset_error(u: np.ndarray, cues: np.ndarray, t: np.ndarray) -> float:
    """RMS perceived specific-force error (otolith of vehicle − otolith of simulator) in the first second."""
    ves = Vestibular.at(DT)
    f_sim = cues[:, 2] + G * np.sin(cues[:, 3])
    pv, _ = ves.perceive_force(u)
    ps, _ = ves.perceive_force(f_sim)
    on = (t >= 1.0) & (t < 2.0)
    return float(np.sqrt(np.mean((pv - ps)[on] ** 2)))


@pytest.mark.parametrize("tilt", [False, True])
def test_square_pulse_against_classical(tilt: bool) -> None:
    """Paper §III.B, Figs. 10–12, square pulse 2 m/s² for 4 s, both filters at their defaults for ±0.6 m.

    Measured (100 Hz): without tilt J 909.5 vs 913.4, onset error 0.957 vs 0.963 m/s², max|x| 0.163 vs
    0.128 m; with tilt J 572 vs 641, onset error 0.820 vs 0.929 m/s², max|x| 0.235 vs 0.133 m.
    Thresholds: the optimum's J below classical's (eq. 32 is what it minimises — on its stochastic input
    model, not on this pulse, so without tilt only a strict inequality is claimed); with tilt a 5 % margin
    on J and on the onset error (half the measured 11–12 %), so a change of the vestibular model or the
    weights that erodes the advantage fails the test. Travel: the paper's "requires a larger workspace"
    (Fig. 22), at least 20 % more than classical (measured +27 % / +77 %).
    """
    classical = pytest.importorskip("services.cueing.classical")
    t, u = _pulse(2.0, 4.0)
    p = opt.OptimalParams(tilt=tilt)
    pc = classical.params_for(MotionLimits(), DT, tilt)
    c_opt, _ = opt.run(u, p)
    c_cls, _ = classical.run(u, pc)
    j_opt, j_cls = opt.cost(u, c_opt, p), opt.cost(u, c_cls, p)
    e_opt, e_cls = _onset_error(u, c_opt, t), _onset_error(u, c_cls, t)
    x_opt, x_cls = np.abs(c_opt[:, 0]).max(), np.abs(c_cls[:, 0]).max()
    margin = 0.95 if tilt else 1.0
    assert j_opt < margin * j_cls
    assert e_opt < margin * e_cls
    assert x_opt > 1.2 * x_cls
    # and both return the platform home after the pulse (the optimum more slowly: Fig. 22)
    assert abs(c_opt[-1, 0]) < 0.01 and abs(c_cls[-1, 0]) < 0.01
