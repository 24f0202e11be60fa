"""Objective Motion Cueing Test (OMCT) for the surge axis: the frequency response from the vehicle's specific force
to the cabin's, through the real algorithm with its limits (pure: no files, no plotting).

The OMCT (ICAO 9625, 4th ed., Attachment F; Hosman & Advani, "Design and evaluation of the Objective Motion
Cueing Test and Criterion", The Aeronautical Journal 120, 2016) drives the motion system with sinusoids at twelve
frequencies, ω_k = 10^(k/5) rad/s for k = −5 … 6 (0.100 … 15.85 rad/s), and reports the gain and phase of the
simulator's specific force against the input. Here each frequency is one run of the algorithm from rest on
``A·sin(ωt)``: the first ``SETTLE_PERIODS`` periods (at least ``SETTLE_MIN_S``) let the washout's transient die,
the next ``MEASURE_PERIODS`` whole periods are projected on sin and cos (least squares at ω: exact for a linear
response). The amplitude keeps the run linear: ``A = min(A_MAX, SHARE·x_max·ω²)`` (the sine's own excursion A/ω²
is a share of the travel; the washout only reduces it), halved until the envelope no longer intervenes
(``envelope_limited`` stays 0), so the figure is the algorithm's, not its limiter's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.cueing import algorithms
from services.cueing.base import MotionLimits, specific_force

OMCT_FREQUENCIES_RADPS = tuple(10.0 ** (k / 5.0) for k in range(-5, 7))
"""The OMCT's twelve test frequencies [rad/s] (Hosman & Advani 2016, Table 1)."""
A_MAX = 1.0  # [m/s²] largest test amplitude
SHARE = 0.25  # [-] the input's own excursion A/ω² as a share of the travel
SETTLE_PERIODS = 3
SETTLE_MIN_S = 20.0  # [s] the washout's slowest pole (ωb ≈ 0.3 rad/s) has decayed by e⁻⁶ by then
MEASURE_PERIODS = 4
MAX_HALVINGS = 8


@dataclass(frozen=True, slots=True)
class OmctPoint:
    omega_radps: float
    amplitude_mps2: float
    gain: float  # [-] |f_sim| / |f_vehicle|
    phase_deg: float  # [°] of f_sim relative to the input (negative: lagging)
    limited: int  # envelope interventions in the run (0: linear)

    def as_dict(self) -> dict[str, float | int]:
        return {"omega_radps": self.omega_radps, "amplitude_mps2": self.amplitude_mps2, "gain": self.gain,
                "phase_deg": self.phase_deg, "limited": self.limited}


def fit_sine(y: np.ndarray, t: np.ndarray, omega: float) -> tuple[float, float]:
    """(amplitude, phase [rad]) of the component of ``y`` at ``omega``: y ≈ A·sin(ωt + φ), least squares."""
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t)])
    (s, c), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(math.hypot(s, c)), float(math.atan2(c, s))


def point(name: str, omega: float, limits: MotionLimits, dt: float, tilt: bool, params: Any = None) -> OmctPoint:
    """One OMCT frequency for algorithm ``name`` (``params``: its parameters, default its defaults for ``limits``)."""
    alg = algorithms.get(name)
    p = params if params is not None else algorithms.make_params(alg, limits=limits, dt=dt, tilt=tilt)
    period = 2 * math.pi / omega
    settle = max(SETTLE_PERIODS * period, SETTLE_MIN_S)
    n_settle = round(settle / dt)
    n_meas = round(MEASURE_PERIODS * period / dt)
    t = np.arange(n_settle + n_meas) * dt
    amp = min(A_MAX, SHARE * limits.position_m * omega * omega) if limits.position_m > 0 else A_MAX
    for _ in range(MAX_HALVINGS + 1):
        u = amp * np.sin(omega * t)
        cues, state = alg.run(u, p)
        limited = algorithms.state_figures(state).get("envelope_limited", 0)
        if limited == 0 or amp < 1e-3:
            break
        amp *= 0.5
    f_sim = specific_force(cues[:, 2], cues[:, 3])
    window = slice(n_settle, n_settle + n_meas)
    got, phase = fit_sine(f_sim[window], t[window], omega)
    ref, ref_phase = fit_sine(u[window], t[window], omega)
    dphi = math.degrees(math.remainder(phase - ref_phase, 2 * math.pi))
    return OmctPoint(omega, float(amp), got / ref if ref > 0 else 0.0, dphi if got > 1e-12 else 0.0, int(limited))


def omct(name: str, limits: MotionLimits, dt: float = 0.01, tilt: bool = False, params: Any = None
         ) -> list[OmctPoint]:
    """The surge OMCT of ``name``: one :class:`OmctPoint` per OMCT_FREQUENCIES_RADPS."""
    return [point(name, w, limits, dt, tilt, params) for w in OMCT_FREQUENCIES_RADPS]
