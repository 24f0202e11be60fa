"""Per-axis Kalman filter of the drives' feedback: encoder, tachometer and torque sensor → position, velocity,
acceleration (filterpy.kalman.KalmanFilter).

Model: state ``[x, v, a]``, constant acceleration driven by white jerk at the gateway's cycle ``dt``::

    F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],   Q = Q_continuous_white_noise(3, dt, jerk_sigma²)

(filterpy.common.Q_continuous_white_noise: the continuous white-jerk model, Bar-Shalom et al. 2001,
§6.2.3). Measurements, each optional in a step (None or non-finite skips it; H and R are picked per step
from the ones present):

* encoder position: ``H = [1, 0, 0]``, variance ``q²/12`` — the uniform quantisation noise of an encoder
  with resolution ``q`` (SI per increment);
* tachometer velocity: ``H = [0, 1, 0]``, variance ``tach_sigma²``;
* motor torque τ as an acceleration ``accel_per_torque·τ`` (``plant.torque_to_accel``, friction-free):
  ``H = [0, 0, 1]``, variance ``(torque_sigma·accel_per_torque)²``. Friction and the load make this a biased
  measure of the acceleration; the encoder corrects the low frequencies.

Innovation gating on the encoder: a sample whose normalised innovation ``|y|/√S`` exceeds ``gate_sigma`` is
rejected (counted, not used). A glitch of 1,000 increments is thousands of σ away and is dropped. So that a
*real* jump (the drive re-homed, the filter started at the wrong place) does not lock the filter out for
ever, after ``reaccept_after`` consecutive rejections the encoder is accepted again with the covariance reset
to the initial one widened by the innovation (``P = P0 + diag(y², 0, 0)``): a glitch shorter than that is
ignored, a step that persists is followed within ``reaccept_after`` cycles.

Steady state. With the same three measurements every cycle the filter is time-invariant and its covariance
converges to the solution of the discrete algebraic Riccati equation (scipy.linalg.solve_discrete_are): the
prior ``P⁻∞``, the gain ``K∞ = P⁻∞ Hᵀ (H P⁻∞ Hᵀ + R)⁻¹`` and the posterior ``P∞ = (I − K∞ H) P⁻∞``. Once
filterpy's covariance has reached ``P∞`` (relative 1e-4), a cycle with all three measurements accepted is the
same update computed with the constant gain in plain floats (``x⁻ = F x``, ``x = x⁻ + K∞ (z − H x⁻)``,
covariance unchanged) — 1 kHz on three axes then costs a few µs instead of filterpy's ~20 µs per step. Any
other cycle (a measurement missing, a gated encoder sample, a covariance reset) goes through filterpy, which
leaves the steady state until its covariance has converged again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import solve_discrete_are

RAIL_RESOLUTION = 0.025 / 4096
"""[m/increment] The rail's encoder: 4096 increments per motor revolution, 0.025 m screw pitch (issue 6)."""


@dataclass(frozen=True, slots=True)
class KalmanParams:
    """Noise model of one axis (SI: m or rad)."""

    dt: float = 0.001  # [s] gateway cycle
    position_resolution: float = RAIL_RESOLUTION  # [SI/increment]
    tach_sigma: float = 0.005  # [SI/s] tachometer noise (1σ)
    torque_sigma: float = 0.02  # [N·m] torque sensor noise (1σ)
    accel_per_torque: float = 1.0  # [SI/s² per N·m] plant.torque_to_accel(params)
    jerk_sigma: float = 10.0  # [SI/s³/√Hz] process noise: √(spectral density) of the white jerk
    gate_sigma: float = 5.0  # [-] encoder innovation gate
    reaccept_after: int = 10  # [cycles] consecutive rejections after which the encoder is trusted again
    initial_sigma: tuple[float, float, float] = (1e-4, 0.1, 1.0)  # [SI, SI/s, SI/s²] initial 1σ of the state

    def __post_init__(self) -> None:
        for name in ("dt", "position_resolution", "tach_sigma", "torque_sigma", "accel_per_torque", "jerk_sigma",
                     "gate_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if self.reaccept_after < 1:
            raise ValueError(f"reaccept_after must be >= 1, got {self.reaccept_after!r}")
        if len(self.initial_sigma) != 3 or not all(math.isfinite(s) and s > 0 for s in self.initial_sigma):
            raise ValueError(f"initial_sigma must be three finite numbers > 0, got {self.initial_sigma!r}")


class Estimate(NamedTuple):
    position: float
    velocity: float
    acceleration: float
    rejected: bool
    """This step's encoder sample was gated out."""


class AxisKalman:
    """Kalman filter of one axis; :meth:`step` once per cycle with whatever measurements arrived."""

    def __init__(self, p: KalmanParams, position: float = 0.0) -> None:
        self.p = p
        dt = p.dt
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        kf.Q = Q_continuous_white_noise(dim=3, dt=dt, spectral_density=p.jerk_sigma**2)
        self._p0 = np.diag(np.square(np.asarray(p.initial_sigma, dtype=float)))
        kf.x = np.array([[float(position)], [0.0], [0.0]])
        kf.P = self._p0.copy()
        self.kf = kf
        var = (p.position_resolution**2 / 12.0, p.tach_sigma**2, (p.torque_sigma * p.accel_per_torque) ** 2)
        self._var = var
        # H and R of every subset of (encoder, tachometer, torque), indexed by a 3-bit mask
        self._h: dict[int, npt.NDArray[np.float64]] = {}
        self._r: dict[int, npt.NDArray[np.float64]] = {}
        eye = np.eye(3)
        for mask in range(1, 8):
            rows = [i for i in range(3) if mask >> i & 1]
            self._h[mask] = eye[rows]
            self._r[mask] = np.diag([var[i] for i in rows])
        # steady state of the full measurement set (module docstring)
        h, r = self._h[7], self._r[7]
        prior = solve_discrete_are(kf.F.T, h.T, kf.Q, r)
        gain = prior @ h.T @ np.linalg.inv(h @ prior @ h.T + r)
        self._p_inf = (eye - gain @ h) @ prior
        self._k = tuple(tuple(float(v) for v in row) for row in gain)
        self._s0 = float(prior[0, 0]) + var[0]          # encoder innovation variance in steady state
        self._f = (dt, 0.5 * dt * dt)
        self.steady = False
        """The last step used the steady-state gain."""
        self.rejected = 0
        """Encoder samples gated out so far."""
        self.reaccepted = 0
        """Times the encoder was trusted again after ``reaccept_after`` consecutive rejections."""
        self._run = 0

    def step(self, position: float | None, velocity: float | None, torque: float | None) -> Estimate:
        """Predict one ``dt``, then update with the measurements present (None / non-finite = absent)."""
        if (self.steady and position is not None and velocity is not None and torque is not None
                and math.isfinite(position) and math.isfinite(velocity) and math.isfinite(torque)):
            est = self._steady_step(position, velocity, torque * self.p.accel_per_torque)
            if est is not None:
                return est
        self.steady = False
        kf = self.kf
        kf.predict()
        z: list[float] = []
        mask = 0
        gated = False
        if position is not None and math.isfinite(position):
            y = position - float(kf.x[0, 0])
            s = float(kf.P[0, 0]) + self._var[0]
            if y * y > self.p.gate_sigma**2 * s:
                self._run += 1
                if self._run >= self.p.reaccept_after:  # a real jump: trust the encoder again
                    kf.P = self._p0 + np.diag([y * y, 0.0, 0.0])
                    self._run = 0
                    self.reaccepted += 1
                    z.append(position)
                    mask |= 1
                else:
                    gated = True
                    self.rejected += 1
            else:
                self._run = 0
                z.append(position)
                mask |= 1
        if velocity is not None and math.isfinite(velocity):
            z.append(velocity)
            mask |= 2
        if torque is not None and math.isfinite(torque):
            z.append(torque * self.p.accel_per_torque)
            mask |= 4
        if mask:
            kf.update(np.array(z).reshape(-1, 1), R=self._r[mask], H=self._h[mask])
            if mask == 7 and np.allclose(kf.P, self._p_inf, rtol=1e-4, atol=0.0):
                kf.P = self._p_inf.copy()
                self.steady = True
        x = kf.x
        return Estimate(float(x[0, 0]), float(x[1, 0]), float(x[2, 0]), gated)

    def _steady_step(self, z0: float, z1: float, z2: float) -> Estimate | None:
        """The steady-state update (module docstring); None when the encoder sample must be gated (then the
        general path handles it)."""
        x = self.kf.x
        d1, d2 = self._f
        a = float(x[2, 0])
        v = float(x[1, 0]) + d1 * a
        p = float(x[0, 0]) + d1 * float(x[1, 0]) + d2 * a
        y0 = z0 - p
        if y0 * y0 > self.p.gate_sigma**2 * self._s0:
            return None
        self._run = 0
        y1, y2 = z1 - v, z2 - a
        k = self._k
        p += k[0][0] * y0 + k[0][1] * y1 + k[0][2] * y2
        v += k[1][0] * y0 + k[1][1] * y1 + k[1][2] * y2
        a += k[2][0] * y0 + k[2][1] * y1 + k[2][2] * y2
        x[0, 0], x[1, 0], x[2, 0] = p, v, a
        return Estimate(p, v, a, False)
