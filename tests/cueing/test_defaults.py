"""Defaults that help (issue 14): what the shipped defaults of every algorithm give the driver, against the cabin
that does not move, on a real drive cycle (WLTC class 3b, UN GTR 15) and the platoon trace, through the project's
own vestibular models (services/cueing/evaluate.py) — and, where a goal is out of reach, the bound that says so.

Figures at the time of writing (100 Hz; rel = RMS perceived error / that of no motion):

* with the seat (S-On, the seat back; full, the whole seat) on WLTC: classical 0.24, adaptive 0.235, optimal 0.28,
  mpc 0.236 (S-On); the seat's rate never above 3 °/s. The offline optimum with full preview (services/cueing/bound.py)
  reaches 0.04 on WLTC and 0.41 on the platoon trace in S-On: the causal algorithms lose to it what they cannot
  foresee, the tilt's 3 °/s build-up. MPC, with the seat in its model (it plans the seat's whole motion, bust
  restitution, angular acceleration and all), is the best causal algorithm on the platoon trace (0.68 against
  0.70–0.72) but only ties with adaptive on WLTC. Its plan rendered exactly, with no head swing, gives 0.234 there:
  the seat model costs nothing, the gap is the causal prediction (ax held over the horizon) — with preview MPC
  reaches 0.11 on WLTC and 0.52 on the platoon trace;
* the rail alone (L-Off, S-Off): classical, adaptive and optimal feel 1.00–1.03× no motion — above it. The cause is
  structural, and tested below: through the otolith, a high-passed rail cue is anti-correlated with the vehicle's
  perceived force (ρ from −0.03 to −0.39 on the two traces), so for a linear washout the error
  E(K) = E0 − 2KC + K²D with C < 0 grows for every gain K > 0: no gain brings it below no motion. MPC, which weighs
  the otolith's response and the limits over its horizon, does: 0.96–0.98 on the platoon trace, 0.98 on WLTC. The
  offline optimum of the rail alone is 0.96 (platoon) and 0.97 (WLTC) in S-Off, 0.90 and 0.93 in L-Off: even
  knowing the whole drive, the rail removes 3–10 % of the error.
"""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np
import pytest

from services.cueing import algorithms, bound
from services.cueing.base import condition
from services.cueing.cabin import ConditionRun, run_condition
from services.cueing.drive_cycles import WLTC3B_PHASES_S, wltc_class3b
from services.cueing.maneuvers import platoon
from services.cueing.vestibular import TILT_RATE_THRESHOLD, Vestibular
from services.seat import cueing as seat_cueing

DT = 0.01
SEAT_CONDITIONS = ("W-On", "L-On", "S-On", "full")
LINEAR = ("classical", "optimal")  # fixed linear filters: the gain scales the cue (the envelope acts on few samples)


@lru_cache(maxsize=4)
def trace(name: str) -> np.ndarray:
    if name == "wltc":
        return wltc_class3b(DT)[1]
    if name == "wltc-low":  # the urban phase (GTR 15 Table A1/12), for the slow MPC
        return wltc_class3b(DT)[1][: round(WLTC3B_PHASES_S[0][1] / DT)]
    return platoon(DT)[1]


def cabin(name: str, cond: str, ax: np.ndarray) -> tuple[float, float, float]:
    """(RMS perceived error / no motion, onset figure / no motion, the seat's largest rate [rad/s]) of the whole
    cabin with the algorithm's defaults; the seat back renders the tilt in S-On (the paper's best condition)."""
    r = run_condition(name, cond, ax, DT, part="back" if cond == "S-On" else "seat")
    return r.ratio, r.onset_ratio, math.radians(float(r.summary["max_abs_seat_rate_dps"]))


@pytest.mark.parametrize("cond", SEAT_CONDITIONS)
@pytest.mark.parametrize("name", ["classical", "adaptive", "optimal"])
def test_with_the_seat_the_cabin_feels_at_most_04_of_no_motion_on_wltc(name: str, cond: str) -> None:
    """Issue 14: with the seat, RMS perceived error ≤ 0.4× no motion on a real drive cycle, tilt rate ≤ 3 °/s; the
    onsets are cued better than by no motion too."""
    rel, onset, rate = cabin(name, cond, trace("wltc"))
    assert rel <= 0.4, rel
    assert onset < 0.8, onset
    assert rate <= TILT_RATE_THRESHOLD * (1 + 1e-9), math.degrees(rate)


@lru_cache(maxsize=4)
def _mpc_run(cond: str, tr: str, seat: bool) -> ConditionRun:
    """MPC's whole cabin in ``cond`` on trace ``tr``, with (its default) or without the seat in its model; no
    wall-clock budget, so no sample depends on the machine's load. Cached: a QP per sample takes ~20 s on the
    urban phase, which two tests read."""
    c = condition(cond)
    part = "back" if cond == "S-On" else "seat"
    alg = algorithms.get("mpc")
    p = algorithms.make_params(alg, limits=c.limits, dt=DT, tilt=True,
                               seat=seat_cueing.params_for(part, cond, DT) if seat else None)
    return run_condition("mpc", cond, trace(tr), DT, part=part, params=dataclasses.replace(p, max_solve_s=math.inf))


def _mpc(cond: str, tr: str, *, seat: bool) -> float:
    return _mpc_run(cond, tr, seat).ratio


def test_with_the_seat_mpc_feels_at_most_04_of_no_motion_on_the_urban_phase() -> None:
    """The same for MPC, on WLTC's low (urban) phase only: a QP per sample makes the whole cycle take a minute."""
    r = _mpc_run("S-On", "wltc-low", True)
    assert r.ratio <= 0.4, r.ratio
    assert math.radians(float(r.summary["max_abs_seat_rate_dps"])) <= TILT_RATE_THRESHOLD * (1 + 1e-9)


def test_with_the_seat_in_its_model_mpc_is_the_best_causal_algorithm_on_the_platoon_trace() -> None:
    """Issue 14: MPC, with the seat in its model, is the best causal algorithm — on the platoon trace in S-On (0.68
    against 0.70 for optimal and 0.72 for classical and adaptive). Not on WLTC: there it ties with adaptive (0.236
    against 0.235), see the module docstring."""
    rel = _mpc("S-On", "platoon", seat=True)
    for name in ("classical", "adaptive", "optimal"):
        assert rel < cabin(name, "S-On", trace("platoon"))[0], name


def test_on_the_urban_phase_the_seat_model_lowers_mpcs_error() -> None:
    """Knowing that the seat adds its bust restitution, MPC plans the seat's whole motion: 0.239 against 0.257 on
    WLTC's urban phase (without the model the bust adds to the planned tilt and over-cues)."""
    assert _mpc("S-On", "wltc-low", seat=True) < _mpc("S-On", "wltc-low", seat=False)


@pytest.mark.parametrize("tr", ["platoon", "wltc"])
@pytest.mark.parametrize("cond", ["L-Off", "S-Off"])
@pytest.mark.parametrize("name", LINEAR)
def test_a_linear_washout_on_the_rail_alone_cannot_beat_no_motion(name: str, cond: str, tr: str) -> None:
    """Why the rail-only goal is out of reach for the linear washouts: the perceived rail cue p₁ is anti-correlated
    with the vehicle's perceived force p_v, so E(K) = ‖p_v − K p₁‖² > ‖p_v‖² for every K > 0 (the gain that would
    minimise it, C/D, is negative)."""
    ax = trace(tr)
    c = condition(cond)
    alg = algorithms.get(name)
    cues, _ = alg.run(ax, algorithms.make_params(alg, limits=c.limits, dt=DT, tilt=False))
    ves = Vestibular.at(DT)
    pv, _ = ves.perceive_force(ax)
    p1, _ = ves.perceive_force(cues[:, 2])
    rho = float(np.dot(pv, p1) / math.sqrt(float(np.dot(pv, pv)) * float(np.dot(p1, p1))))
    assert rho < 0.0, rho
    # and so the default's error is above no motion, and it grows with the gain (half of the cue: in between)
    e0 = float(np.sqrt(np.mean(pv**2)))
    e_half = float(np.sqrt(np.mean((pv - 0.5 * p1) ** 2)))
    e_full = float(np.sqrt(np.mean((pv - p1) ** 2)))
    assert e0 < e_half < e_full


@pytest.mark.parametrize("cond", ["L-Off", "S-Off"])
def test_on_the_rail_alone_mpc_feels_less_than_no_motion(cond: str) -> None:
    rel, _, _ = cabin("mpc", cond, trace("platoon"))
    assert rel < 1.0, rel


def test_the_offline_optimum_bounds_every_algorithm_on_the_platoon_trace() -> None:
    """The bound (full preview, the same otolith and limits) is below every causal algorithm, and below no motion
    even for ±10 cm of rail without the seat."""
    ax = trace("platoon")
    for cond in ("S-Off", "S-On"):
        c = condition(cond)
        b = bound.offline_optimum(ax, DT, c.limits, tilt=c.seat)
        assert b.status == "solved"
        assert np.max(np.abs(b.cues[:, 0])) <= c.limits.position_m + 1e-6
        if c.seat:
            assert np.max(np.abs(b.cues[:, 4])) <= c.limits.tilt_rate_radps + 1e-6
        assert b.ratio < 1.0
        for name in ("classical", "adaptive", "optimal"):
            assert b.ratio < cabin(name, cond, ax)[0], (cond, name)


def test_the_offline_optimum_refuses_what_it_cannot_solve() -> None:
    lim = condition("S-Off").limits
    with pytest.raises(ValueError, match="shorter than two intervals"):
        bound.offline_optimum(np.zeros(5), DT, lim, tilt=False)
    with pytest.raises(ValueError, match="must be > 0"):
        bound.offline_optimum(np.zeros(500), DT, lim, tilt=False, h=0.0)
    # non-finite samples are held, as every algorithm holds them: the optimum of a still vehicle is not to move
    ax = np.zeros(600)
    ax[100:110] = np.nan
    b = bound.offline_optimum(ax, DT, lim, tilt=False)
    assert b.status == "solved" and np.max(np.abs(b.cues[:, 0])) < 1e-6 and b.rms_perceived_error_mps2 < 1e-6
