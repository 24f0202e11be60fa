"""Tuning of the 2nd-order washout (paper §III.A, eq. 23–30 and Fig. 8): closed-form peaks, admissible region.

The washout of eq. (23) maps the transitory acceleration ẍ_tr to the platform position x_p::

    X_p(s) / Ẍ_tr(s) = K / (s² + 2ζωn s + ωn²),     ζ > 1 (over-damped, "to eliminate false cues")

Write s_ = √(ζ² − 1) and the two real poles −p1, −p2 with::

    p1 = ωn (ζ − s_) = 1/τ1   (slow),     p2 = ωn (ζ + s_) = 1/τ2   (fast),     p1·p2 = ωn²,   p2 − p1 = 2 ωn s_

which are the paper's τ1,2 = (ζ ± s_)/ωn of eq. (25) (correct as printed).

Impulse response (eq. 24, corrected)
------------------------------------
Partial fractions give ``h(t) = K (e^{−p1 t} − e^{−p2 t}) / (p2 − p1) = K τ1 τ2/(τ1 − τ2) · (e^{−t/τ1} − e^{−t/τ2})``.
**Correction 1:** the printed eq. (24) has the prefactor K/(τ1 − τ2); the factor τ1·τ2 = 1/ωn² is missing (the
printed h has units K/s, while a position per unit velocity impulse has units K·s).

Each derivative h⁽ⁿ⁾ = K (−1)ⁿ (p1ⁿ e^{−p1 t} − p2ⁿ e^{−p2 t})/(p2 − p1) has exactly one interior extremum, where
p1ⁿ⁺¹ e^{−p1 t} = p2ⁿ⁺¹ e^{−p2 t}, i.e. at t_{n} = (n + 1)·t*, t* = ln(p2/p1)/(p2 − p1) = acosh(ζ)/(ωn s_).
With r = p1/p2 = (ζ − s_)² and 1 − r = 2 s_ (ζ − s_), the values simplify to::

    h(t*)    =  (K / ωn) · ξ            displacement peak (the platform's largest excursion)
    h'(2t*)  = −K · ξ²                  velocity extremum of the return to neutral (h'(0⁺) = K is the cue itself)
    h''(3t*) =  K ωn · ξ³               acceleration extremum braking the return (h''(0⁺) = −2ζωn K)

    ξ = (ζ − s_)^{ζ/s_} = exp[ζ/√(ζ²−1) · ln(ζ − √(ζ²−1))] = exp[−ζ·acosh(ζ)/√(ζ²−1)]     (eq. 29)

**Correction 2:** the printed eq. (26)–(28) read K ωn ξ, K ωn² ξ², K ωn³ ξ³: the power of ωn is wrong by two in
each (the correct pattern is K ωnⁿ⁻¹ ξⁿ⁺¹, n = 0, 1, 2), which is why their units do not match (m, m/s, m/s² per
m/s of impulse need K/ωn, K, K ωn). (27) and (28) are also printed with X_pmax on the left instead of Ẋ_pmax and
Ẍ_pmax. **Eq. (29) is correct** as printed (the exponent ζ/√(ζ²−1) is what the derivation gives; ξ → 1/e as
ζ → 1⁺ and ξ → 0 as ζ → ∞). tests/cueing/test_tuning.py checks all of it against scipy.signal.impulse.

Pulse response (the design input of ``minisim cueing tune``)
------------------------------------------------------------
Input ẍ_tr = A (u(t) − u(t − T)). With the step response S(t) = K/ωn² · [1 − (p2 e^{−p1 t} − p1 e^{−p2 t})/(p2 − p1)]
and superposition, during the pulse (0 ≤ t ≤ T) x = A S(t), v = A h(t), a = A h'(t); after it (t ≥ T), with
E_i(t) = e^{−p_i (t − T)} − e^{−p_i t}::

    x = A K (p2 E1 − p1 E2) / (ωn² (p2 − p1)),   v = A K (E2 − E1)/(p2 − p1),   a = A K (p1 E1 − p2 E2)/(p2 − p1)

Each of x, v, a has one stationary point after T, where pⁿ1 E1 = pⁿ2 E2 (n = 0, 1, 2: v, a, ȧ vanish), in
closed form::

    t_n = [ n ln(p2/p1) + ln(e^{p2 T} − 1) − ln(e^{p1 T} − 1) ] / (p2 − p1)      (→ (n + 1) t* as T → 0)

* t_0 = t_x: the displacement peak (x ≥ 0 throughout, since h ≥ 0 for ζ > 1: no overshoot).
* t_1 = t_v: the largest velocity of the return to neutral (v < 0 on (t_x, ∞)).
* t_2 = t_a: the largest acceleration braking that return (a > 0 on (t_v, ∞)).

Where the vestibular thresholds apply (decision)
------------------------------------------------
The motion the driver must not perceive is the **return phase**: after the displacement peak t_x the platform
moves back to neutral while the vehicle does nothing. The thresholds apply to

* the return velocity |v(t_v)| (largest speed on t ≥ t_x) ≤ v_s, and
* the return-braking acceleration a(t_a) (largest |a| on t ≥ t_v, the acceleration lobe that stops the
  returning platform at neutral) ≤ a_s.

Why: (1) as T → 0 (impulse A·T) these are exactly the corrected eq. (27)–(28), A·T·K ξ² and A·T·K ωn ξ³ — the
paper's criteria, which also take the interior extrema of the return and not the values at t = 0⁺; (2) the
cue phase (t < t_x: the onset A·K and its decay) is the intended cue and is meant to be felt; (3) the
acceleration just after the pulse ends, a(T⁺) = A (h'(T) − K) → −A·K for long pulses whatever ζ and ωn, is
the step of the vehicle's own release (same direction as the vehicle's change A → 0); a threshold on it would
admit only K·A < a_s, i.e. no cue at all, for any 2nd-order filter. The overall peaks (|x|, |v|, |a| over all
t) are reported too (:class:`PulsePeaks`), and the displacement limit P_max applies to the overall peak.

Friction condition (eq. 30) and its default f0
----------------------------------------------
2ζωn < f0, "f0: the proper friction of the actuation system" — the washout must be slower than the actuator's own
velocity damping per unit inertia, or "the simulation depends only on the actuator's parameters". Reading of the
appendix, the same as the platform model's (services/platform/plant.py): f_s1 = 0.0405 "N.m" is the screw-nut's
*Coulomb* torque — read as a viscous coefficient it would need 40 N·m at the paper's 3.95 m/s, three times what
the NX620 gives — and f_x1 the guide's viscous 0.1 N·s/m, f_a1 ≈ 0. The actuation's velocity damping is then, in
eq. (11)'s units, its mechanical f_1 plus the back-EMF of the voltage-driven DC actuator of eq. (1)–(3),
k_t·(2πN k_e/p)/R: f0 = (f_1 + k_t k_emf/R)/J_1 ≈ 129 s⁻¹, the inverse of the actuator's electromechanical time
constant (7.7 ms). So eq. (30) does not bind any washout of interest here (2ζωn ≤ 60 s⁻¹ on the default grid);
the region is bounded by perception instead (below). (Read as viscous, f_s1 gave f0 ≈ 9.4 s⁻¹, and the two
modules disagreed.) Under current control (the emulated drive) the back-EMF is compensated, and eq. (30) has
nothing left to act on.

Perception bounds the region (issue 14)
---------------------------------------
With the gain free, every (ζ, ωn) admits some small K, so Pmax and the return thresholds alone rule nothing out.
Two more conditions do, both about the same design pulse:

* **the onset is perceived**: the otolith model's response to the platform's acceleration must reach the
  perception threshold K_o·a_s (the model's static gain times 0.17 m/s², services/cueing/evaluate.thresholds):
  K ≥ K_min(ζ, ωn). A fast washout gives a brief cue the otolith hardly registers, so K_min grows with ωn;
* **the platform is back before the next manoeuvre**: within ``return_time`` after the pulse, |x| ≤ 5 % of its
  peak (default 5 s, the shortest quiet phase between two manoeuvres of the platoon trace, maneuvers.PLATOON_PHASES).
  A slow washout (small ωn, large ζ) is ruled out.

A point is admissible when K_min ≤ K_max (and eq. 30 holds); :func:`choose` takes the point with the widest band of
gains, max K_max/K_min, and the gain in the middle of that band, √(K_min·K_max) — interior both in (ζ, ωn) and in
K, so neither the perception of the onset nor the return's thresholds sits on its limit. :func:`verify` checks
every admissible point at that gain by simulating the classical core (services/cueing/classical.py with ωb = 0,
which is eq. 23 itself) on the design pulse.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from services.cueing import classical
from services.cueing.base import MotionLimits
from services.cueing.lti import FloatArray
from services.cueing.maneuvers import PLATOON_PHASES
from services.cueing.vestibular import SPECIFIC_FORCE_THRESHOLD, OtolithParams, Vestibular
from services.platform.params import RailParams

__all__ = [
    "A_THRESHOLD",
    "DEFAULT_OMEGAS",
    "DEFAULT_ZETAS",
    "FRICTION_F0",
    "V_THRESHOLD",
    "ImpulseExtrema",
    "PulsePeaks",
    "admissible_region",
    "choose",
    "impulse_extrema",
    "impulse_peaks",
    "impulse_response",
    "k_max",
    "pulse_peaks",
    "pulse_response",
    "xi",
]

# --- defaults -------------------------------------------------------------------------------------------------

A_THRESHOLD = SPECIFIC_FORCE_THRESHOLD
"""[m/s²] a_s: surge specific-force threshold, 0.17 m/s² (Reid & Nahon 1985, UTIAS 296, Table 2.1)."""


def _velocity_threshold() -> float:
    # The otolith model (Telban & Cardullo 2005 eq. 2.2, vestibular.OtolithParams) is, above 1/τS, an
    # integrator: f̂ ≈ K τa/(τL τS) · ∫f dt — a quick change of velocity Δv is perceived as f̂ = K τa/(τL τS)·Δv.
    # A sustained force at the threshold a_s is perceived as f̂ = K·a_s. Equating the two: the smallest
    # perceivable quick velocity change is Δv_s = a_s·τL·τS/τa ≈ 0.17·5.33·0.66/13.2 ≈ 0.045 m/s.
    # It is conservative for the return phase (built up slowly, where the otolith responds less).
    o = OtolithParams()
    return SPECIFIC_FORCE_THRESHOLD * o.tau_L * o.tau_S / o.tau_a


V_THRESHOLD = _velocity_threshold()
"""[m/s] v_s ≈ 0.045 m/s, derived from a_s and the otolith model (see :func:`_velocity_threshold`)."""


def friction_f0(rail: RailParams | None = None) -> float:
    """f0 of eq. (30) [1/s]: the actuation's velocity damping over its inertia, (f_1 + k_t·k_emf/R)/J_1 (eq. 11, 12)
    for the rail's parameters (services/platform/params.RailParams, the appendix's values by default)."""
    r = rail or RailParams()
    return (r.viscous + r.k_t * r.emf / r.R) / r.inertia


FRICTION_F0 = friction_f0()
"""[1/s] f0 of eq. (30) with the appendix's parameters ≈ 129 s⁻¹ (module docstring)."""

RETURN_TIME_S = min(d for (d, a), (_, prev) in zip(PLATOON_PHASES[1:], PLATOON_PHASES[:-1], strict=True)
                    if a == 0.0 and prev != 0.0)
"""[s] the platform is back (within RETURN_FRACTION of its peak) this long after the design pulse: the shortest
quiet phase after a manoeuvre of the platoon trace (5 s)."""
RETURN_FRACTION = 0.05  # [-] "back": |x| within 5 % of the pulse's peak displacement

DEFAULT_ZETAS: tuple[float, ...] = tuple(float(z) for z in np.round(np.linspace(1.05, 8.0, 140), 6))
"""ζ grid, (1, 8]: over-damped as eq. (24) requires; beyond 8 no point keeps its return time."""
DEFAULT_OMEGAS: tuple[float, ...] = tuple(float(w) for w in np.round(np.linspace(0.1, 10.0, 100), 6))
"""ωn grid [rad/s], 0.1–10 (Fig. 8's range)."""


# --- impulse response -----------------------------------------------------------------------------------------


def _poles(zeta: float, omega_n: float) -> tuple[float, float]:
    if not (math.isfinite(zeta) and zeta > 1.0):
        raise ValueError(f"zeta must be > 1 (over-damped, eq. 24), got {zeta!r}")
    if not (math.isfinite(omega_n) and omega_n > 0.0):
        raise ValueError(f"omega_n must be > 0, got {omega_n!r}")
    s_ = math.sqrt(zeta * zeta - 1.0)
    return omega_n / (zeta + s_), omega_n * (zeta + s_)  # p1 = ωn(ζ − s_) written without cancellation


def xi(zeta: float) -> float:
    """ξ of eq. (29) = exp[ζ/√(ζ²−1) · ln(ζ − √(ζ²−1))], computed as exp(−ζ acosh ζ / √(ζ²−1))."""
    if not zeta > 1.0:
        raise ValueError(f"zeta must be > 1, got {zeta!r}")
    return math.exp(-zeta * math.acosh(zeta) / math.sqrt(zeta * zeta - 1.0))


def impulse_response(t: FloatArray, k: float, zeta: float, omega_n: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """h, h', h'' of eq. (24) (corrected) at times ``t`` ≥ 0 (h'' without the Dirac at t = 0)."""
    p1, p2 = _poles(zeta, omega_n)
    t = np.asarray(t, float)
    e1, e2 = np.exp(-p1 * t), np.exp(-p2 * t)
    c = k / (p2 - p1)
    return c * (e1 - e2), c * (p2 * e2 - p1 * e1), c * (p1 * p1 * e1 - p2 * p2 * e2)


@dataclass(frozen=True, slots=True)
class ImpulseExtrema:
    """The interior extrema of h, h', h'' (corrected eq. 26–28) and their times, for a unit impulse."""

    t_position: float  # [s] t* = ln(p2/p1)/(p2 − p1)
    position: float  # [m per m/s] K ξ / ωn        (printed eq. 26: K ωn ξ)
    t_velocity: float  # [s] 2 t*
    velocity: float  # [m/s per m/s] −K ξ²          (printed eq. 27: K ωn² ξ²)
    t_acceleration: float  # [s] 3 t*
    acceleration: float  # [m/s² per m/s] K ωn ξ³    (printed eq. 28: K ωn³ ξ³)


def impulse_extrema(k: float, zeta: float, omega_n: float) -> ImpulseExtrema:
    p1, p2 = _poles(zeta, omega_n)
    t_star = math.log(p2 / p1) / (p2 - p1)
    x = xi(zeta)
    return ImpulseExtrema(t_star, k * x / omega_n, 2 * t_star, -k * x * x, 3 * t_star, k * omega_n * x**3)


def impulse_peaks(k: float, zeta: float, omega_n: float) -> tuple[float, float, float]:
    """(|x|max, |v|max, |a|max) of the unit-impulse response over t > 0.

    |x|max = |K| ξ/ωn at t* (corrected eq. 26). |v| and |a| are largest at t = 0⁺: h'(0⁺) = K and
    h''(0⁺) = −2ζωn K (both exceed the return-phase extrema K ξ² and K ωn ξ³ of :func:`impulse_extrema`,
    since ξ < 1 and 2ζ > 1 > ξ³); the Dirac K·δ(t) in ẍ is excluded.
    """
    _poles(zeta, omega_n)
    ak = abs(k)
    return ak * xi(zeta) / omega_n, ak, 2 * zeta * omega_n * ak


# --- pulse response -------------------------------------------------------------------------------------------


def _log_expm1(z: float) -> float:
    """ln(e^z − 1) for z > 0 without overflow."""
    return z + math.log1p(-math.exp(-z)) if z > 30.0 else math.log(math.expm1(z))


def pulse_response(t: FloatArray, k: float, zeta: float, omega_n: float, accel: float, duration: float
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """x, v, a of eq. (23) for the input accel·(u(t) − u(t − duration)), closed form (a right-continuous at T)."""
    p1, p2 = _poles(zeta, omega_n)
    t = np.asarray(t, float)
    c = accel * k / (p2 - p1)
    w2 = omega_n * omega_n
    during = t < duration
    tp = np.where(during, t, duration)
    e1, e2 = np.exp(-p1 * tp), np.exp(-p2 * tp)
    x_in = c / w2 * ((p2 - p1) - (p2 * e1 - p1 * e2))
    v_in = c * (e1 - e2)
    a_in = c * (p2 * e2 - p1 * e1)
    tr = np.maximum(t - duration, 0.0)
    f1 = np.exp(-p1 * tr) - np.exp(-p1 * np.maximum(t, duration))
    f2 = np.exp(-p2 * tr) - np.exp(-p2 * np.maximum(t, duration))
    x_out = c / w2 * (p2 * f1 - p1 * f2)
    v_out = c * (f2 - f1)
    a_out = c * (p1 * f1 - p2 * f2)
    return (np.where(during, x_in, x_out), np.where(during, v_in, v_out), np.where(during, a_in, a_out))


@dataclass(frozen=True, slots=True)
class PulsePeaks:
    """Peaks of the response to accel·(u(t) − u(t − duration)) (absolute values, SI)."""

    position: float  # [m] max |x| over all t (at t_position, after the pulse)
    velocity: float  # [m/s] max |v| over all t
    acceleration: float  # [m/s²] max |a| over all t (including the jump at the end of the pulse)
    t_position: float  # [s] t_x, start of the return phase
    return_velocity: float  # [m/s] |v(t_v)|: largest speed of the return to neutral (t ≥ t_x), vs v_s
    t_return_velocity: float  # [s] t_v
    return_acceleration: float  # [m/s²] |a(t_a)|: largest acceleration braking the return (t ≥ t_v), vs a_s
    t_return_acceleration: float  # [s] t_a


def _unit_pulse(zeta: float, omega_n: float, duration: float) -> PulsePeaks:
    """Peaks for K = 1, accel = 1 (everything scales with |K·accel|)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0, got {duration!r}")
    p1, p2 = _poles(zeta, omega_n)
    dp = p2 - p1
    big_t = duration
    l1, l2 = _log_expm1(p1 * big_t), _log_expm1(p2 * big_t)
    lr = math.log(p2 / p1)
    t_n = [max((n * lr + l2 - l1) / dp, big_t) for n in range(3)]  # stationary points after T

    def after(t: float) -> tuple[float, float, float]:
        f1 = math.exp(-p1 * (t - big_t)) - math.exp(-p1 * t)
        f2 = math.exp(-p2 * (t - big_t)) - math.exp(-p2 * t)
        return (p2 * f1 - p1 * f2) / (omega_n * omega_n * dp), (f2 - f1) / dp, (p1 * f1 - p2 * f2) / dp

    def during(t: float) -> tuple[float, float]:  # v = h(t), a = h'(t) for K = 1
        e1, e2 = math.exp(-p1 * t), math.exp(-p2 * t)
        return (e1 - e2) / dp, (p2 * e2 - p1 * e1) / dp

    t_star = lr / dp
    x_peak = after(t_n[0])[0]
    v_ret = abs(after(t_n[1])[1])
    a_ret = abs(after(t_n[2])[2])
    v_in = during(min(t_star, big_t))[0]  # h rises until t*, then falls
    a_in_min = during(min(2 * t_star, big_t))[1]  # h' falls from 1 to its minimum at 2t*
    a_end = during(big_t)[1] - 1.0  # a(T⁺) = h'(T) − K: the release of the pulse
    return PulsePeaks(
        position=x_peak,
        velocity=max(v_in, v_ret),
        acceleration=max(1.0, abs(a_in_min), abs(a_end), a_ret),
        t_position=t_n[0],
        return_velocity=v_ret,
        t_return_velocity=t_n[1],
        return_acceleration=a_ret,
        t_return_acceleration=t_n[2],
    )


def pulse_peaks(k: float, zeta: float, omega_n: float, accel: float, duration: float) -> PulsePeaks:
    """Closed-form peaks of eq. (23)'s response to the pulse accel·(u(t) − u(t − duration)) (module docstring)."""
    u = _unit_pulse(zeta, omega_n, duration)
    s = abs(k * accel)
    return PulsePeaks(s * u.position, s * u.velocity, s * u.acceleration, u.t_position, s * u.return_velocity,
                      u.t_return_velocity, s * u.return_acceleration, u.t_return_acceleration)


def k_max(zeta: float, omega_n: float, *, pmax: float, accel: float, duration: float,
          v_threshold: float = V_THRESHOLD, a_threshold: float = A_THRESHOLD, k_limit: float = 1.0) -> float:
    """Largest K with peak |x| ≤ pmax, return velocity ≤ v_threshold, return-braking acceleration ≤ a_threshold.

    All peaks are linear in K, so K_max = min(pmax/x̂, v_s/v̂_ret, a_s/â_ret, k_limit) with x̂… the peaks at
    K = 1. ``k_limit`` (default 1) caps the gain: K > 1 would cue more than the vehicle does. 0.0 if none.
    """
    if accel == 0:
        return max(k_limit, 0.0)
    u = _unit_pulse(zeta, omega_n, duration)
    a = abs(accel)
    cands = [k_limit, pmax / (a * u.position), v_threshold / (a * u.return_velocity),
             a_threshold / (a * u.return_acceleration)]
    k = min(cands)
    return k if k > 0 and math.isfinite(k) else 0.0


@dataclass(frozen=True, slots=True)
class Admissible:
    """One admissible point of Fig. 8 for the design pulse: the band of gains [k_min, k_max] it allows."""

    zeta: float
    omega_n: float  # [rad/s]
    k_min: float  # [-] smallest gain whose onset the otolith perceives
    k_max: float  # [-] largest gain within Pmax and the return thresholds (and k_limit)
    return_s: float  # [s] after the pulse until |x| ≤ RETURN_FRACTION of its peak

    @property
    def band(self) -> float:
        """k_max / k_min (≥ 1): how much room the point leaves between the two perception limits."""
        return self.k_max / self.k_min

    @property
    def k(self) -> float:
        """The gain in the middle of the band (geometric): √(k_min·k_max)."""
        return math.sqrt(self.k_min * self.k_max)


def return_time(zeta: float, omega_n: float, duration: float, fraction: float = RETURN_FRACTION) -> float:
    """[s] from the end of the pulse until |x| ≤ ``fraction`` × its peak (scale-free: K and the amplitude cancel).
    After its peak x decreases monotonically to 0 (module docstring), so a bisection on the closed form finds it."""
    u = _unit_pulse(zeta, omega_n, duration)
    p1, p2 = _poles(zeta, omega_n)
    dp, big_t, w2 = p2 - p1, duration, omega_n * omega_n

    def x(t: float) -> float:
        f1 = math.exp(-p1 * (t - big_t)) - math.exp(-p1 * t)
        f2 = math.exp(-p2 * (t - big_t)) - math.exp(-p2 * t)
        return (p2 * f1 - p1 * f2) / (w2 * dp)

    target = fraction * u.position
    lo, hi = u.t_position, u.t_position + 1.0 / p1
    while x(hi) > target:
        lo, hi = hi, hi + 1.0 / p1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if x(mid) > target else (lo, mid)
    return hi - big_t


PERCEPTION_DT = 0.01  # [s] sample period of the otolith model for the onset's perception


def perceived_onset(zeta: float, omega_n: float, accel: float, duration: float) -> float:
    """Peak of the otolith model's response (Telban & Cardullo 2005, vestibular.py) to the platform's acceleration
    for the design pulse at K = 1, in the direction of the cue (perceived units; scales with K)."""
    # the cue is the acceleration's first lobe (it turns negative at 2t* < duration, or when the pulse ends) and the
    # otolith lags it by ~τS = 0.66 s: its peak comes within 3 s of the end of the lobe
    # the mean acceleration over each sample, Δv/dt (exact from the closed-form v): the first lobe lasts ~1/p2, a few
    # samples for a fast washout, and point values of it would overstate the cue
    t = np.arange(0.0, duration + 3.0 + PERCEPTION_DT, PERCEPTION_DT)
    _, v, _ = pulse_response(t, 1.0, zeta, omega_n, accel, duration)
    perceived, _ = _vestibular(PERCEPTION_DT).perceive_force(np.diff(v) / PERCEPTION_DT)
    return float(np.max(perceived * math.copysign(1.0, accel))) if accel else 0.0


@lru_cache(maxsize=8)
def _vestibular(dt: float) -> Vestibular:
    return Vestibular.at(dt)


def perceived_threshold() -> float:
    """The otolith model's output for a just-perceptible specific force: K_o·a_s (evaluate.thresholds)."""
    return OtolithParams().K * A_THRESHOLD


def admissible_region(*, pmax: float, accel: float, duration: float, v_threshold: float = V_THRESHOLD,
                      a_threshold: float = A_THRESHOLD, friction: float = FRICTION_F0,
                      return_time_s: float = RETURN_TIME_S, zetas: Iterable[float] = DEFAULT_ZETAS,
                      omegas: Iterable[float] = DEFAULT_OMEGAS, k_limit: float = 1.0) -> list[Admissible]:
    """Fig. 8's shaded region: the grid's (ζ, ωn) with ζ > 1, 2ζωn < friction (eq. 30), the platform back within
    ``return_time_s`` and a gain band k_min ≤ k_max (the onset perceived, Pmax and the return's thresholds kept)."""
    out: list[Admissible] = []
    ws = [float(w) for w in omegas]
    thr = perceived_threshold()
    for z in zetas:
        z = float(z)
        if not z > 1.0:
            continue
        for w in ws:
            if not (w > 0 and 2 * z * w < friction):
                continue
            ret = return_time(z, w, duration)
            if ret > return_time_s:
                continue
            k_hi = k_max(z, w, pmax=pmax, accel=accel, duration=duration, v_threshold=v_threshold,
                         a_threshold=a_threshold, k_limit=k_limit)
            onset = perceived_onset(z, w, accel, duration)
            if k_hi <= 0 or onset <= 0:
                continue
            k_lo = thr / onset
            if k_lo <= k_hi:
                out.append(Admissible(z, w, k_lo, k_hi, ret))
    return out


CHOICE_MARGIN = 0.9  # [-] the chosen point keeps 10 % of the return time and of eq. (30) in hand


def choose(region: Sequence[Admissible], *, return_time_s: float = RETURN_TIME_S, friction: float = FRICTION_F0,
           margin: float = CHOICE_MARGIN, rtol: float = 1e-9) -> Admissible:
    """The point with the widest gain band (max k_max/k_min; use its :attr:`Admissible.k`) among those within
    ``margin`` of the return time and of eq. (30) (all of them if none is); ties (within ``rtol``) → the smaller ωn,
    then the smaller ζ."""
    if not region:
        raise ValueError("empty admissible region: relax pmax, the thresholds, the return time or the friction bound")
    inner = [r for r in region if r.return_s <= margin * return_time_s and 2 * r.zeta * r.omega_n < margin * friction]
    pool = inner or list(region)
    best = max(r.band for r in pool)
    tied = [r for r in pool if r.band >= best * (1 - rtol)]
    return min(tied, key=lambda r: (r.omega_n, r.zeta))


def on_grid_edge(point: Admissible, zetas: Sequence[float] = DEFAULT_ZETAS,
                 omegas: Sequence[float] = DEFAULT_OMEGAS) -> bool:
    """Is the point on the border of the grid searched (then the grid, not the constraints, bounded the choice)?"""
    return point.zeta in (min(zetas), max(zetas)) or point.omega_n in (min(omegas), max(omegas))


@dataclass(frozen=True, slots=True)
class Verification:
    """The classical core simulated at one point and gain on the design pulse (SI)."""

    peak_position: float
    return_velocity: float
    return_acceleration: float
    perceived_onset: float
    back_after_s: float
    ok: bool


def verify(point: Admissible, k: float, *, pmax: float, accel: float, duration: float,
           v_threshold: float = V_THRESHOLD, a_threshold: float = A_THRESHOLD, return_time_s: float = RETURN_TIME_S,
           dt: float = 0.002, rtol: float = 1e-3) -> Verification:
    """Simulate services/cueing/classical.py (ωb = 0: eq. 23, limits out of the way) on the design pulse at gain
    ``k`` and check Pmax, the return's velocity and acceleration thresholds, the return time and the onset's
    perception (each within ``rtol`` for the discretisation)."""
    wide = MotionLimits(1e9, 1e9, 1e9, 0.0, 0.0)
    p = classical.ClassicalParams(dt=dt, limits=wide, K=k, omega_n=point.omega_n, zeta=point.zeta, omega_b=0.0)
    n_on = round(duration / dt)
    u = np.concatenate((np.full(n_on, accel), np.zeros(round((return_time_s + 10.0) / dt))))
    cues, _ = classical.run(u, p)
    x, v, a = cues[:, 0], cues[:, 1], cues[:, 2]
    ix = int(np.argmax(np.abs(x)))
    iv = ix + int(np.argmax(np.abs(v[ix:])))
    peak = float(np.abs(x[ix]))
    ret_v, ret_a = float(np.abs(v[iv])), float(np.max(np.abs(a[iv:])))
    back = np.flatnonzero(np.abs(x[ix:]) <= RETURN_FRACTION * peak)
    back_s = float((ix + back[0]) * dt - duration) if back.size else math.inf
    coarse = max(1, round(PERCEPTION_DT / dt))
    vc = np.concatenate(([0.0], v[coarse - 1::coarse]))  # at rest before, then the end of each coarse sample
    perceived, _ = _vestibular(dt * coarse).perceive_force(np.diff(vc) / (dt * coarse))
    onset = float(np.max(perceived * math.copysign(1.0, accel)))
    ok = (peak <= pmax * (1 + rtol) and ret_v <= v_threshold * (1 + rtol) and ret_a <= a_threshold * (1 + rtol)
          and back_s <= return_time_s * (1 + rtol) + dt and onset >= perceived_threshold() * (1 - rtol))
    return Verification(peak, ret_v, ret_a, onset, back_s, ok)
