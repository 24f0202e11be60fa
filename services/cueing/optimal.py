"""Optimal washout (paper §III.B, eq. 31–32): Sivan, Ish-Shalom & Huang 1982, as developed by Telban &
Cardullo 2005 (NASA CR-2005-213747, ch. 3, "optimal algorithm").

The filter ``W`` turns the vehicle's longitudinal specific force ``u_v`` [m/s²] into the platform command
``u_s`` (eq. 31, ``U_s(s) = W(s) U_v(s)``): the rail acceleration ``a`` and, with tilt coordination, the
pitch (tilt) rate ``θ̇``. It is the linear-quadratic optimum of eq. (32)::

    J = E ∫ (eᵀ Q e + x_dᵀ R_d x_d + u_sᵀ R u_s) dt

where ``e`` is the sensory error — what the driver of the vehicle perceives minus what the driver of the
simulator perceives, through the *same* vestibular model (services/cueing/vestibular.py) —, ``x_d`` the
platform states and ``u_s`` the platform inputs. Derivation, in the steps of Telban & Cardullo ch. 3
(their section and equation numbers are not reproduced here: the report's text was not at hand while this
was written, so the steps are named, not numbered):

1. **Vestibular error model.** Otolith ``f̂/f = K(τa s+1)/((τL s+1)(τS s+1))`` and, with tilt, canal
   ``ω̂/ω = τa τL s²/((τa s+1)(τL s+1)(τS s+1))`` (vestibular.py), realised with ``scipy.signal.tf2ss``:
   ``(A_o, B_o, C_o)`` (2 states), ``(A_c, B_c, C_c)`` (3 states). Because the two drivers' models are the
   same and linear, the *difference* of their states obeys the same model driven by the difference of
   their inputs; the error state is ``x_e = x_sim − x_veh`` and ``e = C x_e``::

       ẋ_eo = A_o x_eo + B_o (a + g θ − u_v)       e_f = C_o x_eo    (specific force, f = a + g·θ)
       ẋ_ec = A_c x_ec + B_c θ̇                     e_ω = C_c x_ec    (pitch rate; the vehicle's is 0:
                                                                       the input is the longitudinal
                                                                       specific force only)

   ``g·θ`` is the small-angle form of base.specific_force's ``g·sin θ`` (|θ| ≤ 10°: 0.5 % error).
2. **Platform (desired-state) model** ``x_d``: position and velocity (eq. 32's "position and velocity"),
   plus the tilt angle with tilt, plus — an addition to eq. (32), off when ``r_int_position = 0`` — the
   integral of the position, ``ẋ_I = x``. Telban & Cardullo's ``x_d`` likewise carries more than x and ẋ;
   here the reason is the one the task names: eq. (32) with x and ẋ only guarantees that the platform
   comes back after a *pulse* (the closed loop is stable) but leaves a constant offset after a sustained
   input. With ∫x weighted, a stable closed loop forces ∫x → const, hence x → 0: a built-in washout::

       ẋ_I = x,  ẋ = v,  v̇ = a,  θ̇ = θ̇
3. **Input model.** ``u_v`` is not known in advance; as in Sivan et al. and Telban & Cardullo it is
   modelled as white noise ``w`` through a first-order filter, ``u̇_v = −ω_b u_v + ω_b w``. The break
   frequency ``ω_b`` (``noise_break_radps``) says how long a vehicle acceleration is expected to last
   (1/ω_b). Telban & Cardullo use a break near 1 rad/s; so does the default here (see the defaults).
4. **Augmented system and cost.** ``x = [x_eo, (x_ec), (x_I), x, v, (θ), u_v]`` (n = 5…10 states),
   ``ẋ = A x + B u_s + H w`` with ``u_s = [a, (θ̇)]``. The quadratic form of eq. (32)::

       eᵀQe + x_dᵀR_d x_d + u_sᵀR u_s = xᵀ Q̄ x + u_sᵀ R u_s,
       Q̄ = blkdiag(q_f C_oᵀC_o, q_ω C_cᵀC_c, diag(R_d), 0)

   plus one more addition, ``q_force (a + g θ − u_v)²`` — the error of the specific force itself, before
   the otolith. It adds ``q_force C_fᵀC_f`` to Q̄, a cross term ``N = q_force C_fᵀ D_f`` and ``q_force D_fᵀ
   D_f`` to R (``C_f x + D_f u_s = a + gθ − u_v``). Why: the otolith is a low-pass of relative degree one
   above 1/τS (gain ≈ Kτa/(τLτS)/s = 1.5/s), so a brief acceleration is hardly perceived. With Q on the
   perceived error alone the optimum exploits this: at every onset it first jerks the platform the *wrong*
   way (a short spike of −K_n·u_v: −22 m/s² in the first sample of a +2 m/s² step with the defaults
   below and q_force = 0; a brute-force least-squares solution of the same finite-horizon problem does
   the same) to gain travel — a false cue, and one the envelope would clip. Weighting the raw force error
   like the perceived one removes it (test_onset_has_the_sign_of_the_input_and_q_force_is_why). This
   term is this module's addition, not part of the paper's eq. (32); ``q_force = 0`` restores it.
5. **Riccati equation.** ``scipy.linalg.solve_continuous_are(A, B, Q̄, R, s=N)`` gives P::

       Aᵀ P + P A − (P B + N) R⁻¹ (Bᵀ P + Nᵀ) + Q̄ = 0,      K = R⁻¹ (Bᵀ P + Nᵀ),   u_s = −K x

   (with N = 0 this is the equation of the task, ``AᵀP + PA − PBR⁻¹BᵀP + Q = 0``). The noise filter
   state is uncontrollable but stable, the vestibular states are stable and the platform integrators are
   weighted, so (A, B) is stabilisable and (A, Q̄^½) detectable: a stabilising P exists.
6. **The optimal washout W(s).** Split ``x = [z, u_v]`` (z: everything but the input state) and
   ``K = [K_z, K_n]``. Nothing in z is measured: the filter *computes* z from its own outputs and the
   input, i.e. it is the closed loop of the model driven by ``u_v``::

       ż = (A_zz − B_z K_z) z + (A_zn − B_z K_n) u_v,      u_s = −K_z z − K_n u_v
       W(s) = −K_z (sI − A_zz + B_z K_z)⁻¹ (A_zn − B_z K_n) − K_n

   (one row per output: a, θ̇). Its poles are eigenvalues of the closed loop ``A − BK`` (block triangular
   in z, u_v), hence stable; :func:`design` checks it.
7. **Discretisation: ZOH of the plant, sampled gain.** The platform command is held over each sample —
   that is how the envelope integrates it (x' = x + v dt + a dt²/2, v' = v + a dt, θ' = θ + θ̇ dt). So
   the model's (A_zz, [B_z, A_zn]) is discretised with a zero-order hold (exact for a held input: the
   double integrator becomes exactly the envelope's integration) and the loop is closed with the
   continuous gain: ``z_{k+1} = (Φ − Γ_s K_z) z_k + (Γ_v − Γ_s K_n) u_k``, ``u_s,k = −K_z z_k − K_n u_k``.
   Tustin would warp the integrators (trapezoidal position), so the filter's own x, v would not be the
   x, v the envelope computes from its a. At 100 Hz the sampled loop stays close to W(s) (the closed-loop
   bandwidth is a few rad/s; the fast canal pole, 1/τS = 200 rad/s, is open-loop and exact under ZOH);
   :func:`design` checks the discrete poles are inside the unit circle.
8. **Realisation.** In steady state for a constant input, ``a = 0`` and ``v = 0`` (and ``x = 0`` with the
   integral state), so the discrete a-output has exactly m = 2 (3) zeros at z = 1 and the tilt-rate output
   one. They are snapped to 1 and factored out: ``a = Δ^m q`` with ``q = R_a(z) u`` (Δ = 1 − z⁻¹; R_a as
   second-order sections, scipy.signal.sosfilt, the rest of the zeros and all the poles, computed from the
   state space: poles = eig, zeros = finite generalised eigenvalues of the Rosenbrock pencil). The
   reference x, v, a are then FIRs of q (the trick of classical.py)::

       m = 2:  a = Δ²q,          v = dt Δq,           x = dt²/2 (q_k + q_{k−1})
       m = 3:  a = Δ³q,          v = dt Δ²q,          x = dt²/2 (q_k − q_{k−2})
       tilt:   θ̇ = Δq_θ,         θ = dt q_θ

   which satisfy the constant-acceleration integration exactly (envelope_run's fast path), and the washout
   is structural: once the input settles q settles, and x (m = 3) or v (m = 2) returns to exactly 0
   (m = 2 without the integral weight: x settles at the offset W(s) leaves).

Defaults (weights normalised Bryson-style by the perception thresholds, then one "restrictive position
cost" factor — the paper's choice, §III.B — fixed by simulation):

* ``q_perceived_force = 1/0.17²`` (m/s²)⁻², ``q_perceived_rate = 1/(3°/s)²``: an error at the perception
  threshold (vestibular.py: Reid & Nahon 1985; Groen & Bles 2004) costs 1.
* ``q_force = 1/0.17²``: the raw force error weighted like the perceived one (step 4).
* ``r_acceleration = 1/6.5²``: the rail drive's 0.66 g (base.MotionLimits) costs 1.
* ``r_tilt_rate = 1/(3°/s)²``: the tilt rate at its threshold costs 1, like every other weight; the envelope
  clips the rate at the limit in force (3 °/s). (30/(3°/s)² kept the tilt far from its limit: on WLTC in S-On
  the whole cabin felt 0.60× the no-motion error against 0.28× with this weight.)
* ``r_position = 75 m⁻²``, ``r_velocity = r_int_position = 7.5``: the restrictive position cost. With
  them the reference for a firm brake (−3 m/s² for 3 s, then 0) peaks at |x| = 0.25 m without tilt and
  0.35 m with tilt — inside the ±0.6 m rail with the margin the envelope's stopping bound needs
  (tests/cueing/test_optimal.py checks ≤ 0.9 · 0.6 m). :func:`params_for` scales them for other limits.
  They were chosen, among threshold-normalised weights scanned by simulation (factor 0.01…1 on the
  position weights, ω_b 0.5…10 rad/s), as the setting that on the paper's square pulse (2 m/s², 4 s)
  both cues the onset better than classical.py's defaults and has a lower J — with the position cost
  lighter the optimum moves more and its J rises above classical's, heavier and its onset falls behind.
  Without tilt the margins are thin (J −0.4 %, first-second perceived error −0.6 %); with tilt clear
  (−11 %, −12 %). With ω_b = 3 rad/s the onset is much better still (first-second error −5 %/−16 %)
  but J exceeds classical's: the pulse then lasts longer than the input model expects.

:func:`cost` evaluates eq. (32) on a trace (see its docstring); tests compare it with classical.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray
from scipy import signal

from services.common.physics import G
from services.cueing.base import (
    CUE_COLUMNS,
    Cue,
    EnvelopeParams,
    EnvelopeState,
    MotionLimits,
    envelope_run,
    envelope_step,
    guard_array,
)
from services.cueing.lti import FloatArray
from services.cueing.vestibular import SPECIFIC_FORCE_THRESHOLD, TILT_RATE_THRESHOLD, Vestibular, VestibularParams

__all__ = [
    "CUE_COLUMNS",
    "OptimalDesign",
    "OptimalParams",
    "OptimalState",
    "cost",
    "design",
    "initial_state",
    "params_for",
    "riccati_residual",
    "run",
    "step",
]

ComplexArray = NDArray[np.complex128]

_F2 = 1.0 / SPECIFIC_FORCE_THRESHOLD**2  # [(m/s²)⁻²] 1/0.17², Reid & Nahon 1985 threshold
_W2 = 1.0 / TILT_RATE_THRESHOLD**2  # [(rad/s)⁻²] 1/(3°/s)², Groen & Bles 2004 threshold
_A_REF = 0.66 * G  # [m/s²] the rail drive's continuous acceleration (base.MotionLimits default)
_X_REF = 0.6  # [m] the travel the default position weights are sized for (MotionLimits default)


@dataclass(frozen=True, slots=True)
class OptimalParams:
    """Optimal washout parameters (SI); weights of eq. (32) as scalars (diagonal Q, R_d, R)."""

    dt: float = 0.01  # [s] sample period
    tilt: bool = False  # tilt coordination on (only for a platform/seat with a pitch DOF)
    limits: MotionLimits = field(default_factory=MotionLimits)
    vestibular: VestibularParams = field(default_factory=VestibularParams)  # both drivers' model
    # --- Q: sensory error, eq. (32) ---
    q_perceived_force: float = _F2  # [(m/s²)⁻²] on the otolith error e_f
    q_perceived_rate: float = _W2  # [(rad/s)⁻²] on the canal error e_ω (tilt only)
    q_force: float = _F2  # [(m/s²)⁻²] on the raw specific-force error a + gθ − u_v (step 4 of the docstring)
    # --- R_d: platform states, eq. (32) ("restrictive position cost") ---
    r_int_position: float = 7.5  # [(m·s)⁻²] on ∫x dt; 0 drops the state (no guaranteed return to neutral)
    r_position: float = 75.0  # [m⁻²] on x
    r_velocity: float = 7.5  # [(m/s)⁻²] on v
    r_tilt: float = 0.0  # [rad⁻²] on θ (tilt only; the canal and force errors already bound it)
    # --- R: platform inputs, eq. (32) ---
    r_acceleration: float = 1.0 / _A_REF**2  # [(m/s²)⁻²] on a
    r_tilt_rate: float = _W2  # [(rad/s)⁻²] on θ̇ (tilt only): the threshold costs 1, as every other weight
    # --- input model (filtered white noise) ---
    noise_break_radps: float = 1.0  # [rad/s] ω_b of u̇_v = −ω_b u_v + ω_b w (Telban & Cardullo: ≈ 1)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {self.dt!r}")
        for name in ("q_perceived_force", "q_perceived_rate", "q_force", "r_int_position", "r_position",
                     "r_velocity", "r_tilt", "r_acceleration", "r_tilt_rate", "noise_break_radps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("r_position", "r_acceleration", "noise_break_radps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.tilt and self.r_tilt_rate <= 0:
            raise ValueError("r_tilt_rate must be > 0 with tilt")


@dataclass(frozen=True)
class OptimalDesign:
    """Everything :func:`design` computes. Arrays are shared by a cache: do not modify them."""

    state_names: tuple[str, ...]  # order of the augmented state x
    input_names: tuple[str, ...]  # order of u_s: ("a",) or ("a", "tilt_rate")
    A: FloatArray  # (n, n) augmented system, step 4
    B: FloatArray  # (n, m)
    H: FloatArray  # (n, 1) white-noise input
    Q: FloatArray  # (n, n) Q̄ of step 4 (including q_force C_fᵀC_f)
    R: FloatArray  # (m, m) R + q_force D_fᵀD_f
    N: FloatArray  # (n, m) cross term q_force C_fᵀD_f
    P: FloatArray  # (n, n) stabilising Riccati solution
    K: FloatArray  # (m, n) optimal gain, u_s = −K x
    w_ss: tuple[FloatArray, FloatArray, FloatArray, FloatArray]  # continuous W(s): (A_w, B_w, C_w, D_w)
    w_tf: tuple[tuple[FloatArray, FloatArray], ...]  # continuous W(s) per output: (num, den), highest power first
    wd_ss: tuple[FloatArray, FloatArray, FloatArray, FloatArray]  # discrete W(z) at dt (step 7)
    w_poles: ComplexArray  # continuous poles of W
    wd_poles: ComplexArray  # discrete poles of W(z)
    sos: tuple[FloatArray, ...]  # per output: R(z) as second-order sections (sosfilt rows), step 8
    diff_order: tuple[int, ...]  # per output: m, the zeros at z = 1 factored out (a = Δ^m q)
    dt: float


def _rosenbrock_zeros(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> ComplexArray:
    """Finite invariant zeros of a SISO state space: generalised eigenvalues of [[A, B], [C, D]] vs [[I, 0], [0, 0]]."""
    n = a.shape[0]
    m_top = np.block([[a, b], [c, d]])
    e = np.zeros((n + 1, n + 1))
    e[:n, :n] = np.eye(n)
    w = sla.eigvals(m_top, e)
    w = w[np.isfinite(w)]
    return np.asarray(w[np.abs(w) < 1e8], dtype=np.complex128)


def _zpk_gain(z: ComplexArray, p: ComplexArray, a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> float:
    """Gain k such that k·Π(s0 − z)/Π(s0 − p) equals the state space at a test point s0 = −1.7 (off the real
    poles and zeros of these filters, all of which lie in (−1, 1] in z)."""
    s0 = -1.7
    h = (c @ np.linalg.solve(s0 * np.eye(a.shape[0]) - a, b) + d)[0, 0]
    ratio = np.prod(s0 - z) / np.prod(s0 - p)
    return float(np.real(h / ratio))


def _design_uncached(p: OptimalParams) -> OptimalDesign:
    vp = p.vestibular
    ao, bo, co, _ = signal.tf2ss(*vp.otolith.tf())
    ac, bc, cc, _ = signal.tf2ss(*vp.canal.tf())
    tilt = p.tilt
    names = ["oto1", "oto2"] + (["can1", "can2", "can3"] if tilt else []) + (
        ["int_x"] if p.r_int_position > 0 else []) + ["x", "v"] + (["tilt"] if tilt else []) + ["u_v"]
    ix = {k: i for i, k in enumerate(names)}
    n = len(names)
    m = 2 if tilt else 1
    a = np.zeros((n, n))
    b = np.zeros((n, m))
    h = np.zeros((n, 1))
    a[0:2, 0:2] = ao
    b[0:2, 0] = bo[:, 0]
    a[0:2, ix["u_v"]] = -bo[:, 0]
    if tilt:
        a[0:2, ix["tilt"]] = G * bo[:, 0]
        a[2:5, 2:5] = ac
        b[2:5, 1] = bc[:, 0]
        b[ix["tilt"], 1] = 1.0
    if "int_x" in ix:
        a[ix["int_x"], ix["x"]] = 1.0
    a[ix["x"], ix["v"]] = 1.0
    b[ix["v"], 0] = 1.0
    a[ix["u_v"], ix["u_v"]] = -p.noise_break_radps
    h[ix["u_v"], 0] = p.noise_break_radps
    q = np.zeros((n, n))
    q[0:2, 0:2] = p.q_perceived_force * (co.T @ co)
    if tilt:
        q[2:5, 2:5] = p.q_perceived_rate * (cc.T @ cc)
        q[ix["tilt"], ix["tilt"]] = p.r_tilt
    if "int_x" in ix:
        q[ix["int_x"], ix["int_x"]] = p.r_int_position
    q[ix["x"], ix["x"]] = p.r_position
    q[ix["v"], ix["v"]] = p.r_velocity
    r = np.diag([p.r_acceleration, p.r_tilt_rate][:m])
    # raw specific-force error a + gθ − u_v = C_f x + D_f u_s, weighted q_force (step 4)
    cf = np.zeros((1, n))
    cf[0, ix["u_v"]] = -1.0
    if tilt:
        cf[0, ix["tilt"]] = G
    df = np.zeros((1, m))
    df[0, 0] = 1.0
    q = q + p.q_force * (cf.T @ cf)
    nn = p.q_force * (cf.T @ df)
    r = r + p.q_force * (df.T @ df)
    P = sla.solve_continuous_are(a, b, q, r, s=nn)
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(r, b.T @ P + nn.T)
    # W(s), step 6
    nz = n - 1
    azz, bz, azn = a[:nz, :nz], b[:nz, :], a[:nz, nz:]
    kz, kn = K[:, :nz], K[:, nz:]
    aw, bw, cw, dw = azz - bz @ kz, azn - bz @ kn, -kz, -kn
    w_poles = np.asarray(np.linalg.eigvals(aw), dtype=np.complex128)
    if not np.all(w_poles.real < 0):
        raise ValueError(f"optimal washout W(s) is not stable: poles {w_poles}")
    w_tf = []
    for i in range(m):
        num, den = signal.ss2tf(aw, bw, cw[i:i + 1], dw[i:i + 1])
        w_tf.append((np.asarray(num[0], float), np.asarray(den, float)))
    # ZOH of the open-loop model with held inputs [u_s, u_v], then the sampled gain (step 7)
    big = np.zeros((nz + m + 1, nz + m + 1))
    big[:nz, :nz] = azz
    big[:nz, nz:nz + m] = bz
    big[:nz, nz + m:] = azn
    e = sla.expm(big * p.dt)
    phi, gs, gv = e[:nz, :nz], e[:nz, nz:nz + m], e[:nz, nz + m:]
    ad, bd, cd, dd = phi - gs @ kz, gv - gs @ kn, -kz, -kn
    wd_poles = np.asarray(np.linalg.eigvals(ad), dtype=np.complex128)
    if not np.all(np.abs(wd_poles) < 1.0):
        raise ValueError(f"optimal washout sampled at dt={p.dt} is not stable (|pole| max "
                         f"{np.abs(wd_poles).max():.6f}): lower dt or the weights")
    # realisation, step 8
    sos_list: list[FloatArray] = []
    orders: list[int] = []
    for i in range(m):
        mz = (3 if "int_x" in ix else 2) if i == 0 else 1
        zeros = _rosenbrock_zeros(ad, bd, cd[i:i + 1], dd[i:i + 1])
        order = np.argsort(np.abs(zeros - 1.0))
        near, rest = zeros[order[:mz]], zeros[order[mz:]]
        if near.size < mz or np.max(np.abs(near - 1.0)) > 1e-3:
            raise ValueError(f"output {i}: expected {mz} zeros at z = 1, found {near}")
        zf = np.concatenate([np.ones(mz), rest])
        k_full = _zpk_gain(zf, wd_poles, ad, bd, cd[i:i + 1], dd[i:i + 1])
        # R(z) = W(z) / (1 − z⁻¹)^m = W(z) z^m / (z − 1)^m: the zeros at 1 replaced by zeros at 0
        sos = signal.zpk2sos(np.concatenate([rest, np.zeros(mz)]), wd_poles, k_full, pairing="nearest")
        sos_list.append(np.ascontiguousarray(sos, dtype=float))
        orders.append(mz)
    return OptimalDesign(
        tuple(names), ("a", "tilt_rate")[:m], a, b, h, q, r, nn, P, K, (aw, bw, cw, dw), tuple(w_tf),
        (ad, bd, cd, dd), w_poles, wd_poles, tuple(sos_list), tuple(orders), p.dt,
    )


@lru_cache(maxsize=64)
def design(p: OptimalParams) -> OptimalDesign:
    """Solve eq. (32) for ``p``: Riccati solution, gain, W(s) and its discrete realisation (cached)."""
    return _design_uncached(p)


def riccati_residual(d: OptimalDesign) -> float:
    """‖AᵀP + PA − (PB + N)R⁻¹(BᵀP + Nᵀ) + Q‖_F / ‖Q‖_F (N = 0: the task's ‖AᵀP + PA − PBR⁻¹BᵀP + Q‖/‖Q‖)."""
    a, b, q, r, nn, P = d.A, d.B, d.Q, d.R, d.N, d.P
    res = a.T @ P + P @ a - (P @ b + nn) @ np.linalg.solve(r, b.T @ P + nn.T) + q
    return float(np.linalg.norm(res) / np.linalg.norm(q))


# --- the filter as a sampled system -------------------------------------------------------------------


class _Real(NamedTuple):
    sos_a: tuple[tuple[float, ...], ...]  # rows (b0, b1, b2, a1, a2) of R_a(z)
    sos_r: tuple[tuple[float, ...], ...]  # idem, tilt rate (empty without tilt)
    m: int  # zeros at z = 1 of the a output
    sos_a_arr: FloatArray
    sos_r_arr: FloatArray
    env: EnvelopeParams
    use_tilt: bool
    n_a: int  # sections of R_a
    n_r: int


def _rows(sos: FloatArray) -> tuple[tuple[float, ...], ...]:
    return tuple((float(s[0]), float(s[1]), float(s[2]), float(s[4]), float(s[5])) for s in sos)


_LAST: list[tuple[OptimalParams, _Real]] = []  # the last params object seen by step, and its realisation


def _real(p: OptimalParams) -> _Real:
    """The realisation for ``p``; an identity check first, so step does not hash the params every sample."""
    last = _LAST[-1] if _LAST else None  # one read: another thread may replace the entry meanwhile
    if last is not None and last[0] is p:
        return last[1]
    r = _real_cached(p)
    _LAST[:] = [(p, r)]
    return r


@lru_cache(maxsize=64)
def _real_cached(p: OptimalParams) -> _Real:
    d = design(p)
    use_tilt = p.tilt
    sa = d.sos[0]
    sr = d.sos[1] if use_tilt else np.zeros((0, 6))
    return _Real(_rows(sa), _rows(sr), d.diff_order[0], sa, sr, EnvelopeParams(limits=p.limits, dt=p.dt),
                 use_tilt, sa.shape[0], sr.shape[0])


class OptimalState(NamedTuple):
    za: tuple[float, ...]  # sosfilt state of R_a (2 per section, section-major)
    qa: tuple[float, float, float]  # (q_{k−1}, q_{k−2}, q_{k−3}) of the a output
    zr: tuple[float, ...]  # sosfilt state of R_θ̇ (empty without tilt)
    qr: float  # q_{k−1} of the tilt-rate output
    env: EnvelopeState
    last_input: float  # [m/s²] last valid input (held on non-finite samples)
    nonfinite: int  # count of non-finite input samples held


def initial_state(p: OptimalParams) -> OptimalState:
    """At rest at neutral (filters at zero, platform centred and level)."""
    r = _real(p)
    return OptimalState((0.0,) * (2 * r.n_a), (0.0, 0.0, 0.0), (0.0,) * (2 * r.n_r), 0.0, EnvelopeState(), 0.0, 0)


def _sos_step(rows: tuple[tuple[float, ...], ...], z: tuple[float, ...], x: float) -> tuple[float, tuple[float, ...]]:
    """One sample through second-order sections, with scipy.signal.sosfilt's (DF2T) state layout."""
    out: list[float] = []
    for i, (b0, b1, b2, a1, a2) in enumerate(rows):
        z0 = z[2 * i]
        y = b0 * x + z0
        out.append(b1 * x - a1 * y + z[2 * i + 1])
        out.append(b2 * x - a2 * y)
        x = y
    return x, tuple(out)


def _fir(q0: float, q1: float, q2: float, q3: float, m: int, dt: float) -> tuple[float, float, float]:
    """(x, v, a) of the reference from the last q's (step 8 of the module docstring)."""
    if m == 3:
        return 0.5 * dt * dt * (q0 - q2), dt * (q0 - 2.0 * q1 + q2), q0 - 3.0 * q1 + 3.0 * q2 - q3
    return 0.5 * dt * dt * (q0 + q1), dt * (q0 - q1), q0 - 2.0 * q1 + q2


def step(s: OptimalState, ax: float, p: OptimalParams) -> tuple[OptimalState, Cue]:
    """One sample: vehicle specific force ``ax`` [m/s²] → commanded cue (after the envelope)."""
    r = _real(p)
    nonfinite = s.nonfinite
    if math.isfinite(ax):
        u = float(ax)
    else:
        u = s.last_input
        nonfinite += 1
    dt = p.dt
    q0, za = _sos_step(r.sos_a, s.za, u)
    q1, q2, q3 = s.qa
    x, v, a = _fir(q0, q1, q2, q3, r.m, dt)
    if r.use_tilt:
        g0, zr = _sos_step(r.sos_r, s.zr, u)
        rate = g0 - s.qr
        th = dt * g0
    else:
        g0, zr, rate, th = 0.0, s.zr, 0.0, 0.0
    env, cue = envelope_step(s.env, Cue(x, v, a, th, rate), r.env)
    return OptimalState(za, (q0, q1, q2), zr, g0, env, u, nonfinite), cue


def _reference(u: FloatArray, p: OptimalParams, s: OptimalState) -> tuple[FloatArray, OptimalState]:
    """Reference cues (N, 5) for the guarded input ``u`` and the filter state after it (env unchanged)."""
    r = _real(p)
    dt = p.dt
    n = u.size
    q, za = signal.sosfilt(r.sos_a_arr, u, zi=np.asarray(s.za, float).reshape(r.n_a, 2))
    qe = np.concatenate((s.qa[::-1], q))  # q_{−3}, q_{−2}, q_{−1}, q_0, …
    k0, k1, k2, k3 = qe[3:], qe[2:-1], qe[1:-2], qe[:-3]
    ref = np.empty((5, n)).T  # column-major, as classical.py: envelope_run reads contiguous columns
    if r.m == 3:
        ref[:, 0] = (0.5 * dt * dt) * (k0 - k2)
        ref[:, 1] = dt * (k0 - 2.0 * k1 + k2)
        ref[:, 2] = k0 - 3.0 * k1 + 3.0 * k2 - k3
    else:
        ref[:, 0] = (0.5 * dt * dt) * (k0 + k1)
        ref[:, 1] = dt * (k0 - k1)
        ref[:, 2] = k0 - 2.0 * k1 + k2
    if r.use_tilt:
        g, zr = signal.sosfilt(r.sos_r_arr, u, zi=np.asarray(s.zr, float).reshape(r.n_r, 2))
        ref[:, 3] = dt * g
        ref[:, 4] = np.diff(g, prepend=s.qr)
        zr_t = tuple(float(v) for v in zr.ravel())
        qr = float(g[-1])
    else:
        ref[:, 3] = 0.0
        ref[:, 4] = 0.0
        zr_t, qr = s.zr, s.qr
    qa = (float(qe[-1]), float(qe[-2]), float(qe[-3]))
    return ref, s._replace(za=tuple(float(v) for v in za.ravel()), qa=qa, zr=zr_t, qr=qr)


def run(ax: FloatArray, p: OptimalParams, s: OptimalState | None = None) -> tuple[FloatArray, OptimalState]:
    """ax: (N,) vehicle longitudinal specific force at the driver's head [m/s²]; returns (N, 5) cues with
    columns CUE_COLUMNS (the commanded motion AFTER the envelope) and the final state."""
    s = s if s is not None else initial_state(p)
    u, last, n_bad = guard_array(np.asarray(ax, dtype=np.float64).reshape(-1), s.last_input)
    if u.size == 0:
        return np.empty((0, 5)), s
    ref, s_ref = _reference(u, p, s)
    cues, env = envelope_run(ref, s.env, _real(p).env)
    return cues, s_ref._replace(env=env, last_input=last, nonfinite=s.nonfinite + n_bad)


# --- the cost of eq. (32) on a trace ---------------------------------------------------------------------


def cost(ax: FloatArray, cues: FloatArray, p: OptimalParams) -> float:
    """J of eq. (32) on a trace, with the weights of ``p`` — what the design minimises, deterministically.

    ``ax``: (N,) vehicle specific force (non-finite samples held, as run does); ``cues``: (N, 5) commanded
    motion (columns CUE_COLUMNS) of any algorithm. Sums, over the samples k, times dt::

        q_perceived_force · (ô(ax)_k − ô(f_sim)_k)²       ô: otolith (vestibular.py, Tustin at dt), from rest
      + q_perceived_rate · (ĉ(θ̇)_k)²                      ĉ: canal; vehicle pitch rate 0 (tilt only)
      + q_force · (f_sim,k − ax_k)²                        f_sim = a + g·sin(tilt) (base.specific_force)
      + r_int_position · (Σ_{j≤k} x_j dt)²                 (when r_int_position > 0)
      + r_position · x_k² + r_velocity · v_k²
      + r_tilt · tilt_k² + r_tilt_rate · tilt_rate_k²      (tilt only)
      + r_acceleration · a_k²

    With ``p.tilt`` False the tilt columns are ignored (they are 0 for every algorithm without tilt).
    """
    c = np.asarray(cues, dtype=np.float64)
    u, _, _ = guard_array(np.asarray(ax, dtype=np.float64).reshape(-1), 0.0)
    if c.shape != (u.size, 5):
        raise ValueError(f"cues must have shape ({u.size}, 5), got {c.shape}")
    dt = p.dt
    ves = Vestibular.at(dt, p.vestibular)
    x, v, a, th, rate = (c[:, i] for i in range(5))
    if not p.tilt:
        th = np.zeros_like(a)
        rate = np.zeros_like(a)
    f_sim = a + G * np.sin(th)
    pv, _ = ves.perceive_force(u)
    ps, _ = ves.perceive_force(f_sim)
    terms = p.q_perceived_force * (pv - ps) ** 2 + p.q_force * (f_sim - u) ** 2
    terms += p.r_position * x**2 + p.r_velocity * v**2 + p.r_acceleration * a**2
    if p.r_int_position > 0:
        terms += p.r_int_position * (np.cumsum(x) * dt) ** 2
    if p.tilt:
        pc, _ = ves.perceive_rotation(rate)
        terms += p.q_perceived_rate * pc**2 + p.r_tilt * th**2 + p.r_tilt_rate * rate**2
    return float(np.sum(terms) * dt)


# --- defaults for given limits -----------------------------------------------------------------------


def params_for(limits: MotionLimits, dt: float, tilt: bool) -> OptimalParams:
    """Defaults with the position weights scaled to the travel in force.

    Position scales as 1/√(weight) only roughly (the optimum is not linear in its weights), so the weights
    on ∫x, x and v are scaled by (0.6 m / x_max)² and that of a by (0.66 g / a_max)²; for a rail that
    does not move (x_max = 0) they are capped at the scale of 1 cm — the envelope holds the rail anyway.
    """
    base = OptimalParams(dt=dt, tilt=tilt, limits=limits)
    sx = (_X_REF / max(limits.position_m, 0.01)) ** 2
    sa = (_A_REF / max(limits.acceleration_mps2, 0.01 * G)) ** 2
    return replace(base, r_int_position=base.r_int_position * sx, r_position=base.r_position * sx,
                   r_velocity=base.r_velocity * sx, r_acceleration=base.r_acceleration * sa)
