"""Model-predictive washout: a linear MPC on the perceived specific force, solved by OSQP (beyond the paper).

State of the art after the paper: Dagdelen, Reymond, Kemeny, Bordier & Maïzi 2009, "Model-based predictive
motion cueing strategy for vehicle driving simulators", Control Engineering Practice 17(9); Katliar, Fischer,
Frison, Diehl, Teufel & Bülthoff 2017, "Nonlinear model predictive control of a cable-robot-based motion
simulator", IFAC-PapersOnLine 50(1). This module is the *linear* variant (Dagdelen et al.): a linear prediction
model, a quadratic cost, linear constraints, one sparse QP per sample.

Prediction model (continuous time, then discretised exactly with a zero-order hold on the inputs)::

    state   ξ = [x, v, (θ), ze₁, ze₂]      inputs u = [a, (ω)]      measured disturbance w (vehicle ax)
    ẋ = v,  v̇ = a,  θ̇ = ω                                  platform: double integrator (+ tilt when p.tilt)
    że = A_o ze + B_o (w − a − g·θ),  ê = C_o ze              otolith (OtolithParams.tf() → state space)

``ze`` is the otolith state of the *difference* between the vehicle's and the simulator's specific force:
the otolith is linear, so ``ê = C_o ze`` is the perceived vehicle signal minus the perceived simulator signal
(Telban & Cardullo 2005 eq. 2.2 for the model). The simulator's specific force a + g·sin θ (base.specific_force)
is linearised as a + g·θ in the prediction (sin θ = θ − θ³/6…: 0.5 % at the 10° seat limit); the state update
between samples uses the true sin θ (see :func:`_advance`), and the envelope sees the commanded motion itself.

Prediction grid (move blocking): the first interval is one sample ``p.dt`` — its input is what gets applied —,
the remaining ``N − 1`` intervals are ``Ts = block·dt`` long (``block = round(pred_dt/dt)``), so a 1.5 s horizon
needs N = 31 intervals, not 150. Inputs are held over each interval. The QP is re-solved every sample (receding
horizon), warm-started from the previous sample's primal/dual solution.

Cost (integrated over the horizon, h_k the interval length), in OSQP's ½ zᵀPz + qᵀz form::

    Σ_k h_k [w_perceived ê² + w_x x² + w_v v² + w_tilt θ²]_(node k+1) + h_k [w_a a² + w_tilt_rate ω²]_k
      + Σ_k [w_jerk (Δa)² + w_tilt_acc (Δω)²]_k / h̄_k

with Δa_0 = a_0 − (the input applied last sample), i.e. an integrated jerk cost ∫ȧ² dt.

Constraints, all hard, at every node: |a| ≤ a_max, |ω| ≤ θ̇_max, |θ| ≤ θ_max, |x| ≤ x_max, |v| ≤ v_max and the
stopping constraint below. The platform part of the constraint set is control invariant (below), so from a state
inside it the QP is always feasible. The current state can be outside it only after the envelope or the classical
fallback moved the platform (the envelope's own set, v² ≤ 2 a_b (x_max − |x|), is larger): then the bounds on x
and on x + T_b·v of each node are widened to the values of a *backup* trajectory — brake with
a = −sign(v)·min(a_max, |v|/h) per interval, which stays in the envelope's set — so the backup is feasible and the
QP steers back into the set instead of failing every sample. (Soft constraints with an exact L1 penalty, Kerrigan
& Maciejowski 2000, were tried first: a penalty large enough to be exact slowed OSQP by 3–10×.)

Stopping-distance constraint (linear, conservative). The envelope (base.py) requires v² ≤ 2 a_b (x_max − x) for
v ≥ 0 (mirror for v ≤ 0), a_b = 0.9·a_max. We impose the linear constraint ``|x + T_b·v| ≤ x_max`` with
``T_b = v_max / a_max`` at every node, together with |v| ≤ v_max. Why it guarantees braking:

* inner approximation: for 0 ≤ v ≤ v_max, v²/(2 a_b) ≤ v·v_max/(2 a_b) ≤ v·v_max/a_max = T_b·v whenever
  a_b ≥ a_max/2, so x + T_b·v ≤ x_max implies x + v²/(2 a_b) ≤ x_max: braking at a_b stops before the end;
* invariance (recursive feasibility): from any such state, braking with a = −min(a_max, v/h) over an interval h
  keeps the constraint — with a = −a_max, x⁺ + T_b v⁺ = x + T_b v + h (v − v_max) − a_max h²/2 ≤ x + T_b v; with
  a = −v/h, x⁺ + T_b·0 = x + v h/2 ≤ x + T_b v as h/2 ≤ T_b — so the set {|x| ≤ x_max, |v| ≤ v_max,
  |x + T_b v| ≤ x_max} is control invariant and a feasible QP stays feasible at the next sample.

(The chord with the smaller T_b = v_max/(2 a_b) would be a tighter inner approximation but is not invariant:
near v_max, even full braking increases x + T_b·v.) Between the Ts nodes the constraints are not checked; the
applied motion is checked at every sample by the first node (one dt ahead) and, in any case, by the envelope.

Modes: *causal* (the vehicle's current ax held over the horizon — live use; :func:`step` and :func:`run` by
default) and *preview* (the future of the trace is known: ``run(ax, p, s, preview=True)`` uses the mean of the
future samples over each prediction interval; ``step(s, ax, p, preview=future)`` takes them explicitly).

The seat in the model (issue 14, ``p.seat``: services.seat.cueing.SeatCueingParams, given with the tilt on). In
this cabin the tilt is rendered by the seat, which adds its own bust restitution (eq. 38–39, a classical washout of
ax) to the tilt it receives and limits the sum (services/seat/cueing.py). With ``p.seat`` the QP's θ and ω are the
*seat's* whole angle and rate, within the seat's limits, and its angular acceleration is bounded too: the rate
changes by at most θ̈_max·h̄ between intervals (h̄ the spacing of their midpoints) and by θ̈_max·dt from the rate
applied last sample — without it the QP reversed the rate within two samples and the seat's envelope, which must
ramp, lagged its plan by up to 0.9°. This module steps the same bust washout on the same ax as the seat
(``MpcState.bust``) and sends the plan less the bust's share, so the seat renders the plan. Not modelled: the
head's tangential acceleration −r·θ̈ (evaluate.evaluate_cabin; 0.004 of the platoon figure's 0.685). Without a
seat model the tilt is rendered as sent (a platform that pitches), and the bust, if any, adds to it unplanned.

Fallback: if OSQP does not return ``solved``, raises, or the solve takes longer than ``p.max_solve_s`` (wall
clock; OSQP's own ``time_limit`` can be set with ``p.time_limit``), that sample uses the classical washout
(services/cueing/classical.py, ``params_for(limits, dt, tilt)``), whose state is stepped every sample alongside so
it is ready to take over; its (enveloped) cue becomes the reference of this module's envelope, which joins it
with the envelope's critically damped correction. Fallbacks are counted in the state.

Determinism: the OSQP solver object is cached per Params (:data:`_SOLVERS`) and is not part of the state, but
everything its result depends on is: the warm start (previous primal and dual vectors) and OSQP's step size ρ
(adapted during a solve, iteration-based, hence deterministic; restored from the state before each solve when
the cached solver's ρ differs). So equal states and inputs give equal results — ``run`` = two halves = a loop of
``step`` — as long as no solve hits the wall-clock budget (a timeout makes a sample depend on the machine).
The measured solve times (``last_solve_s``, ``max_solve_s``) are the only wall-clock fields of the state.
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp
from scipy import signal

from services.common.physics import G
from services.cueing.base import Cue, EnvelopeParams, EnvelopeState, MotionLimits, envelope_step, guard, guard_array
from services.cueing.lti import FloatArray, zoh
from services.cueing.vestibular import OtolithParams
from services.seat import cueing as seat_cueing
from services.seat.cueing import SeatCueingParams


@dataclass(frozen=True, slots=True)
class MpcParams:
    dt: float = 0.01  # [s] sample period (the control is applied and the QP re-solved every sample)
    tilt: bool = False  # tilt coordination on (only for a platform/seat with a pitch DOF)
    limits: MotionLimits = field(default_factory=MotionLimits)
    otolith: OtolithParams = field(default_factory=OtolithParams)  # Telban & Cardullo 2005 eq. (2.2)
    pred_dt: float = 0.05  # [s] prediction interval after the first (rounded to a multiple of dt)
    horizon_s: float = 1.5  # [s] prediction horizon (Dagdelen et al. 2009 use ~1–2 s)
    # weights, per second of horizon (cost ∫ …dt), chosen on the square pulse and braking traces of the tests:
    w_perceived: float = 10.0  # [s⁻¹ (m/s²)⁻²] perceived specific-force error (the objective)
    w_x: float = 2.0  # [s⁻¹ m⁻²] position: washout toward the centre of the rail
    w_v: float = 1.0  # [s⁻¹ (m/s)⁻²] velocity
    w_a: float = 0.01  # [s⁻¹ (m/s²)⁻²] acceleration
    w_tilt: float = 50.0  # [s⁻¹ rad⁻²] tilt angle: a held tilt must come back at ≤ 3 °/s (1 held it too long)
    w_tilt_rate: float = 10.0  # [s⁻¹ (rad/s)⁻²] tilt rate
    w_jerk: float = 1e-2  # [s (m/s²)⁻²] input change: ∫ (da/dt)² dt
    w_tilt_acc: float = 1e-3  # [s (rad/s)⁻²] tilt-rate change (0.1 held the tilt back: the seat's envelope smooths it)
    seat: SeatCueingParams | None = None  # the seat that renders the tilt (module docstring); None: as sent
    max_solve_s: float = 0.004  # [s] wall-clock budget of one solve; over it → classical fallback for the sample
    time_limit: float = 0.0  # [s] OSQP's own time_limit setting (0: off)
    max_iter: int = 1000  # OSQP iterations per solve (not solved within → fallback)
    eps_abs: float = 1e-3  # OSQP absolute tolerance
    eps_rel: float = 1e-3  # OSQP relative tolerance
    rho: float = 0.1  # OSQP initial ADMM step size (adapted during solves, carried in the state)
    check_termination: int = 10  # OSQP: iterations between termination checks

    def grid(self) -> tuple[int, int, float]:
        """(block, N, Ts): samples per prediction interval, intervals in the horizon, interval length [s]."""
        block = max(1, round(self.pred_dt / self.dt))
        ts = block * self.dt
        n = max(2, math.ceil(max(self.horizon_s - self.dt, 0.0) / ts - 1e-9) + 1)
        return block, n, ts


class MpcState(NamedTuple):
    env: EnvelopeState
    last_input: float
    nonfinite: int
    ze: tuple[float, float]  # otolith state of (vehicle − simulator) specific force
    a_prev: float  # [m/s²] acceleration applied in the last sample (for the jerk cost)
    rate_prev: float  # [rad/s] tilt rate applied in the last sample
    warm_x: tuple[float, ...]  # previous QP primal solution (empty: cold start)
    warm_y: tuple[float, ...]  # previous QP dual solution
    rho: float  # OSQP step size at the end of the previous solve (part of the warm start)
    classical: object  # ClassicalState of the fallback, stepped every sample
    solves: int  # successful MPC solves used
    fallbacks: int  # samples that used the classical fallback
    last_solve_s: float  # [s] wall clock of the last solve (measured, never asserted)
    max_solve_s: float  # [s] longest solve so far
    bust: object = None  # the seat's bust-restitution washout (ClassicalState) as the seat steps it; None: no seat


class Prediction(NamedTuple):
    """One QP solution, for inspection: nodes 0..N (t, x, v, tilt, perceived error) and intervals 0..N-1."""

    status: str
    t: FloatArray  # [s] node times
    x: FloatArray
    v: FloatArray
    tilt: FloatArray
    perceived_error: FloatArray  # [m/s²] perceived vehicle − perceived simulator
    a: FloatArray  # per interval
    tilt_rate: FloatArray  # per interval
    prim_res: float  # OSQP's primal residual ‖Az − clip(Az, l, u)‖∞: the largest constraint violation of the result
    relaxed: bool  # bounds widened to a braking backup (the state was outside the constraint set)
    h: FloatArray  # [s] interval lengths
    solve_s: float


# --- the QP, built once per Params -----------------------------------------------------------------------------


def _tb(lim: MotionLimits) -> float:
    """T_b = v_max / a_max of the linear stopping constraint |x + T_b v| ≤ x_max (module docstring)."""
    return lim.velocity_mps / lim.acceleration_mps2 if lim.acceleration_mps2 > 0 else 0.0


def prediction_model(otolith: OtolithParams, tilt: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The continuous model of the module docstring: (A, B, C_o) with state [x, v, (θ), ze₁, ze₂], inputs
    [a, (ω), w] and ê = C_o·ze (the otolith's response to vehicle − simulator specific force)."""
    nx, nu = (5, 2) if tilt else (4, 1)
    iz = nx - 2
    ao, bo, co, do = signal.tf2ss(*otolith.tf())
    if abs(float(do[0, 0])) > 0:
        raise ValueError("the otolith model must be strictly proper")
    ac = np.zeros((nx, nx))
    bc = np.zeros((nx, nu + 1))
    ac[0, 1] = 1.0
    bc[1, 0] = 1.0
    ac[iz:, iz:] = ao
    bc[iz:, 0] = -bo[:, 0]
    bc[iz:, nu] = bo[:, 0]
    if tilt:
        bc[2, 1] = 1.0
        ac[iz:, 2] = -G * bo[:, 0]
    return ac, bc, np.asarray(co, float).ravel()


class _Solver:
    """The sparse QP of one MpcParams, its OSQP object and index maps."""

    def __init__(self, p: MpcParams) -> None:
        lim = p.limits
        self.block, n, ts = p.grid()
        self.n = n
        tilt = p.tilt
        nx = 5 if tilt else 4
        nu = 2 if tilt else 1
        self.nx, self.nu = nx, nu
        self.ith = 2 if tilt else -1
        iz = nx - 2
        self.iz = iz
        ac, bc, self.co = prediction_model(p.otolith, tilt)
        h = np.array([p.dt] + [ts] * (n - 1))
        self.h = h
        disc = {hv: zoh(ac, bc, hv) for hv in sorted(set(h.tolist()))}
        self.phi_dt, self.gam_dt = disc[p.dt]  # the per-sample state update of ze (_advance)
        # variable layout: ξ_0..ξ_N, u_0..u_{N-1}
        ox, ou = 0, (n + 1) * nx
        nv = ou + n * nu
        self.ou, self.nv = ou, nv

        def xi(k: int, j: int) -> int:
            return ox + k * nx + j

        def ui(k: int, j: int) -> int:
            return ou + k * nu + j

        # cost
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        q = np.zeros(nv)

        def quad(idx: list[int], coef: list[float], c: float) -> None:  # adds c·(Σ coef_i z_idx_i)²
            for i, ci in zip(idx, coef, strict=True):
                for j, cj in zip(idx, coef, strict=True):
                    if i <= j:
                        rows.append(i)
                        cols.append(j)
                        vals.append(2.0 * c * ci * cj)  # ½ zᵀPz: P_ij = 2c·coef_i·coef_j (upper triangle)

        co_l = self.co.tolist()
        for k in range(n):
            hk = float(h[k])
            node = k + 1
            quad([xi(node, iz), xi(node, iz + 1)], co_l, hk * p.w_perceived)
            quad([xi(node, 0)], [1.0], hk * p.w_x)
            quad([xi(node, 1)], [1.0], hk * p.w_v)
            quad([ui(k, 0)], [1.0], hk * p.w_a)
            if tilt:
                quad([xi(node, 2)], [1.0], hk * p.w_tilt)
                quad([ui(k, 1)], [1.0], hk * p.w_tilt_rate)
            hbar = hk if k == 0 else 0.5 * (float(h[k - 1]) + hk)
            if k == 0:
                quad([ui(0, 0)], [1.0], p.w_jerk / hbar)  # (a_0 − a_prev)²: linear part in q, set per solve
                if tilt:
                    quad([ui(0, 1)], [1.0], p.w_tilt_acc / hbar)
            else:
                quad([ui(k, 0), ui(k - 1, 0)], [1.0, -1.0], p.w_jerk / hbar)
                if tilt:
                    quad([ui(k, 1), ui(k - 1, 1)], [1.0, -1.0], p.w_tilt_acc / hbar)
        self.jerk0 = (p.w_jerk / float(h[0]), p.w_tilt_acc / float(h[0]))
        pm = sp.coo_matrix((vals, (rows, cols)), shape=(nv, nv)).tocsc()
        pm.sum_duplicates()
        self.q0 = q
        # constraints
        a_rows: list[int] = []
        a_cols: list[int] = []
        a_vals: list[float] = []
        lo: list[float] = []
        hi: list[float] = []
        r = 0

        def row(entries: list[tuple[int, float]], lo_v: float, hi_v: float) -> None:
            nonlocal r
            for c_, v_ in entries:
                a_rows.append(r)
                a_cols.append(c_)
                a_vals.append(v_)
            lo.append(lo_v)
            hi.append(hi_v)
            r += 1

        # dynamics: ξ_0 = ξ_init; ξ_{k+1} − Φ ξ_k − Γ_u u_k = Γ_w w_k   (bounds set per solve)
        for j in range(nx):
            row([(xi(0, j), 1.0)], 0.0, 0.0)
        self.gw = np.zeros((n, nx))
        for k in range(n):
            phi, gam = disc[float(h[k])]
            self.gw[k] = gam[:, nu]
            for j in range(nx):
                ent = [(xi(k + 1, j), 1.0)]
                ent += [(xi(k, i), -float(phi[j, i])) for i in range(nx) if phi[j, i] != 0.0]
                ent += [(ui(k, i), -float(gam[j, i])) for i in range(nu) if gam[j, i] != 0.0]
                row(ent, 0.0, 0.0)
        self.neq = r
        amax, rmax, tmax = lim.acceleration_mps2, lim.tilt_rate_radps, lim.tilt_rad
        xmax, vmax, tb = lim.position_m, lim.velocity_mps, _tb(lim)
        self.tb = tb
        for k in range(n):
            row([(ui(k, 0), 1.0)], -amax, amax)
            if tilt:
                row([(ui(k, 1), 1.0)], -rmax, rmax)
                row([(xi(k + 1, 2), 1.0)], -tmax, tmax)
        # the seat's angular acceleration: the rate changes by at most θ̈_max·h̄ from one interval to the next (h̄ the
        # spacing of their midpoints), and by θ̈_max·dt from the rate applied last sample (bounds set per solve)
        self.seat = _seat(p)
        self.row_acc0 = -1
        if self.seat is not None:
            acc = self.seat.accel_max
            self.row_acc0 = r
            row([(ui(0, 1), 1.0)], -rmax, rmax)
            for k in range(1, n):
                hbar = 0.5 * (float(h[k - 1]) + float(h[k]))
                row([(ui(k, 1), 1.0), (ui(k - 1, 1), -1.0)], -acc * hbar, acc * hbar)
        self.rows_x = np.arange(r, r + 3 * n, 3)  # rows of x_k, v_k, x_k + T_b v_k for nodes k = 1..N
        for k in range(n):
            row([(xi(k + 1, 0), 1.0)], -xmax, xmax)
            row([(xi(k + 1, 1), 1.0)], -vmax, vmax)
            row([(xi(k + 1, 0), 1.0), (xi(k + 1, 1), tb)], -xmax, xmax)
        self.xmax, self.vmax, self.amax = xmax, vmax, amax
        am = sp.coo_matrix((a_vals, (a_rows, a_cols)), shape=(r, nv)).tocsc()
        self.m = r
        self.l0 = np.array(lo)
        self.u0 = np.array(hi)
        self.settings: dict[str, Any] = dict(
            verbose=False, eps_abs=p.eps_abs, eps_rel=p.eps_rel, max_iter=p.max_iter, polishing=False,
            # adaptive_rho = 1: iteration-based ρ adaptation — deterministic (2 would be timed)
            warm_starting=True, adaptive_rho=1, rho=p.rho, check_termination=p.check_termination,
        )
        if p.time_limit > 0:
            self.settings["time_limit"] = p.time_limit
        self.osqp = osqp.OSQP()
        self.osqp.setup(sp.triu(pm, format="csc"), self.q0.copy(), am, self.l0.copy(), self.u0.copy(),
                        **self.settings)
        self.rho0 = float(self.osqp._solver.get_settings().rho)
        self.rho = self.rho0
        self.lock = threading.Lock()

    def disturbance(self, ax: float, future: FloatArray | None) -> FloatArray:
        """Vehicle specific force held over each interval: ax now, then block means of ``future`` (preview)."""
        w = np.full(self.n, ax)
        if future is not None and self.n > 1:
            need = (self.n - 1) * self.block
            f = np.asarray(future, dtype=np.float64)[:need]
            f = guard_array(f, ax)[0] if f.size else f
            if f.size < need:
                f = np.concatenate([f, np.full(need - f.size, f[-1] if f.size else ax)])
            w[1:] = f.reshape(self.n - 1, self.block).mean(axis=1)
        return w

    def solve(self, s: MpcState, xi0: FloatArray, w: FloatArray, p: MpcParams
              ) -> tuple[str, FloatArray | None, FloatArray | None, float, float, bool]:
        """(status, x, y, ρ after, seconds, bounds widened) for the initial state ``xi0`` and disturbance ``w``."""
        nx = self.nx
        lo = self.l0.copy()
        hi = self.u0.copy()
        lo[:nx] = xi0
        hi[:nx] = xi0
        d = (self.gw * w[:, None]).ravel()
        lo[nx:self.neq] = d
        hi[nx:self.neq] = d
        relaxed = self.widen(xi0, lo, hi)
        if self.seat is not None:
            step = self.seat.accel_max * float(self.h[0])
            lo[self.row_acc0] = s.rate_prev - step
            hi[self.row_acc0] = s.rate_prev + step
        q = self.q0.copy()
        q[self.ou] = -2.0 * self.jerk0[0] * s.a_prev
        if self.nu == 2:
            q[self.ou + 1] = -2.0 * self.jerk0[1] * s.rate_prev
        xw = np.asarray(s.warm_x) if s.warm_x else np.zeros(self.nv)
        yw = np.asarray(s.warm_y) if s.warm_y else np.zeros(self.m)
        with self.lock:
            t0 = time.perf_counter()
            try:
                if self.rho != s.rho:
                    self.osqp._solver.update_rho(s.rho)
                    self.rho = s.rho
                self.osqp.update(q=q, l=lo, u=hi)
                self.osqp.warm_start(x=xw, y=yw)
                res = self.osqp.solve(raise_error=False)
                status = str(res.info.status)
                x = np.array(res.x, dtype=np.float64)
                y = np.array(res.y, dtype=np.float64)
                self.rho = float(self.osqp._solver.get_settings().rho)
            except (ValueError, RuntimeError, osqp.OSQPException) as exc:  # a broken solve falls back, never raises
                status, x, y = f"error: {exc!r}", None, None
                self.rho = math.nan  # unknown: the next solve restores ρ from its state
            dt_s = time.perf_counter() - t0
        return status, x, y, self.rho, dt_s, relaxed

    def widen(self, xi0: FloatArray, lo: FloatArray, hi: FloatArray) -> bool:
        """Widen the x and x + T_b v bounds to a braking backup trajectory when ``xi0`` is outside the set."""
        x, v = float(xi0[0]), float(xi0[1])
        xmax, tb = self.xmax, self.tb
        eps = 1e-9  # rounding of the clipped first node (_first_node_clip)
        if abs(x) <= xmax + eps and abs(v) <= self.vmax + eps and abs(x + tb * v) <= xmax + eps:
            return False  # inside the control-invariant set: the limits themselves are feasible
        r = self.rows_x
        for k in range(self.n):
            h = float(self.h[k])
            a = -math.copysign(min(self.amax, abs(v) / h), v)
            x, v = x + v * h + 0.5 * a * h * h, v + a * h
            for row_, val, lim in ((r[k], x, xmax), (r[k] + 2, x + tb * v, xmax)):
                hi[row_] = max(lim, val)
                lo[row_] = min(-lim, val)
            hi[r[k] + 1] = max(self.vmax, v)
            lo[r[k] + 1] = min(-self.vmax, v)
        return True


_SOLVERS: dict[MpcParams, _Solver] = {}
_SOLVERS_LOCK = threading.Lock()


def _solver(p: MpcParams) -> _Solver:
    with _SOLVERS_LOCK:
        sv = _SOLVERS.get(p)
        if sv is None:
            sv = _SOLVERS[p] = _Solver(p)
        return sv


def _classical() -> Any:
    """The classical washout module, imported lazily (the fallback; services/cueing/classical.py)."""
    return importlib.import_module("services.cueing.classical")


_CLASSICAL_PARAMS: dict[MpcParams, Any] = {}


def _classical_params(p: MpcParams) -> Any:
    cp = _CLASSICAL_PARAMS.get(p)
    if cp is None:
        cp = _CLASSICAL_PARAMS[p] = _classical().params_for(p.limits, p.dt, p.tilt)
    return cp


# --- the API -------------------------------------------------------------------------------------------------


def initial_state(p: MpcParams) -> MpcState:
    sv = _solver(p)
    sp = _seat(p)
    return MpcState(env=EnvelopeState(), last_input=0.0, nonfinite=0, ze=(0.0, 0.0), a_prev=0.0, rate_prev=0.0,
                    warm_x=(), warm_y=(), rho=sv.rho0, classical=_classical().initial_state(_classical_params(p)),
                    solves=0, fallbacks=0, last_solve_s=0.0, max_solve_s=0.0,
                    bust=None if sp is None else _classical().initial_state(seat_cueing.washout_params(sp)))


def _seat(p: MpcParams) -> SeatCueingParams | None:
    """The seat of the model: only with the tilt on (without it the QP has no rotation to plan)."""
    return p.seat if p.tilt and p.seat is not None else None


def _bust_share(s: MpcState, ax: float, p: MpcParams) -> tuple[object, float, float]:
    """(the bust washout's next state, the bust's share of the seat's angle [rad] and rate [rad/s] this sample):
    the seat steps the same classical core on the same ax (services/seat/cueing.py, stage 2)."""
    sp = _seat(p)
    if sp is None:
        return s.bust, 0.0, 0.0
    bs, bc = _classical().step(s.bust, ax, seat_cueing.washout_params(sp))
    c = seat_cueing.gain(sp)
    return bs, c * bc.x, c * bc.v


def _xi0(s: MpcState, sv: _Solver) -> FloatArray:
    e = s.env
    vals = [e.x, e.v, e.tilt, *s.ze] if sv.nx == 5 else [e.x, e.v, *s.ze]
    return np.array(vals, dtype=np.float64)


def _advance(s: MpcState, sv: _Solver, cue: Cue, ax: float) -> tuple[float, float]:
    """The perceived-error otolith state one sample on, with the commanded cue and the true sin(tilt).

    The model is linear in θ (a + g·θ); the true specific force is a + g·sin θ = a + g·θ − g(θ − sin θ), so the
    correction g(θ − sin θ) at the mid-sample tilt is added to the disturbance w (exact for the ZOH model).
    """
    nx, nu, iz = sv.nx, sv.nu, sv.iz
    xi = np.zeros(nx)
    xi[iz:] = s.ze
    u = np.zeros(nu + 1)
    u[0] = cue.a
    w = ax
    if nu == 2:
        th0 = s.env.tilt
        xi[2] = th0
        u[1] = cue.tilt_rate
        th_mid = 0.5 * (th0 + cue.tilt)
        w = ax + G * (th_mid - math.sin(th_mid))
    u[nu] = w
    zn = sv.phi_dt[iz:] @ xi + sv.gam_dt[iz:] @ u
    return float(zn[0]), float(zn[1])


def _step(s: MpcState, ax: float, p: MpcParams, future: FloatArray | None) -> tuple[MpcState, Cue, Prediction | None]:
    sv = _solver(p)
    ax, bad = guard(ax, s.last_input)
    cl = _classical()
    cs, c_cue = cl.step(s.classical, ax, _classical_params(p))
    bs, th_b, rate_b = _bust_share(s, ax, p)
    w = sv.disturbance(ax, future)
    status, x, y, rho, secs, relaxed = sv.solve(s, _xi0(s, sv), w, p)
    lim, dt = p.limits, p.dt
    ok = status == "solved" and x is not None and y is not None and secs <= p.max_solve_s and np.isfinite(x).all()
    e = s.env
    pred: Prediction | None = None
    if ok:
        assert x is not None
        a = _first_node_clip(float(x[sv.ou]), e.x, e.v, dt, lim, sv.tb)
        rate = 0.0
        if sv.nu == 2:
            rate = min(max(float(x[sv.ou + 1]), -lim.tilt_rate_radps), lim.tilt_rate_radps)
            if sv.seat is not None:  # within what the seat's angular acceleration reaches in one sample
                step = sv.seat.accel_max * dt
                rate = min(max(rate, s.rate_prev - step), s.rate_prev + step)
        # x, v, tilt from a and the rate by constant-acceleration integration (the envelope's own model)
        ref = Cue(e.x + e.v * dt + 0.5 * a * dt * dt, e.v + a * dt, a, e.tilt + rate * dt, rate)
        pred = _prediction(sv, x, status, secs, relaxed)
    else:  # the classical fallback's tilt is its own channel: the seat adds the bust's share to it
        ref = c_cue._replace(tilt=c_cue.tilt + th_b, tilt_rate=c_cue.tilt_rate + rate_b)
    env, seat_cue = envelope_step(e, ref, EnvelopeParams(limits=lim, dt=dt))  # with a seat model: the seat's motion
    ze = _advance(s, sv, seat_cue, ax)
    cue = seat_cue._replace(tilt=seat_cue.tilt - th_b, tilt_rate=seat_cue.tilt_rate - rate_b)  # less the bust's
    wx, wy, rho_s = s.warm_x, s.warm_y, s.rho
    if status == "solved" and x is not None and y is not None and np.isfinite(x).all() and np.isfinite(y).all():
        wx, wy, rho_s = tuple(x.tolist()), tuple(y.tolist()), rho
    ns = MpcState(env=env, last_input=ax, nonfinite=s.nonfinite + int(bad), ze=ze, a_prev=seat_cue.a,
                  rate_prev=seat_cue.tilt_rate, warm_x=wx, warm_y=wy, rho=rho_s, classical=cs,
                  solves=s.solves + int(ok), fallbacks=s.fallbacks + int(not ok), last_solve_s=secs,
                  max_solve_s=max(s.max_solve_s, secs), bust=bs)
    return ns, cue, pred


def _first_node_clip(a: float, x: float, v: float, h: float, lim: MotionLimits, tb: float) -> float:
    """Clip the applied acceleration so the state one sample on is exactly inside the QP's constraint set.

    OSQP meets the constraints only to its tolerance (the primal residual); clipping a_0 to the interval that keeps
    |x₁| ≤ x_max, |v₁| ≤ v_max, |x₁ + T_b v₁| ≤ x_max (each linear in a) keeps the platform in the invariant set, so
    the next QP needs no widened bounds. Empty interval (state already outside): the QP's value is kept.
    """
    lo, hi = -lim.acceleration_mps2, lim.acceleration_mps2
    for c0, c1, bound in ((x + v * h, 0.5 * h * h, lim.position_m), (v, h, lim.velocity_mps),
                          (x + v * h + tb * v, 0.5 * h * h + tb * h, lim.position_m)):
        if c1 > 0:  # |c0 + c1·a| ≤ bound
            lo, hi = max(lo, (-bound - c0) / c1), min(hi, (bound - c0) / c1)
    if lo > hi:
        return min(max(a, -lim.acceleration_mps2), lim.acceleration_mps2)
    return min(max(a, lo), hi)


def _prediction(sv: _Solver, x: FloatArray, status: str, secs: float, relaxed: bool) -> Prediction:
    n, nx, nu = sv.n, sv.nx, sv.nu
    xs = x[: (n + 1) * nx].reshape(n + 1, nx)
    us = x[sv.ou: sv.ou + n * nu].reshape(n, nu)
    zero = np.zeros(n + 1)
    return Prediction(
        status=status, t=np.concatenate([[0.0], np.cumsum(sv.h)]), x=xs[:, 0].copy(), v=xs[:, 1].copy(),
        tilt=xs[:, 2].copy() if nx == 5 else zero, perceived_error=xs[:, sv.iz:] @ sv.co,
        a=us[:, 0].copy(), tilt_rate=us[:, 1].copy() if nu == 2 else np.zeros(n),
        prim_res=float(sv.osqp._solver.info.prim_res), relaxed=relaxed, h=sv.h.copy(), solve_s=secs)


def step(s: MpcState, ax: float, p: MpcParams, preview: FloatArray | None = None) -> tuple[MpcState, Cue]:
    """One sample. ``preview``: the vehicle's future samples (ax at t+dt, t+2dt, …) for preview mode; None: causal."""
    ns, cue, _ = _step(s, ax, p, preview)
    return ns, cue


def predict(s: MpcState, ax: float, p: MpcParams, preview: FloatArray | None = None) -> Prediction | None:
    """The QP's predicted trajectory for this sample (None when the sample would fall back), state unchanged."""
    return _step(s, ax, p, preview)[2]


def run(ax: FloatArray, p: MpcParams, s: MpcState | None = None, preview: bool = False
        ) -> tuple[FloatArray, MpcState]:
    """The whole trace, one QP per sample (the same code as :func:`step`; no vectorisation is possible).

    ``preview=True``: each sample sees the rest of ``ax`` over the horizon (held at its last value past the end).
    """
    s = initial_state(p) if s is None else s
    ax = np.asarray(ax, dtype=np.float64)
    out = np.empty((ax.size, 5))
    if preview:
        clean, _, _ = guard_array(ax, s.last_input)
        sv = _solver(p)
        need = (sv.n - 1) * sv.block
        for k in range(ax.size):
            s, c, _ = _step(s, float(ax[k]), p, clean[k + 1: k + 1 + need])
            out[k] = c
    else:
        for k in range(ax.size):
            s, c, _ = _step(s, float(ax[k]), p, None)
            out[k] = c
    return out, s


def solve_stats(s: MpcState) -> dict[str, float | int]:
    """Counters and measured solve times of a state (the times are wall clock: report them, never assert them)."""
    return {"solves": s.solves, "fallbacks": s.fallbacks, "last_solve_s": s.last_solve_s,
            "max_solve_s": s.max_solve_s}
