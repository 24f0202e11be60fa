"""Evaluation: perceived signals through the vestibular models, false cues, and the SUMMARY metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from services.common.physics import G
from services.cueing import classical
from services.cueing.base import MotionLimits
from services.cueing.evaluate import SUMMARY_KEYS, evaluate, false_cue_mask, summary, thresholds
from services.cueing.vestibular import SPECIFIC_FORCE_THRESHOLD, TILT_RATE_THRESHOLD, Vestibular, VestibularParams

DT = 0.01
T = np.arange(0.0, 20.0, DT)


def _cues(a: np.ndarray, tilt: np.ndarray | None = None, rate: np.ndarray | None = None) -> np.ndarray:
    z = np.zeros_like(a)
    return np.column_stack([z, z, a, z if tilt is None else tilt, z if rate is None else rate])


def _pulse(amp: float, t0: float = 1.0, t1: float = 3.0) -> np.ndarray:
    on = (T >= t0) & (T < t1)  # noqa: SIM300
    return np.where(on, amp, 0.0)


def test_perceived_signals_are_the_vestibular_models() -> None:
    rng = np.random.default_rng(0)
    ax = rng.normal(size=T.size)
    tilt = np.radians(2.0) * np.sin(0.3 * T)
    rate = np.gradient(tilt, DT)
    pitch = 0.01 * rng.normal(size=T.size)
    ev = evaluate(ax, _cues(0.5 * ax, tilt, rate), DT, pitch_rate_vehicle=pitch)
    ves = Vestibular.at(DT)
    np.testing.assert_array_equal(ev.f_vehicle, ax)
    np.testing.assert_allclose(ev.f_sim, 0.5 * ax + G * np.sin(tilt), atol=1e-12)
    np.testing.assert_allclose(ev.perceived_vehicle, ves.perceive_force(ax)[0], atol=1e-12)
    np.testing.assert_allclose(ev.perceived_sim, ves.perceive_force(0.5 * ax + G * np.sin(tilt))[0], atol=1e-12)
    np.testing.assert_allclose(ev.canal_vehicle, ves.perceive_rotation(pitch)[0], atol=1e-12)
    np.testing.assert_allclose(ev.canal_sim, ves.perceive_rotation(rate)[0], atol=1e-12)
    # a known reference: a sustained 1 m/s² is perceived at the otolith's static gain K = 0.4
    # (Telban & Cardullo 2005 eq. 2.2), starting at rest
    long_t = np.arange(0.0, 120.0, DT)
    ev = evaluate(np.ones_like(long_t), _cues(np.ones_like(long_t)), DT)
    assert ev.perceived_vehicle[-1] == pytest.approx(0.4, rel=1e-3)
    assert ev.perceived_vehicle[0] < 0.1  # at rest at first: the lag τS = 0.66 s
    assert np.all(ev.canal_vehicle == 0.0)  # no pitch rate given → zeros


def test_identical_motion_has_no_error_and_no_false_cue() -> None:
    ax = _pulse(2.0) - _pulse(1.0, 6.0, 9.0)
    ev = evaluate(ax, _cues(ax), DT)
    s = summary("classical", False, DT, ax, _cues(ax), ev, MotionLimits())
    assert s["rms_specific_force_error_mps2"] == 0.0
    assert s["rms_perceived_error_mps2"] == 0.0
    assert s["perceived_correlation"] == pytest.approx(1.0)
    assert s["false_cue_s"] == 0.0
    assert s["max_abs_acceleration_mps2"] == 2.0


def test_opposite_motion_false_cues_have_the_right_duration() -> None:
    """Sim = −vehicle: every sample where the perceived level exceeds K·0.17 is a false cue.

    Expected duration from an independent model: scipy.signal.lsim of the continuous otolith TF on the
    same pulse (Tustin at 100 Hz vs exact differs by ≲ 1 % of the signal, i.e. a couple of samples at the
    threshold crossings), so we allow 3 samples per crossing.
    """
    ax = _pulse(1.0)
    ev = evaluate(ax, _cues(-ax), DT)
    thr = 0.4 * SPECIFIC_FORCE_THRESHOLD
    thr_f, thr_w = thresholds()
    assert thr_f == pytest.approx(thr) and thr_w == TILT_RATE_THRESHOLD
    mask = false_cue_mask(ev.perceived_vehicle, ev.perceived_sim, thr)
    _, y, _ = signal.lsim(VestibularParams().otolith.tf(), ax, T)
    expected = np.count_nonzero(np.abs(y) > thr) * DT
    crossings = np.count_nonzero(np.diff(np.abs(y) > thr))
    got = np.count_nonzero(mask) * DT
    assert got == pytest.approx(expected, abs=3 * DT * crossings)
    assert 3.0 < got < 10.0  # the pulse lasts 2 s; the after-effect (lead τa, lag τL) is felt longer
    s = summary("x", False, DT, ax, _cues(-ax), ev, MotionLimits())
    assert s["false_cue_s"] == pytest.approx(got)
    assert s["perceived_correlation"] == pytest.approx(-1.0)
    assert s["rms_specific_force_error_mps2"] == pytest.approx(2.0 * math.sqrt(2.0 / 20.0))


def test_false_cue_when_only_the_simulator_exceeds_threshold() -> None:
    thr = 0.1
    pv = np.array([0.0, 0.05, 0.05, 0.5, 0.5, -0.5, 0.0, 0.09])
    ps = np.array([0.2, 0.2, -0.2, 0.6, -0.05, 0.6, 0.05, 0.1])
    #   sim alone ✓, veh below ✓, veh below & opposite ✓, same sign both felt ✗, sim not felt ✗,
    #   opposite both felt ✓, nothing ✗, sim exactly at threshold (not exceeding) ✗
    assert false_cue_mask(pv, ps, thr).tolist() == [True, True, True, False, False, True, False, False]
    # end to end: the vehicle does nothing, the platform pulses 1 m/s² for 2 s
    zero = np.zeros_like(T)
    ev = evaluate(zero, _cues(_pulse(1.0)), DT)
    thr_f = 0.4 * SPECIFIC_FORCE_THRESHOLD
    flagged = np.count_nonzero(np.abs(ev.perceived_sim) > thr_f) * DT
    s = summary("x", False, DT, zero, _cues(_pulse(1.0)), ev, MotionLimits())
    assert s["false_cue_s"] == pytest.approx(flagged) and flagged > 3.0
    assert s["perceived_correlation"] == 0.0  # the vehicle's perceived signal is constant


def test_canal_false_cues_from_a_fast_tilt() -> None:
    """A 5 °/s tilt rate (above 3 °/s) for 1 s is felt by the canals; 2 °/s is not (Groen & Bles 2004)."""
    zero = np.zeros_like(T)
    for dps, felt in ((5.0, True), (2.0, False)):
        rate = np.radians(dps) * ((T >= 1.0) & (T < 2.0))
        tilt = np.cumsum(rate) * DT
        cues = _cues(zero, tilt, rate)
        # cancel the specific force of the tilt with the rail, so only the canal channel can flag
        cues[:, 2] = -G * np.sin(tilt)
        ev = evaluate(zero, cues, DT)
        s = summary("x", True, DT, zero, cues, ev, MotionLimits())
        assert np.max(np.abs(ev.perceived_sim)) < 1e-12
        if felt:
            assert s["false_cue_s"] == pytest.approx(1.0, abs=0.05)  # canal gain ≈ 1 over the 1 s
        else:
            assert s["false_cue_s"] == 0.0


def test_summary_keys_and_types_are_json_ready() -> None:
    ax = _pulse(-3.0)
    p = classical.ClassicalParams(tilt=True)
    cues, _ = classical.run(ax, p)
    ev = evaluate(ax, cues, DT)
    s = summary("classical", True, DT, ax, cues, ev, p.limits)
    assert tuple(s) == SUMMARY_KEYS
    assert set(s) == {"algorithm", "tilt", "rate_hz", "duration_s", "max_abs_position_m", "max_abs_velocity_mps",
                      "max_abs_acceleration_mps2", "max_abs_tilt_deg", "max_abs_tilt_rate_dps",
                      "rms_specific_force_error_mps2", "rms_perceived_error_mps2", "perceived_correlation",
                      "false_cue_s", "limits", "no_motion_rms_perceived_error_mps2", "onsets",
                      "onset_rms_perceived_error_mps2", "no_motion_onset_rms_perceived_error_mps2",
                      "washout_s_median", "washout_s_max", "washouts_incomplete"}
    json.dumps(s)
    for k, v in s.items():
        if k == "algorithm":
            assert type(v) is str
        elif k == "tilt":
            assert type(v) is bool
        elif k in ("onsets", "washouts_incomplete"):
            assert type(v) is int
        elif k == "limits":
            assert isinstance(v, dict) and all(type(x) is float for x in v.values())
        else:
            assert type(v) is float, k
    assert s["rate_hz"] == pytest.approx(100.0) and s["duration_s"] == pytest.approx(20.0)
    assert s["limits"] == p.limits.as_summary()
    rate_dps, corr = s["max_abs_tilt_rate_dps"], s["perceived_correlation"]
    assert isinstance(rate_dps, float) and isinstance(corr, float)
    assert rate_dps <= 3.0 + 1e-9
    assert 0.0 < corr <= 1.0


def test_nonfinite_vehicle_samples_are_held() -> None:
    ax = _pulse(1.0)
    dirty = ax.copy()
    dirty[150] = math.nan
    ev = evaluate(dirty, _cues(ax), DT)
    assert np.all(np.isfinite(ev.perceived_vehicle)) and ev.f_vehicle[150] == ax[149]
    with pytest.raises(ValueError):
        evaluate(ax, _cues(ax)[:-1], DT, pitch_rate_vehicle=ax)


def test_the_no_motion_baseline_is_the_none_algorithm_run_through_the_same_evaluation() -> None:
    """Two computations of the same figure: the summary's no-motion field of a classical run, and the ``none``
    algorithm (the W-Off cabin) evaluated as any algorithm is."""
    from services.cueing import algorithms

    ax = _pulse(-3.0)
    p = classical.ClassicalParams()
    cues, _ = classical.run(ax, p)
    s = summary("classical", False, DT, ax, cues, evaluate(ax, cues, DT), p.limits)
    none = algorithms.get("none")
    pn = algorithms.make_params(none, limits=p.limits, dt=DT, tilt=False)
    still, _ = none.run(ax, pn)
    assert not still.any()
    sn = summary("none", False, DT, ax, still, evaluate(ax, still, DT), p.limits)
    assert sn["rms_perceived_error_mps2"] == pytest.approx(s["no_motion_rms_perceived_error_mps2"], rel=1e-12)
    still_error = sn["rms_perceived_error_mps2"]
    assert isinstance(still_error, float) and still_error > 0.1
    assert still_error == sn["no_motion_rms_perceived_error_mps2"]
    assert sn["onset_rms_perceived_error_mps2"] == pytest.approx(s["no_motion_onset_rms_perceived_error_mps2"])
    assert s["onsets"] == sn["onsets"] == 2                  # the brake and its release


def test_onsets_are_the_changes_of_more_than_1_mps2_within_half_a_second() -> None:
    from services.cueing.evaluate import onsets, washout_times

    n = round(20.0 / DT)
    f = np.zeros(n)
    f[200:500] = -3.0                    # a step at 2 s, released at 5 s: two onsets
    f[1000:1600] = np.linspace(0.0, 0.9, 600)   # 0.9 m/s² over 6 s: too slow, none
    assert onsets(f, DT) == [200, 500]
    ramp = np.zeros(n)
    ramp[100:150] = np.linspace(0.0, 1.5, 50)  # 1.5 m/s² in 0.5 s: its first sample past 1 m/s² in 0.5 s
    ramp[150:] = 1.5
    starts = onsets(ramp, DT)
    assert len(starts) == 1 and 100 < starts[0] < 150
    x = np.zeros(n)
    x[200:450] = 0.1                      # at 0.1 m until 4.5 s: back at 4.5 s, 1.5 s after the 1 s window
    x[500:] = 0.05                        # then away and never back: incomplete, the time up to the end
    times, incomplete = washout_times(x, [200, 500], DT)
    assert times[0] == pytest.approx(1.5) and times[1] == pytest.approx((n - 600) * DT) and incomplete == 1


def test_the_whole_cabin_feels_the_rail_gravity_through_the_seat_and_the_heads_swing() -> None:
    """evaluate_cabin: f = a_rail + g·sin θ_seat − r·θ̈_seat (the rail's own tilt columns are not rendered: it has
    no pitch axis); the canals feel the seat's rate."""
    from services.cueing.evaluate import evaluate_cabin

    n = 500
    rail = np.zeros((n, 5))
    rail[:, 2] = 0.5
    rail[:, 3] = 0.3                                    # a tilt the rail cannot render: ignored
    seat = np.zeros((n, 3))
    seat[:, 0] = math.radians(4.0)
    seat[100:200, 2] = 0.8                              # a swing of the seat: the head at r = 0.6 m
    seat[:, 1] = np.cumsum(seat[:, 2]) * DT
    ev = evaluate_cabin(np.zeros(n), rail, seat, DT, head_radius=0.6)
    expect = 0.5 + G * math.sin(math.radians(4.0)) - 0.6 * seat[:, 2]
    np.testing.assert_allclose(ev.f_sim, expect, rtol=0, atol=1e-12)
    ref = Vestibular.at(DT).perceive_rotation(seat[:, 1])[0]
    np.testing.assert_allclose(ev.canal_sim, ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="seat must have shape"):
        evaluate_cabin(np.zeros(n), rail, seat[:-1], DT, head_radius=0.6)
