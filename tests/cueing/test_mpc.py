"""MPC washout: limits on any input, stop-and-continue, the QP's own constraints, fallback, preview vs causal."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from services.common.physics import G
from services.cueing import classical, mpc
from services.cueing.base import RAIL_OFF, EnvelopeState, MotionLimits, load_conditions, specific_force
from services.cueing.lti import FloatArray
from services.cueing.maneuvers import platoon
from services.cueing.vestibular import OtolithParams, Vestibular
from services.seat import cueing as seat_cueing

_CONDS = load_conditions()
LIMITS = [MotionLimits(), _CONDS["L-Off"].limits, _CONDS["S-Off"].limits]
DT = 0.01
TOL = 1e-9
# deterministic runs: no wall-clock budget (a timeout would make a sample depend on the machine's load)
EXACT = mpc.MpcParams(max_solve_s=math.inf)
SEAT = seat_cueing.params_for("back", "S-On", DT)  # the seat back of the paper's best condition


def _within(cues: FloatArray, lim: MotionLimits, tol: float = TOL) -> None:
    assert np.isfinite(cues).all()
    assert np.abs(cues[:, 0]).max() <= lim.position_m + tol
    assert np.abs(cues[:, 1]).max() <= lim.velocity_mps + tol
    assert np.abs(cues[:, 2]).max() <= lim.acceleration_mps2 + tol
    assert np.abs(cues[:, 3]).max() <= lim.tilt_rad + tol
    assert np.abs(cues[:, 4]).max() <= lim.tilt_rate_radps + tol


def _deterministic(s: mpc.MpcState) -> mpc.MpcState:
    """The state without its wall-clock fields (solve times are measured, never compared)."""
    return s._replace(last_solve_s=0.0, max_solve_s=0.0)


def _perceived_rms(ax: FloatArray, cues: FloatArray) -> float:
    ves = Vestibular.at(DT)
    pv, _ = ves.perceive_force(ax)
    ps, _ = ves.perceive_force(specific_force(cues[:, 2], cues[:, 3]))
    return float(np.sqrt(np.mean((pv - ps) ** 2)))


# traces: steps (piecewise constant levels up to ±1 g) plus a random ripple
segments = st.lists(st.tuples(st.integers(5, 120), st.floats(-G, G)), min_size=1, max_size=6)


@settings(max_examples=24, deadline=None)
@given(seg=segments, ripple=st.floats(0.0, 3.0), seed=st.integers(0, 2**16), which=st.integers(0, 2),
       tilt=st.booleans())
def test_keeps_every_limit_on_random_traces(seg: list[tuple[int, float]], ripple: float, seed: int, which: int,
                                            tilt: bool) -> None:
    lim = LIMITS[which]
    ax = np.concatenate([np.full(n, lvl) for n, lvl in seg])[:300]
    ax = np.clip(ax + ripple * np.random.default_rng(seed).standard_normal(ax.size), -G, G)
    p = mpc.MpcParams(limits=lim, tilt=tilt)
    cues, s = mpc.run(ax, p)
    _within(cues, lim)
    # stopping-distance bound of the envelope: it can always brake before the end of travel
    a_b = 0.9 * lim.acceleration_mps2
    x, v = cues[:, 0], cues[:, 1]
    assert (v * v <= 2 * a_b * (lim.position_m - np.sign(v) * x) + 1e-6).all()
    if not tilt:
        assert not cues[:, 3:].any()
    assert s.solves + s.fallbacks == ax.size and s.nonfinite == 0


def test_rail_off_does_not_move() -> None:
    p = mpc.MpcParams(limits=RAIL_OFF, tilt=True)
    cues, _ = mpc.run(np.full(100, 3.0), p)
    assert not cues.any()


def test_non_finite_samples_are_held_and_counted() -> None:
    rng = np.random.default_rng(3)
    ax = rng.uniform(-4, 4, 200)
    bad = ax.copy()
    bad[[0, 17, 18, 90, 199]] = [math.nan, math.inf, -math.inf, math.nan, math.nan]
    held = bad.copy()
    held[0] = 0.0  # before any valid sample: the initial last input (0)
    held[17] = held[18] = ax[16]
    held[90] = ax[89]
    held[199] = ax[198]
    c_bad, s_bad = mpc.run(bad, EXACT)
    c_held, s_held = mpc.run(held, EXACT)
    assert s_bad.nonfinite == 5 and s_held.nonfinite == 0
    np.testing.assert_allclose(c_bad, c_held, rtol=0, atol=TOL)
    assert np.isfinite(c_bad).all()


@pytest.mark.parametrize(("tilt", "seat"), [(False, False), (True, False), (True, True)])
def test_run_equals_two_halves_equals_step_loop(tilt: bool, seat: bool) -> None:
    p = dataclasses.replace(EXACT, tilt=tilt, seat=SEAT if seat else None)
    t = np.arange(0, 3, DT)
    ax = 3.0 * np.sin(2 * np.pi * 0.4 * t) + np.where(t > 1.5, -4.0, 0.0)
    c_all, s_all = mpc.run(ax, p)
    k = 137
    c1, s1 = mpc.run(ax[:k], p)
    c2, s2 = mpc.run(ax[k:], p, s1)
    np.testing.assert_allclose(np.vstack([c1, c2]), c_all, rtol=0, atol=TOL)
    s = mpc.initial_state(p)
    rows = []
    for a in ax:
        s, c = mpc.step(s, float(a), p)
        rows.append(c)
    np.testing.assert_allclose(np.array(rows), c_all, rtol=0, atol=TOL)
    assert _deterministic(s) == _deterministic(s2) == _deterministic(s_all)
    assert s_all.solves + s_all.fallbacks == ax.size and s_all.fallbacks <= 3
    # equal states give equal results whatever the cached solver did in between (ρ and warm start restored)
    c_again, _ = mpc.run(ax[k:], p, s1)
    np.testing.assert_allclose(c_again, c2, rtol=0, atol=TOL)


def test_preview_step_equals_preview_run() -> None:
    t = np.arange(0, 2, DT)
    ax = np.where((t > 0.5) & (t < 1.2), 3.0, 0.0)
    c_run, s_run = mpc.run(ax, EXACT, preview=True)
    s = mpc.initial_state(EXACT)
    rows = []
    for k, a in enumerate(ax):
        s, c = mpc.step(s, float(a), EXACT, preview=ax[k + 1:])
        rows.append(c)
    np.testing.assert_allclose(np.array(rows), c_run, rtol=0, atol=TOL)
    assert _deterministic(s) == _deterministic(s_run)


@pytest.mark.parametrize("which", [0, 1, 2])
@pytest.mark.parametrize("tilt", [False, True])
def test_the_qp_solution_itself_respects_the_limits(which: int, tilt: bool) -> None:
    """Predicted trajectories of the solves along a 1 g step that drives the platform to its limits."""
    lim = LIMITS[which]
    p = mpc.MpcParams(limits=lim, tilt=tilt, max_solve_s=math.inf)
    tb = lim.velocity_mps / lim.acceleration_mps2
    a_b = 0.9 * lim.acceleration_mps2
    s = mpc.initial_state(p)
    checked = 0
    closest = 0.0
    for k in range(150):
        if k % 5 == 0:
            pr = mpc.predict(s, G, p)
            if pr is not None:
                checked += 1
                # OSQP's guarantee: no constraint row is violated by more than the primal residual
                tol = pr.prim_res + 1e-9
                assert pr.prim_res < 0.02
                assert np.abs(pr.x).max() <= lim.position_m + tol
                assert np.abs(pr.v).max() <= lim.velocity_mps + tol
                assert np.abs(pr.a).max() <= lim.acceleration_mps2 + tol
                assert np.abs(pr.tilt).max() <= lim.tilt_rad + tol
                assert np.abs(pr.tilt_rate).max() <= lim.tilt_rate_radps + tol
                stop = np.abs(pr.x + tb * pr.v)
                assert stop.max() <= lim.position_m + tol  # the linear stopping constraint
                # …which implies the envelope's quadratic one, v² ≤ 2 a_b (x_max − x) toward the end it moves to
                assert (pr.v**2 <= 2 * a_b * (lim.position_m + 2 * tol - np.sign(pr.v) * pr.x)).all()
                assert not pr.relaxed  # from inside the invariant set the limits themselves are the bounds
                # the prediction is the double integrator (constant acceleration over each interval)
                np.testing.assert_allclose(pr.x[1:], pr.x[:-1] + pr.v[:-1] * pr.h + 0.5 * pr.a * pr.h**2,
                                           atol=tol)
                np.testing.assert_allclose(pr.v[1:], pr.v[:-1] + pr.a * pr.h, atol=tol)
                closest = max(closest, float(stop.max() - tol) / lim.position_m)
        s, _ = mpc.step(s, G, p)
    assert checked >= 25
    assert closest > 0.98  # the stopping constraint was active in some prediction
    assert pr is not None and pr.t[-1] == pytest.approx(1.51) and pr.h[0] == DT  # 1.5 s horizon, first h = dt


def test_outside_the_constraint_set_the_bounds_widen_to_a_braking_backup() -> None:
    """After the envelope/fallback left the platform fast near the end (inside the envelope's set only)."""
    lim = MotionLimits()
    x0, v0 = lim.position_m - 0.1, 1.0  # v² = 1 ≤ 2·0.9·a_max·0.1 = 1.16, but x + T_b v = x + 0.31 > x_max
    sv = mpc._solver(EXACT)
    lo, hi = sv.l0.copy(), sv.u0.copy()
    assert sv.widen(np.array([x0, v0, 0.0, 0.0]), lo, hi)
    assert hi.max() > lim.position_m and (hi >= sv.u0).all() and (lo <= sv.l0).all()
    assert not sv.widen(np.array([0.1, 0.5, 0.0, 0.0]), sv.l0.copy(), sv.u0.copy())
    s = mpc.initial_state(EXACT)._replace(env=EnvelopeState(x0, v0, 0.0))
    cues, s = mpc.run(np.zeros(200), EXACT, s)
    _within(cues, lim)
    assert cues[:, 1].min() < 0  # it stopped and came back


def test_stopping_constraint_is_an_inner_approximation() -> None:
    """|x + T_b v| ≤ x_max with T_b = v_max/a_max ⇒ v² ≤ 2 a_b (x_max − x), a_b = 0.9 a_max (envelope)."""
    for lim in LIMITS:
        tb = mpc._tb(lim)
        v = np.linspace(0, lim.velocity_mps, 201)
        x = lim.position_m - tb * v  # on the linear boundary
        assert (v**2 <= 2 * 0.9 * lim.acceleration_mps2 * (lim.position_m - x) + 1e-12).all()


def test_perceived_error_model_is_the_otolith() -> None:
    """The MPC's ZOH state space of K(τa s+1)/((τL s+1)(τS s+1)) (Telban & Cardullo 2005) against lsim."""
    p = EXACT
    sv = mpc._solver(p)
    s = mpc.initial_state(p)
    n = 500
    ze = s.ze
    from services.cueing.base import Cue

    for _ in range(n):  # platform at rest, the vehicle at a constant 1 m/s²: the error is the vehicle's percept
        ze = mpc._advance(s._replace(ze=ze), sv, Cue(0.0, 0.0, 0.0), 1.0)
    t = np.arange(n + 1) * DT
    _, y, _ = signal.lsim(OtolithParams().tf(), np.ones(n + 1), t)
    assert float(sv.co @ np.array(ze)) == pytest.approx(float(y[-1]), abs=1e-9)
    # static gain K = 0.4 of the continuous model
    num, den = OtolithParams().tf()
    assert num[-1] / den[-1] == pytest.approx(0.4)


def test_forced_fallback_is_the_classical_washout_and_counted() -> None:
    """max_iter = 1: OSQP never reports 'solved', every sample falls back (deterministically)."""
    t = np.arange(0, 3, DT)
    ax = np.where((t > 0.5) & (t < 2.0), 4.0, -1.0)
    for tilt in (False, True):
        p = mpc.MpcParams(tilt=tilt, max_iter=1, limits=LIMITS[1])
        cues, s = mpc.run(ax, p)
        assert s.fallbacks == ax.size and s.solves == 0
        _within(cues, p.limits)
        ref, _ = classical.run(ax, classical.params_for(p.limits, DT, tilt))
        np.testing.assert_allclose(cues, ref, rtol=0, atol=1e-9)  # the same envelope follows it exactly
    # an impossible time budget: every solve is over it
    p = mpc.MpcParams(max_solve_s=0.0)
    cues, s = mpc.run(ax[:50], p)
    assert s.fallbacks == 50 and s.solves == 0
    _within(cues, p.limits)
    stats = mpc.solve_stats(s)
    assert stats["fallbacks"] == 50 and stats["max_solve_s"] >= stats["last_solve_s"] > 0


def test_patched_solver_status_falls_back_for_that_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    p = EXACT
    sv = mpc._solver(p)
    real = sv.solve
    calls = {"n": 0}

    def flaky(*args: object, **kw: object) -> tuple[str, FloatArray | None, FloatArray | None, float, float, bool]:
        calls["n"] += 1
        out = real(*args, **kw)  # type: ignore[arg-type]
        return ("primal infeasible", *out[1:]) if calls["n"] % 7 == 0 else out

    monkeypatch.setattr(sv, "solve", flaky)
    ax = np.full(70, 3.0)
    cues, s = mpc.run(ax, p)
    assert s.fallbacks == 10 and s.solves == 60
    _within(cues, p.limits)


def _onset(a: FloatArray, thr: float) -> int:
    idx = np.flatnonzero(a < -thr)
    return int(idx[0]) if idx.size else a.size


def test_preview_cues_a_known_braking_onset_earlier() -> None:
    t = np.arange(0, 4, DT)
    k0 = 200  # braking starts at t = 2 s
    ax = np.where((t >= 2.0) & (t < 3.0), -3.0, 0.0)
    c_causal, _ = mpc.run(ax, EXACT)
    c_prev, _ = mpc.run(ax, EXACT, preview=True)
    thr = 0.05  # [m/s²] well below the 0.17 m/s² perception threshold (Reid & Nahon 1985)
    assert _onset(c_causal[:, 2], thr) >= k0  # causal: it cannot know before
    assert _onset(c_prev[:, 2], thr) < k0  # preview: the simulator decelerates before the vehicle does


@pytest.mark.parametrize("tilt", [False, True])
def test_preview_has_lower_perceived_error_on_a_square_pulse(tilt: bool) -> None:
    """The paper's square pulse (Figs. 10–15): 2 m/s² for 3 s."""
    t = np.arange(0, 8, DT)
    ax = np.where((t >= 1.0) & (t < 4.0), 2.0, 0.0)
    p = dataclasses.replace(EXACT, tilt=tilt)
    c_causal, _ = mpc.run(ax, p)
    c_prev, _ = mpc.run(ax, p, preview=True)
    e_causal, e_prev = _perceived_rms(ax, c_causal), _perceived_rms(ax, c_prev)
    assert e_prev < 0.95 * e_causal
    # and the causal MPC is not worse than the classical washout it falls back to
    ref, _ = classical.run(ax, classical.params_for(p.limits, DT, tilt))
    assert e_causal < _perceived_rms(ax, ref)


def test_with_the_seat_in_its_model_the_seat_renders_the_plan() -> None:
    """Issue 14: the seat adds its bust restitution to the tilt it receives; MPC plans the seat's whole motion
    within the seat's angle, rate and angular acceleration and sends it less the bust's share (the same washout on
    the same ax), so the seat's angle is the plan — on the platoon trace, whose braking reverses the tilt. Without
    the acceleration bound the QP reversed the rate within two samples and the seat lagged by up to 0.9°."""
    ax = platoon(DT)[1]
    p = dataclasses.replace(EXACT, tilt=True, limits=_CONDS["S-On"].limits, seat=SEAT)
    cues, s = mpc.run(ax, p)
    assert s.fallbacks == 0
    seat, _ = seat_cueing.run(ax, SEAT, a_platform=cues[:, 2], tilt=cues[:, 3:5])
    b, _ = classical.run(ax, seat_cueing.washout_params(SEAT))
    c = seat_cueing.gain(SEAT)
    assert np.abs(c * b[:, 0]).max() > math.radians(1.0)  # the bust's share is not negligible
    plan, plan_rate = cues[:, 3] + c * b[:, 0], cues[:, 4] + c * b[:, 1]
    assert np.abs(plan).max() <= SEAT.angle_max + TOL
    assert np.abs(plan_rate).max() <= SEAT.rate_max + TOL
    assert np.abs(np.diff(plan_rate)).max() <= SEAT.accel_max * DT * (1 + 1e-9)
    # the seat follows: within the half-sample lag of its stage 5 on the tilt it receives (½·|tilt rate|·dt, the
    # tilt rate being the plan's less the bust's: ≈ 0.016° here)
    assert np.abs(seat[:, 0] - plan).max() <= 0.5 * np.abs(cues[:, 4]).max() * DT * (1 + 1e-9)
    # and its rate, to the seat envelope's correction of that half-sample offset
    assert np.abs(seat[:, 1] - plan_rate).max() <= math.radians(0.01)
