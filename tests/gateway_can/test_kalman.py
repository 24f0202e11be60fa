"""Kalman feedback (services/gateway_can/kalman.py) on synthetic noisy sensors of a known smooth trajectory."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from services.gateway_can.kalman import RAIL_RESOLUTION, AxisKalman, Estimate, KalmanParams

DT = 0.001
Q = RAIL_RESOLUTION  # 0.025 m / 4096 increments
K_T = 1.26  # [m/s² per N·m] roughly the rail's 1/J_eff (2π/p·η/M); any value does for the test
P = KalmanParams(accel_per_torque=K_T, jerk_sigma=10.0)


def sensors(seed: int, n: int = 10_000) -> tuple[npt.NDArray[np.float64], ...]:
    """0.2 m, 0.5 Hz sine at 1 kHz: true x, v, a; encoder (quantised), tachometer and torque (noisy, seeded)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    w = 2 * math.pi * 0.5
    x, v, a = 0.2 * np.sin(w * t), 0.2 * w * np.cos(w * t), -0.2 * w * w * np.sin(w * t)
    enc = Q * np.round(x / Q)
    tach = v + rng.normal(0.0, P.tach_sigma, n)
    torque = a / K_T + rng.normal(0.0, P.torque_sigma, n)
    return x, v, a, enc, tach, torque


def filtered(enc: npt.NDArray[np.float64], tach: npt.NDArray[np.float64], torque: npt.NDArray[np.float64],
             v0: float = 0.0) -> tuple[npt.NDArray[np.float64], AxisKalman]:
    kf = AxisKalman(P, position=float(enc[0]))
    kf.kf.x[1, 0] = v0
    out = np.array([kf.step(float(e), float(ta), float(tq))[:3] for e, ta, tq in zip(enc, tach, torque, strict=True)])
    return out, kf


def rms(e: npt.NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def test_filtered_velocity_and_acceleration_beat_finite_differences() -> None:
    x, v, a, enc, tach, torque = sensors(1)
    est, kf = filtered(enc, tach, torque, v0=float(v[0]))
    k = slice(1000, None)  # after the first second (initial transient)
    v_fd = np.diff(enc) / DT  # first difference: v at sample k from samples k-1, k
    a_fd = np.diff(enc, 2) / DT**2
    ratio_v = rms(v_fd[999:] - v[1000:]) / rms(est[k, 1] - v[k])
    ratio_a = rms(a_fd[998:] - a[1000:]) / rms(est[k, 2] - a[k])
    print(f"RMS ratio finite differences / Kalman: velocity {ratio_v:.1f}, acceleration {ratio_a:.1f}")
    assert ratio_v >= 3.0 and ratio_a >= 3.0
    assert rms(est[k, 0] - x[k]) < Q  # position within an increment
    assert kf.rejected == 0


def test_a_glitch_of_1000_increments_is_rejected_and_counted() -> None:
    _, _, _, enc, tach, torque = sensors(2, 3000)
    ref, _ = filtered(enc, tach, torque)
    bad = enc.copy()
    bad[2000] += 1000 * Q
    est, kf = filtered(bad, tach, torque)
    assert kf.rejected == 1 and kf.reaccepted == 0
    assert np.max(np.abs(est[:, 0] - ref[:, 0])) < Q  # the estimate moves by less than one increment
    # a glitch of several samples (shorter than reaccept_after) is rejected as well
    bad[2100:2105] -= 1000 * Q
    est, kf = filtered(bad, tach, torque)
    assert kf.rejected == 6 and np.max(np.abs(est[:, 0] - ref[:, 0])) < Q


def test_a_real_jump_is_followed_after_reaccept_after_cycles() -> None:
    kf = AxisKalman(P, position=0.0)
    for _ in range(500):
        kf.step(0.0, 0.0, 0.0)
    flags = [kf.step(0.01, 0.0, 0.0) for _ in range(200)]  # the drive re-homed: +10 mm for good
    assert all(e.rejected for e in flags[: P.reaccept_after - 1]) and not flags[P.reaccept_after - 1].rejected
    assert kf.rejected == P.reaccept_after - 1 and kf.reaccepted == 1
    assert abs(flags[-1].position - 0.01) < 2 * Q


def test_missing_and_nonfinite_measurements_are_skipped() -> None:
    x, v, _, enc, tach, torque = sensors(3, 4000)
    kf = AxisKalman(P, position=0.0)
    kf.kf.x[1, 0] = float(v[0])
    est = []
    for k in range(4000):
        e: float | None = float(enc[k]) if k % 3 else None  # encoder every third cycle missing
        ta: float | None = float(tach[k]) if k % 2 else math.nan
        tq: float | None = None if 1000 <= k < 1100 else float(torque[k])
        est.append(kf.step(e, ta, tq))
    assert all(isinstance(s, Estimate) and math.isfinite(s.velocity) for s in est)
    assert abs(est[-1].position - x[-1]) < 5 * Q and abs(est[-1].velocity - v[-1]) < 0.005
    only_predict = kf.step(None, None, None)
    assert math.isfinite(only_predict.position) and not only_predict.rejected


def test_determinism() -> None:
    _, _, _, enc, tach, torque = sensors(4, 2000)
    a, _ = filtered(enc, tach, torque)
    _, _, _, enc2, tach2, torque2 = sensors(4, 2000)
    b, _ = filtered(enc2, tach2, torque2)
    assert np.array_equal(a, b)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="tach_sigma"):
        KalmanParams(tach_sigma=0.0)
    with pytest.raises(ValueError, match="reaccept_after"):
        KalmanParams(reaccept_after=0)
