"""Tuning of the 2nd-order washout (paper eq. 23–30, Fig. 8): closed forms vs scipy.signal simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import signal

from services.cueing import tuning as tu
from services.platform.plant import RailParams

CASES = [(1.0, 1.05, 1.0), (0.7, 1.4, 2.0), (0.3, 2.5, 5.0), (1.0, 3.0, 0.3)]  # (K, ζ, ωn)


def _den(zeta: float, w: float) -> list[float]:
    return [1.0, 2 * zeta * w, w * w]


def _impulse(k: float, zeta: float, w: float) -> tuple[NDArray[np.float64], ...]:
    """h, h', h'' by scipy.signal.impulse (h'' as the strictly proper part of K s²/den)."""
    p1 = w * (zeta - math.sqrt(zeta * zeta - 1))
    t = np.linspace(0.0, 25.0 / p1, 100001)
    _, h = signal.impulse(signal.lti([k], _den(zeta, w)), T=t)
    _, hd = signal.impulse(signal.lti([k, 0.0], _den(zeta, w)), T=t)
    _, hdd = signal.impulse(signal.lti([-2 * zeta * w * k, -w * w * k], _den(zeta, w)), T=t)
    return t, h, hd, hdd


def _pulse_sim(k: float, zeta: float, w: float, accel: float, duration: float, n: int = 40001
               ) -> tuple[NDArray[np.float64], ...]:
    """x, v, a of eq. (23) for the pulse, by scipy.signal.lsim (zero-order hold: exact at the samples)."""
    p1 = w * (zeta - math.sqrt(zeta * zeta - 1))
    t_end = duration + 30.0 / p1
    m = max(1, round(duration / (t_end / n)))  # the pulse ends exactly on a sample
    t = np.arange(math.ceil(t_end / (duration / m)) + 1, dtype=np.float64) * (duration / m)
    u = np.where(np.arange(t.size) < m, accel, 0.0)
    _, x, _ = signal.lsim(signal.lti([k], _den(zeta, w)), u, t, interp=False)
    _, v, _ = signal.lsim(signal.lti([k, 0.0], _den(zeta, w)), u, t, interp=False)
    a = np.asarray(k * u - 2 * zeta * w * v - w * w * x, dtype=np.float64)  # eq. (23) itself
    return t, np.asarray(x, dtype=np.float64), np.asarray(v, dtype=np.float64), a


def _return_phase(t: NDArray[np.float64], x: NDArray[np.float64], v: NDArray[np.float64],
                  a: NDArray[np.float64]) -> tuple[float, float, float]:
    """Simulated peak |x|, return velocity (max |v| after the x peak), return-braking acceleration
    (max |a| after the return-velocity peak) — the definitions of tuning's module docstring."""
    ix = int(np.argmax(np.abs(x)))
    iv = ix + int(np.argmax(np.abs(v[ix:])))
    return float(np.abs(x[ix])), float(np.abs(v[iv])), float(np.max(np.abs(a[iv:])))


def test_xi_is_eq_29_and_tends_to_1_over_e() -> None:
    for z in (1.01, 1.5, 2.0, 3.0):
        s = math.sqrt(z * z - 1)
        assert tu.xi(z) == pytest.approx(math.exp(z / s * math.log(z - s)), rel=1e-12)  # eq. (29) as printed
    assert tu.xi(1.0 + 1e-9) == pytest.approx(math.exp(-1.0), rel=1e-4)
    with pytest.raises(ValueError):
        tu.xi(1.0)


@pytest.mark.parametrize(("k", "zeta", "w"), CASES)
def test_impulse_extrema_match_scipy_impulse(k: float, zeta: float, w: float) -> None:
    t, h, hd, hdd = _impulse(k, zeta, w)
    e = tu.impulse_extrema(k, zeta, w)
    dt = t[1] - t[0]
    i = int(np.argmax(h))
    assert e.position == pytest.approx(h[i], rel=1e-6)
    assert e.t_position == pytest.approx(t[i], abs=2 * dt)
    j = int(np.argmin(hd))
    assert e.velocity == pytest.approx(hd[j], rel=1e-6)
    assert e.t_velocity == pytest.approx(t[j], abs=2 * dt)
    m = int(np.argmax(hdd))
    assert e.acceleration == pytest.approx(hdd[m], rel=1e-6)
    assert e.t_acceleration == pytest.approx(t[m], abs=2 * dt)
    # the printed eq. (26)–(28) are off by ωn² each (units): the correction is not cosmetic
    x = tu.xi(zeta)
    assert k * w * x == pytest.approx(e.position * w * w, rel=1e-12)
    assert k * w**3 * x**3 == pytest.approx(e.acceleration * w * w, rel=1e-12)
    # closed-form impulse response (corrected eq. 24) vs scipy
    hc, hdc, hddc = tu.impulse_response(t, k, zeta, w)
    np.testing.assert_allclose(hc, h, atol=1e-9 * k)
    np.testing.assert_allclose(hdc, hd, atol=1e-9 * k)
    np.testing.assert_allclose(hddc, hdd, atol=1e-8 * k * w)


@pytest.mark.parametrize(("k", "zeta", "w"), CASES)
def test_impulse_peaks_are_the_sup_over_t(k: float, zeta: float, w: float) -> None:
    _, h, hd, hdd = _impulse(k, zeta, w)
    px, pv, pa = tu.impulse_peaks(k, zeta, w)
    assert px == pytest.approx(np.abs(h).max(), rel=1e-6)
    assert pv == pytest.approx(np.abs(hd).max(), rel=1e-6)
    assert pa == pytest.approx(np.abs(hdd).max(), rel=1e-6)


@pytest.mark.parametrize(("k", "zeta", "w", "accel", "duration"),
                         [(1.0, 1.1, 2.5, -3.0, 3.0), (0.6, 1.5, 1.0, 3.0, 0.5), (0.3, 2.8, 0.4, 2.0, 6.0),
                          (1.0, 1.05, 6.0, 1.0, 0.05)])
def test_pulse_peaks_match_lsim(k: float, zeta: float, w: float, accel: float, duration: float) -> None:
    t, x, v, a = _pulse_sim(k, zeta, w, accel, duration)
    xc, vc, ac = tu.pulse_response(t, k, zeta, w, accel, duration)
    scale = abs(k * accel)
    np.testing.assert_allclose(xc, x, atol=1e-9 * scale / w**2)
    np.testing.assert_allclose(vc, v, atol=1e-9 * scale / w)
    off_jump = np.abs(t - duration) > 0.5 * (t[1] - t[0])  # a jumps by −K·A at t = T
    np.testing.assert_allclose(ac[off_jump], a[off_jump], atol=1e-8 * scale)
    pp = tu.pulse_peaks(k, zeta, w, accel, duration)
    assert pp.position == pytest.approx(np.abs(x).max(), rel=1e-5)
    assert pp.velocity == pytest.approx(np.abs(v).max(), rel=1e-5)
    assert pp.acceleration == pytest.approx(np.abs(a).max(), rel=1e-5)
    _, pv, pa = _return_phase(t, x, v, a)
    assert pp.return_velocity == pytest.approx(pv, rel=1e-5)
    assert pp.return_acceleration == pytest.approx(pa, rel=1e-4)
    dt = t[1] - t[0]
    assert pp.t_position == pytest.approx(t[int(np.argmax(np.abs(x)))], abs=2 * dt)


def test_short_pulse_tends_to_the_corrected_impulse_criteria() -> None:
    k, zeta, w, accel, dur = 0.8, 1.6, 2.0, 2.0, 1e-5
    pp = tu.pulse_peaks(k, zeta, w, accel, dur)
    e = tu.impulse_extrema(k, zeta, w)
    imp = accel * dur
    assert pp.position == pytest.approx(imp * e.position, rel=1e-4)  # corrected eq. (26)
    assert pp.return_velocity == pytest.approx(imp * abs(e.velocity), rel=1e-4)  # corrected eq. (27)
    assert pp.return_acceleration == pytest.approx(imp * e.acceleration, rel=1e-4)  # corrected eq. (28)
    assert pp.t_return_acceleration == pytest.approx(e.t_acceleration, rel=1e-4)


def test_defaults_from_the_sources() -> None:
    assert tu.A_THRESHOLD == 0.17  # Reid & Nahon 1985
    assert math.isclose(tu.V_THRESHOLD, 0.17 * 5.33 * 0.66 / 13.2, rel_tol=1e-12)  # a_s τL τS / τa
    # f0 of eq. (30) by hand from the appendix: J1 of eq. (11); f1 = the guide's viscous term only (f_s1 is a Coulomb
    # torque, as services/platform/plant.py reads it), plus the back-EMF k_t·(2π k_e/p)/R of the DC actuator
    j1 = 2 * math.pi / 0.025 * (98e-5 + 17e-5) + 0.025 / (2 * math.pi * 0.9) * 180
    k_e = 135.0 / (1000 * 2 * math.pi / 60)  # 135 V/krpm in V·s/rad
    f1 = 0.025 / (2 * math.pi * 0.9) * 0.1 + 1.07 * (2 * math.pi / 0.025 * k_e) / 2.47
    assert math.isclose(tu.FRICTION_F0, f1 / j1, rel_tol=1e-9)
    assert 125 < tu.FRICTION_F0 < 135
    assert tu.friction_f0(RailParams()) == tu.FRICTION_F0
    assert tu.RETURN_TIME_S == 5.0     # the platoon trace's shortest quiet phase after a manoeuvre


DESIGN = {"pmax": 0.6, "accel": 3.0, "duration": 3.0}


def _region(friction: float = tu.FRICTION_F0) -> list[tu.Admissible]:
    return tu.admissible_region(pmax=DESIGN["pmax"], accel=DESIGN["accel"], duration=DESIGN["duration"],
                                friction=friction)


REGION = _region()


def test_region_agrees_with_simulation_inside_and_outside() -> None:
    """The issue's invariant: admissible (ζ, ωn) at K_max stay below Pmax and the return thresholds in simulation
    (scipy, continuous time); just above K_max they do not."""
    vs, as_ = tu.V_THRESHOLD, tu.A_THRESHOLD
    assert len(REGION) > 20
    rng = np.random.default_rng(3)
    for idx in rng.choice(len(REGION), size=12, replace=False):
        r = REGION[int(idx)]
        z, w, k = r.zeta, r.omega_n, r.k_max
        t, x, v, a = _pulse_sim(k, z, w, DESIGN["accel"], DESIGN["duration"], n=20001)
        px, pv, pa = _return_phase(t, x, v, a)
        assert px <= DESIGN["pmax"] * (1 + 1e-9)
        assert pv <= vs * (1 + 1e-9)
        assert pa <= as_ * (1 + 1e-9)
        if k < 1.0:  # K_max set by a constraint, not by the K ≤ 1 cap: 2 % more violates one
            t, x, v, a = _pulse_sim(1.02 * k, z, w, DESIGN["accel"], DESIGN["duration"], n=20001)
            px, pv, pa = _return_phase(t, x, v, a)
            assert px > DESIGN["pmax"] or pv > vs or pa > as_


def test_every_admissible_point_passes_the_simulation_of_the_classical_core() -> None:
    """tune's own check, at each point's chosen gain: services/cueing/classical.py (ωb = 0) on the design pulse."""
    for r in REGION:
        v = tu.verify(r, r.k, **DESIGN)
        assert v.ok, (r, v)
    # and a gain outside a point's band fails it: above k_max the return is felt, below k_min the onset is not
    mid = tu.choose(REGION)
    assert not tu.verify(mid, 1.05 * mid.k_max, **DESIGN).ok
    low = tu.verify(mid, 0.95 * mid.k_min, **DESIGN)
    assert not low.ok and low.perceived_onset < tu.perceived_threshold()


def test_perception_rules_points_out_on_both_sides() -> None:
    """Fig. 8's region is bounded by the constraints, not by the grid: slow washouts miss the return time, fast ones
    give a cue too brief to be perceived within the return thresholds; the chosen point is inside."""
    n = len(tu.DEFAULT_ZETAS) * len(tu.DEFAULT_OMEGAS)
    assert 0 < len(REGION) < 0.1 * n
    assert tu.return_time(1.5, 0.5, 3.0) > tu.RETURN_TIME_S            # slow: not back in time
    fast = (1.05, 9.9)
    k_lo = tu.perceived_threshold() / tu.perceived_onset(*fast, 3.0, 3.0)
    assert k_lo > tu.k_max(*fast, pmax=0.6, accel=3.0, duration=3.0)  # fast: the band is empty
    c = tu.choose(REGION)
    assert not tu.on_grid_edge(c)
    assert c.k_min < c.k < c.k_max
    assert c.return_s <= tu.CHOICE_MARGIN * tu.RETURN_TIME_S


def test_return_time_matches_the_closed_form_response() -> None:
    for z, w in [(1.5, 2.0), (4.45, 5.9), (2.5, 3.0)]:
        ret = tu.return_time(z, w, 3.0)
        t = np.arange(0.0, 3.0 + ret + 20.0, 1e-3)
        x, _, _ = tu.pulse_response(t, 1.0, z, w, 1.0, 3.0)
        peak = float(np.max(x))
        after = t >= t[int(np.argmax(x))]
        first = float(t[after][np.flatnonzero(x[after] <= tu.RETURN_FRACTION * peak)[0]])
        assert first - 3.0 == pytest.approx(ret, abs=2e-3)


def test_tunes_choice_for_the_classical_design_pulse_is_what_its_docstring_says() -> None:
    """classical.ClassicalParams keeps the paper-like defaults and says why not tune's (issue 14): the figures it
    gives for tune's choice, and that its own K exceeds what tune admits at its (ζ, ωn)."""
    from services.cueing import classical
    from services.cueing.base import cabin_limits

    pmax = classical.TRAVEL_MARGIN * cabin_limits().position_m
    a, t = classical.DESIGN_PULSE_MPS2, classical.DESIGN_PULSE_S
    c = tu.choose(tu.admissible_region(pmax=pmax, accel=a, duration=t))
    assert (c.zeta, c.omega_n) == (4.45, 5.9) and c.k_min < 0.95 < c.k_max
    assert tu.verify(c, 0.95, pmax=pmax, accel=a, duration=t).ok
    d = classical.ClassicalParams()
    assert tu.k_max(d.zeta, d.omega_n, pmax=pmax, accel=a, duration=t) < d.K


def test_friction_condition_and_choice() -> None:
    assert all(2 * r.zeta * r.omega_n < tu.FRICTION_F0 and r.zeta > 1 and r.k_min <= r.k_max for r in REGION)
    # a tighter friction bound removes exactly the points that violate it
    tight = _region(friction=30.0)
    assert tight == [r for r in REGION if 2 * r.zeta * r.omega_n < 30.0] and len(tight) < len(REGION)
    c = tu.choose(REGION)
    inner = [r for r in REGION if r.return_s <= tu.CHOICE_MARGIN * tu.RETURN_TIME_S]
    assert c.band == max(r.band for r in inner)
    with pytest.raises(ValueError):
        tu.choose([])
    # tie-break: equal band → smaller ωn, then smaller ζ
    pts = [tu.Admissible(2.0, 3.0, 0.5, 1.0, 1.0), tu.Admissible(1.5, 2.0, 0.4, 0.8, 1.0),
           tu.Admissible(1.2, 2.0, 0.3, 0.6, 1.0), tu.Admissible(1.1, 5.0, 0.5, 0.9, 1.0)]
    assert tu.choose(pts) == pts[2]


def test_k_max_edge_cases() -> None:
    assert tu.k_max(1.5, 2.0, pmax=0.0, accel=3.0, duration=3.0) == 0.0
    assert tu.k_max(1.5, 2.0, pmax=0.6, accel=0.0, duration=3.0) == 1.0
    assert tu.k_max(1.5, 2.0, pmax=100.0, accel=0.1, duration=1.0, v_threshold=1e3, a_threshold=1e3) == 1.0
    with pytest.raises(ValueError):
        tu.pulse_peaks(1.0, 0.9, 2.0, 3.0, 3.0)
    with pytest.raises(ValueError):
        tu.pulse_peaks(1.0, 1.5, 2.0, 3.0, 0.0)
