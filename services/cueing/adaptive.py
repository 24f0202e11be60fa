"""Adaptive washout (paper §III.C, eq. 33–36): Parrish, Dieudonne & Martin 1975 / Reid & Nahon 1985.

The filter (eq. 33) drives the platform state (x_s, ẋ_s) directly from the vehicle's specific force u = ẍ_v::

    ẍ_s = K u − 2ζωn ẋ_s − ωn² x_s                                                            (33)

i.e. x_s/u = K/(s² + 2ζωn s + ωn²), the 2nd-order washout of eq. (23) — but with K, ζ, ωn adapted on line
by steepest descent (eq. 35–36, and the same for ωn) on the instantaneous cost::

    J = ½ [ w_a (u − f_s)² + w_v ẋ_s² + w_x x_s² + w_K (K − K0)² + w_ζ (ζ − ζ0)² + w_ωn (ωn − ωn0)² ]      (34)

where f_s = ẍ_s (+ g·sin θ when the tilt channel is on: the specific force the driver actually gets).
**Correction:** the printed eq. (34) has ``w_v`` on both ẋ_s² and x_s²; the position weight is w_x (Parrish et
al. 1975 and Reid & Nahon 1985 weight velocity and displacement separately), so both are parameters here.

Steepest descent (eq. 35–36)::  K̇ = −γ_K ∂J/∂K,  ζ̇ = −γ_ζ ∂J/∂ζ,  ω̇n = −γ_ωn ∂J/∂ωn, with::

    ∂J/∂p = −w_a (u − f_s) ∂ẍ_s/∂p + w_v ẋ_s ∂ẋ_s/∂p + w_x x_s ∂x_s/∂p + w_p (p − p0),    p ∈ {K, ζ, ωn}

Sensitivity equations (Reid & Nahon 1985, UTIAS Report 296, the adaptive algorithms' "sensitivity
equations")
------------------------------------------------------------------------------------------------------------
Let σ_p = ∂x_s/∂p (so σ̇_p = ∂ẋ_s/∂p, σ̈_p = ∂ẍ_s/∂p). Differentiating eq. (33) with respect to each parameter,
treating the parameters as constant over the differentiation (the usual MIT-rule approximation: adaptation
is slow compared with the filter)::

    ∂/∂K :   σ̈_K = u                          − 2ζωn σ̇_K − ωn² σ_K
    ∂/∂ζ :   σ̈_ζ = −2ωn ẋ_s                   − 2ζωn σ̇_ζ − ωn² σ_ζ
    ∂/∂ωn:   σ̈_ω = −2ζ ẋ_s − 2ωn x_s          − 2ζωn σ̇_ω − ωn² σ_ω

Each is eq. (33) itself (same poles, hence stable whenever the filter is) driven by its own forcing term.
Six sensitivity states (σ_p, σ̇_p) plus the filter's two; ∂ẍ_s/∂p is σ̈_p.

Discretisation (fixed step dt, stable at 100 Hz and 1 kHz — any dt)
-----------------------------------------------------------------
*Filter.* Implicit midpoint rule on (x_s, ẋ_s) with the input held over the sample. It is exactly the
envelope's constant-acceleration kinematics, with the acceleration evaluated at the mid-step state::

    a = K u − 2ζωn v_m − ωn² x_m,   v_m = v + a dt/2,   x_m = x + v dt/2 + a dt²/4
    ⇒ a = [K u − 2ζωn v − ωn² (x + v dt/2)] / (1 + ζωn dt + ωn² dt²/4)
    v' = v + a dt,   x' = x + v dt + a dt²/2   (= x + dt·v_m)

For frozen parameters this is the trapezoidal (Tustin) map of eq. (33): A-stable — |eigenvalues| < 1 for every
dt > 0, ζ > 0, ωn > 0 — and 2nd-order accurate (tests/cueing/test_adaptive.py checks the spectral radius at
100 Hz and 1 kHz and over dt·ωn up to 100, and the match with the continuous filter). So the reference handed
to the envelope is (x', v', a), self-consistent by construction: envelope_run's fast path applies.
*Sensitivities.* The same scheme on each σ_p with its forcing evaluated at the mid-step state (x_m, v_m).
This is exactly the derivative of the discrete filter step with respect to p, so the gradient below is the
exact gradient of the discrete per-sample cost (given the history).
*Parameters.* Eq. (35)–(36) are integrated by a linearly implicit (Rosenbrock–Euler) step with the Gauss–Newton
diagonal of ∂²J/∂p², H_p = w_a (∂a/∂p)² + w_v (∂v'/∂p)² + w_x (∂x'/∂p)² + w_p::

    p ← clip( p − γ_p dt ∂J/∂p / (1 + γ_p dt H_p),  p_min, p_max )

which tends to eq. (35) as dt → 0 and, unlike explicit Euler, cannot overshoot the minimum of the local
quadratic model whatever γ_p dt H_p (explicit Euler diverges for γ dt H > 2 — e.g. w_a (∂a/∂K)² ≈ w_a u²
is 100 for a 1 g input).
*Bounds.* K ∈ [K_min, K_max], ζ ∈ [ζ_min, ζ_max], ωn ∈ [ωn_min, ωn_max] with ζ_min, ωn_min > 0: every frozen
filter is then asymptotically stable, and the discrete one too (A-stability), so adaptation cannot drive it
unstable; the parameter states are bounded by construction.

Tilt (only with ``p.tilt``)
---------------------------
A first-order low-pass of K_tilt·u (time constant 1/ω_lp, backward Euler) sets a target θ_t = asin(f_lp/g)
(clipped to the tilt limit); the tilt follows it through a rate limiter at ``tilt_rate_max`` (below the
3 °/s threshold, Groen & Bles 2004). The tilt's g·sin θ enters the acceleration error of eq. (34), so the
adaptation sees the cue the tilt already delivers (Parrish et al.'s coordinated washout does the same);
eq. (33)'s input stays u. Reference tilt and rate are 0 when ``p.tilt`` is False.

Order of operations in one sample: guard the input (hold last valid, count), advance the filter and the
sensitivities with the current parameters, tilt, gradient of J at the end of the sample, parameter update
(used from the next sample), then the envelope (base.envelope_step / envelope_run), which guarantees every
limit for any reference. ``step`` and ``run`` execute the same kernel (:func:`_kernel`), so a loop of step,
run, and run over two halves agree to the envelope's 1e-9.

Defaults
--------
K0, ζ0, ωn0 = 0.6, 1.1, 2.5 rad/s: those of the classical filter (classical.py, after DESIGN.md), so that the
paper's comparison "classical and adaptive perform close" (§IV.A, Figs. 14, 18, 21) starts from the same
filter. Reid & Nahon 1985 and Parrish et al. 1975 give their weights for aircraft simulators with metres of
travel; their *structure* is kept (unit weight on the acceleration error, displacement and velocity weights
that make ~0.3 m or ~0.3 m/s cost as much as a 1 m/s² cue error, small parameter-deviation weights that pull
the parameters back to nominal), and the values were sized on this rail by simulation: the −3 m/s², 3 s
braking pulse gives a peak |x| of 0.23 m (fixed eq. 33 with K0, ζ0, ωn0: 0.28 m), within the ±0.6 m default
rail and the L-Off ±0.30 m condition without touching the envelope, with an acceleration cue within 0.08 m/s² RMS
of the fixed filter's; K adapts within [0.25, 0.66], ζ within [1.07, 1.20], ωn within [2.47, 2.63] rad/s. The
rates γ = 0.1 keep the adaptation gentle: γ = 1 drives K to its bound within the pulse and moves the cue
0.2 m/s² RMS away from the fixed filter for no gain in cost (tests/cueing/test_adaptive.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from services.common.physics import G
from services.cueing.base import (
    CUE_COLUMNS,
    Cue,
    EnvelopeParams,
    EnvelopeState,
    MotionLimits,
    envelope_run,
    envelope_step,
    guard,
    guard_array,
)
from services.cueing.lti import FloatArray
from services.cueing.vestibular import TILT_RATE_THRESHOLD

__all__ = ["CUE_COLUMNS", "AdaptiveParams", "AdaptiveState", "initial_state", "run", "step"]


@dataclass(frozen=True, slots=True)
class AdaptiveParams:
    """Adaptive washout parameters (SI); eq. numbers of the paper (§III.C)."""

    dt: float = 0.01  # [s] sample period
    tilt: bool = False  # tilt coordination on (only for a platform/seat with a pitch degree of freedom)
    limits: MotionLimits = field(default_factory=MotionLimits)
    # --- nominal (initial) filter, eq. (33)–(34): K0, ζ0, ωn0 = the classical defaults ---
    K0: float = 0.6  # [-] nominal gain
    zeta0: float = 1.1  # [-] nominal damping (over-damped, eq. 24)
    omega_n0: float = 2.5  # [rad/s] nominal natural frequency
    # --- bounds on the adapted parameters (stability: zeta_min > 0, omega_n_min > 0) ---
    K_min: float = 0.1  # [-] keep some onset cue
    K_max: float = 1.0  # [-] never cue more than the vehicle
    zeta_min: float = 1.0  # [-] critically damped at least: no overshoot, no false return cue (eq. 24)
    zeta_max: float = 3.0  # [-]
    omega_n_min: float = 1.0  # [rad/s] a lower cut-off would need more travel than the rail has
    omega_n_max: float = 6.0  # [rad/s]
    # --- weights of the cost, eq. (34) (w_x: the printed eq. writes w_v twice) ---
    w_a: float = 1.0  # [1/(m/s²)²] specific-force error (reference weight)
    w_v: float = 10.0  # [1/(m/s)²] platform velocity: 0.32 m/s costs as much as a 1 m/s² error
    w_x: float = 10.0  # [1/m²] platform displacement: 0.32 m costs as much as a 1 m/s² error
    w_K: float = 1.0  # [-] pull back to K0
    w_zeta: float = 1.0  # [-] pull back to ζ0
    w_omega_n: float = 0.1  # [s²/rad²] pull back to ωn0
    # --- adaptation rates, eq. (35)–(36) ---
    gamma_K: float = 0.1  # [p²/(cost·s)] eq. (35)
    gamma_zeta: float = 0.1  # eq. (36)
    gamma_omega_n: float = 0.1  # the same for ωn
    # --- tilt coordination (only when tilt is True) ---
    K_tilt: float = 0.8  # [-] low-pass channel gain (as the classical filter's: classical.ClassicalParams)
    omega_lp: float = 30.0  # [rad/s] low-pass corner (first order): road vibration only, as the classical's
    tilt_rate_max: float = 0.9 * TILT_RATE_THRESHOLD  # [rad/s] 2.7 °/s < 3 °/s (Groen & Bles 2004)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {self.dt!r}")
        for name in ("K0", "zeta0", "omega_n0", "K_min", "K_max", "zeta_min", "zeta_max", "omega_n_min",
                     "omega_n_max", "w_a", "w_v", "w_x", "w_K", "w_zeta", "w_omega_n", "gamma_K", "gamma_zeta",
                     "gamma_omega_n", "K_tilt", "omega_lp", "tilt_rate_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (self.zeta_min > 0 and self.omega_n_min > 0 and self.omega_lp > 0):
            raise ValueError("zeta_min, omega_n_min and omega_lp must be > 0 (stability of eq. 33)")
        for p, lo, hi in (("K0", "K_min", "K_max"), ("zeta0", "zeta_min", "zeta_max"),
                          ("omega_n0", "omega_n_min", "omega_n_max")):
            if not getattr(self, lo) <= getattr(self, p) <= getattr(self, hi):
                raise ValueError(f"need {lo} <= {p} <= {hi}")


class AdaptiveState(NamedTuple):
    x: float  # [m] filter position x_s = reference position (end of the last sample)
    v: float  # [m/s] filter velocity ẋ_s
    K: float  # [-] adapted gain
    zeta: float  # [-] adapted damping
    omega_n: float  # [rad/s] adapted natural frequency
    sens: tuple[float, float, float, float, float, float]  # (σ_K, σ̇_K, σ_ζ, σ̇_ζ, σ_ω, σ̇_ω)
    f_lp: float  # [m/s²] tilt low-pass state
    tilt: float  # [rad] reference tilt (rate limiter state)
    env: EnvelopeState
    last_input: float  # [m/s²] last valid input (held on non-finite samples)
    nonfinite: int  # count of non-finite input samples held


_NSTATE = 13  # x, v, K, ζ, ω, six sensitivities, f_lp, tilt


class _Consts(NamedTuple):
    dt: float
    tilt: bool
    alpha_lp: float  # backward-Euler low-pass coefficient dt/(τ + dt)
    k_tilt: float
    d_tilt: float  # [rad] largest tilt change per sample
    sin_tilt_max: float
    tilt_max: float
    p0: tuple[float, float, float]
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    w: tuple[float, float, float, float, float, float]  # w_a, w_v, w_x, w_K, w_ζ, w_ω
    gdt: tuple[float, float, float]  # γ_p·dt
    env: EnvelopeParams


@lru_cache(maxsize=128)
def _consts(p: AdaptiveParams) -> _Consts:
    lim = p.limits
    use_tilt = p.tilt and p.K_tilt > 0 and lim.tilt_rad > 0 and lim.tilt_rate_radps > 0 and p.tilt_rate_max > 0
    # a hair inside the envelope's rate limit so rounding never pushes a feasible reference off its fast path
    rate = min(p.tilt_rate_max, lim.tilt_rate_radps * (1 - 1e-9))
    tmax = min(lim.tilt_rad, 0.5 * math.pi) * (1 - 1e-9)
    return _Consts(
        p.dt, use_tilt, p.dt / (1.0 / p.omega_lp + p.dt), p.K_tilt, rate * p.dt, math.sin(tmax), tmax,
        (p.K0, p.zeta0, p.omega_n0), (p.K_min, p.zeta_min, p.omega_n_min), (p.K_max, p.zeta_max, p.omega_n_max),
        (p.w_a, p.w_v, p.w_x, p.w_K, p.w_zeta, p.w_omega_n),
        (p.gamma_K * p.dt, p.gamma_zeta * p.dt, p.gamma_omega_n * p.dt),
        EnvelopeParams(limits=lim, dt=p.dt),
    )


def _kernel(u: list[float], st: tuple[float, ...], c: _Consts) -> tuple[list[float], tuple[float, ...]]:
    """Advance the adaptive filter over the inputs ``u`` (already guarded); returns the flat reference rows
    (x, v, a, tilt, rate per sample) and the new 13-float state. The only implementation (step and run)."""
    x, v, gain, z, w, sK, dK, sz, dz, sw, dw, flp, th = st
    dt = c.dt
    h = 0.5 * dt
    q = 0.25 * dt * dt
    hdt2 = 0.5 * dt * dt
    k0, z0, w0 = c.p0
    k_lo, z_lo, w_lo = c.lo
    k_hi, z_hi, w_hi = c.hi
    wa, wv, wx, wK, wz, ww = c.w
    gK, gz, gw = c.gdt
    use_tilt = c.tilt
    alpha, ktilt, dmax, smax, tmax = c.alpha_lp, c.k_tilt, c.d_tilt, c.sin_tilt_max, c.tilt_max
    out: list[float] = []
    push = out.extend
    rate = 0.0
    g_sin = 0.0
    for ui in u:
        # --- filter, implicit midpoint (constant acceleration a over the sample) ---
        cz = z * w
        w2 = w * w
        b = 1.0 / (1.0 + cz * dt + w2 * q)
        m1 = w2 * b  # a = b·(forcing) − m1·(position) − m2·(velocity), for the filter and each sensitivity
        m2 = (cz + cz + w2 * h) * b
        a = gain * ui * b - m1 * x - m2 * v
        x1 = x + v * dt + a * hdt2
        v1 = v + a * dt
        xm = 0.5 * (x + x1)  # mid-step state = x + v dt/2 + a dt²/4
        vm = 0.5 * (v + v1)
        x = x1
        v = v1
        # --- sensitivities: same scheme, forcing (u, −2ωn v_m, −2ζ v_m − 2ωn x_m) at the mid-step state ---
        fw = -2.0 * w * b
        aK = ui * b - m1 * sK - m2 * dK
        az = fw * vm - m1 * sz - m2 * dz
        aw = fw * xm - 2.0 * z * b * vm - m1 * sw - m2 * dw
        sK = sK + dK * dt + aK * hdt2
        dK = dK + aK * dt
        sz = sz + dz * dt + az * hdt2
        dz = dz + az * dt
        sw = sw + dw * dt + aw * hdt2
        dw = dw + aw * dt
        # --- tilt: low-pass target, rate-limited ---
        if use_tilt:
            flp = flp + alpha * (ktilt * ui - flp)
            r = flp / G
            target = math.asin(smax if r > smax else (-smax if r < -smax else r))
            d = target - th
            d = dmax if d > dmax else (-dmax if d < -dmax else d)
            th = th + d
            th = tmax if th > tmax else (-tmax if th < -tmax else th)
            rate = d / dt
            g_sin = G * math.sin(th)
        # --- steepest descent on eq. (34), linearly implicit step, clipped to the bounds ---
        e = wa * (ui - a - g_sin)
        wvv = wv * v
        wxx = wx * x
        gr = wvv * dK + wxx * sK - e * aK + wK * (gain - k0)
        hh = wa * aK * aK + wv * dK * dK + wx * sK * sK + wK
        gain = gain - gK * gr / (1.0 + gK * hh)
        gain = k_lo if gain < k_lo else (k_hi if gain > k_hi else gain)
        gr = wvv * dz + wxx * sz - e * az + wz * (z - z0)
        hh = wa * az * az + wv * dz * dz + wx * sz * sz + wz
        z = z - gz * gr / (1.0 + gz * hh)
        z = z_lo if z < z_lo else (z_hi if z > z_hi else z)
        gr = wvv * dw + wxx * sw - e * aw + ww * (w - w0)
        hh = wa * aw * aw + wv * dw * dw + wx * sw * sw + ww
        w = w - gw * gr / (1.0 + gw * hh)
        w = w_lo if w < w_lo else (w_hi if w > w_hi else w)
        push((x, v, a, th, rate))
    return out, (x, v, gain, z, w, sK, dK, sz, dz, sw, dw, flp, th)


def _pack(s: AdaptiveState) -> tuple[float, ...]:
    return (s.x, s.v, s.K, s.zeta, s.omega_n, *s.sens, s.f_lp, s.tilt)


def _unpack(t: tuple[float, ...], env: EnvelopeState, last: float, nonfinite: int) -> AdaptiveState:
    return AdaptiveState(t[0], t[1], t[2], t[3], t[4], (t[5], t[6], t[7], t[8], t[9], t[10]), t[11], t[12], env,
                         last, nonfinite)


def initial_state(p: AdaptiveParams) -> AdaptiveState:
    """At rest at neutral with the nominal parameters K0, ζ0, ωn0 and zero sensitivities."""
    return AdaptiveState(0.0, 0.0, p.K0, p.zeta0, p.omega_n0, (0.0,) * 6, 0.0, 0.0, EnvelopeState(), 0.0, 0)


def step(s: AdaptiveState, ax: float, p: AdaptiveParams) -> tuple[AdaptiveState, Cue]:
    """One sample: ``ax`` [m/s²] vehicle specific force → commanded cue (after the envelope)."""
    c = _consts(p)
    u, bad = guard(float(ax), s.last_input)
    rows, st = _kernel([u], _pack(s), c)
    env, cue = envelope_step(s.env, Cue(rows[0], rows[1], rows[2], rows[3], rows[4]), c.env)
    return _unpack(st, env, u, s.nonfinite + (1 if bad else 0)), cue


def run(ax: FloatArray, p: AdaptiveParams, s: AdaptiveState | None = None) -> tuple[FloatArray, AdaptiveState]:
    """ax: (N,) vehicle longitudinal specific force at the driver's head [m/s²]; returns (N, 5) cues with
    columns CUE_COLUMNS (the commanded motion AFTER the envelope) and the final state."""
    s = s if s is not None else initial_state(p)
    c = _consts(p)
    u, last, n_bad = guard_array(np.asarray(ax, dtype=np.float64).reshape(-1), s.last_input)
    rows, st = _kernel(u.tolist(), _pack(s), c)
    ref = np.array(rows, dtype=np.float64).reshape(-1, 5)
    out, env = envelope_run(ref, s.env, c.env)
    return out, _unpack(st, env, last, s.nonfinite + n_bad)
