"""Plant models of the three drives (issue 6): rail, seat and steering wheel, each with its drive's current loop.

Source: the paper (seed 000_daa77c823780d990), §II.B (figures), §II.D eq. (1)–(22) and appendix VI (parameters).
All three axes are written in the paper's form, "motor torque = reflected inertia·q̈ + friction + load", in the
axis' SI joint coordinate q (rail: cabin position x [m], forward +; seat: tilt θ [rad], backwards +; wheel: angle
[rad], counter-clockwise +)::

    armature (1), (3), (12)    L di/dt = u − R i − k_emf q̇            k_emf = 2π N k_e/p (rail), 2π l N k_e/p (seat)
    mechanics (11), (21)       J q̈ = k_t i − f q̇ − C tanh(q̇/v_ε) + T_g(q) − T_ẍ(q) + G_load·load

Rail, eq. (11) (per metre of cabin travel; the paper's J_1, f_1)::

    J = 2πN/p J_a + 2π/(pN) J_s + p/(2πηN) M            [N·m per m/s² = kg·m]
    f = 2πN/p f_a + p/(2πηN) f_x                         [N·m per m/s]
    C = f_s/N                                            [N·m]   Coulomb torque of the screw-nut, see below
    G_load = p/(2πηN)                                    [N·m per N] load = external force on the cabin

Seat, eq. (14)–(22), derived again from (19), (20) and the screw relation T_t2 = p/(2πη) F_t2 (14): the nut
moves l·θ (small-angle lever, eq. (20)), so ω_s = 2πl/p θ̇, ω_a = N ω_s and, from (19),
F_t2 = [(J_t + m_t ρ²) θ̈ + m_t ρ (ẍ cos(θ+φ) − g sin(θ+φ))]/l. With (2), (5)::

    k_t i = J θ̈ + f θ̇ + p/(2πη l N) m_t ρ (ẍ cos(θ+φ) − g sin(θ+φ))
    J = 2πlN/p J_a + 2πl/(pN) J_s + p/(2πη l N) (J_t + m_t ρ²)     [N·m per rad/s²]

    Dimensions: 2πlN/p and p/(2πηlN) are both dimensionless (m/m), so every term of J is kg·m² — eq. (22)'s J_2
    with the factor p/(2πη l N) on (J_t + m_t ρ²) is right as printed. T_g(θ) = G_s m_t g ρ sin(θ+φ) and
    T_ẍ(θ) = G_s m_t ρ cos(θ+φ) ẍ with G_s = p/(2πη l N); load = external moment about the seat axis, G_load = G_s.
    C = f_a + f_s/N (both Coulomb, see below), f = 0.

Steering wheel (no data in the paper; a direct-drive brushless motor, values stated in :class:`WheelParams`)::

    J ω̇ = k_t i − b ω − C tanh(ω/ω_ε) + T_hand − T_stop,  T_stop = k_s·(|q| − q_max) + c_s·q̇ beyond ±q_max (≥ 0)

Corrections of the printed paper (each checked by dimension or against the paper's own figures):

* k_e "V/rpm" is V/krpm: 15.2 V/krpm = 0.1452 V·s/rad, exactly the RX320's k_t = 0.145 N·m/A (a sinusoidal
  brushless motor has k_e = k_t in SI). NX620: 135 V/krpm = 1.289 V·s/rad, 20 % above its printed k_t = 1.07;
  both are kept as printed (k_t for torque, k_e for the back-emf).
* f_x1 "N·m" is N·s/m (eq. (4): M ẍ + f_x1 ẋ = F_x1).
* eq. (11): the third term of f_1 prints f_s1; by dimension (p/(2πηN) converts a force into a torque) it is f_x1.
* f_s1 = 0.0405 "N·m" is a Coulomb torque, not a viscous coefficient: as N·m·s/rad it would reflect to
  2π/p·f_s1 = 10.2 N·m per m/s, i.e. 40 N·m at the paper's 3.95 m/s — three times the 14 N·m the NX620 gives at
  the peak current that produces 1.32 g — so the paper's peak speed would be unreachable. Same for the seat:
  f_a2 = f_s2 = 0.05 "N·m" as viscous terms would give 2πlN/p·f_a2 = 50 N·m·s/rad, 75 N·m at 1.5 rad/s against
  a 3.9 N·m peak; as Coulomb torques they cost 0.06 N·m. f_a1 ≈ 0 stays a (zero) viscous term.
* Appendix B (seat) is garbled ("J_t2 = 17.71 kg.m², f_s2 = 17.71 kg.m², f_s3 = 10.01 0.05N.m"): read as
  J_t2 = 17.71 kg·m² (inertia of seat + driver about their centre of gravity G, as eq. (15)–(18) use it — the
  text of (18) calls it "the whole seat and driver mass") and f_s2 = 0.05 N·m; "f_s3 = 10.01" is dropped.
* eq. (21) prints "− p/(2πηlN) m_t f(x, θ)"; the balance (19) gives "+": the gravity moment m_t g ρ sin(θ+φ)
  acts with the screw force F_t2 l on the same side of (19), so it must *reduce* the motor torque needed when
  sin(θ+φ) > 0. We follow (19).
* Sign of θ: minisim's seat angle is positive *backwards* (messages.SeatSetpoint); the paper's θ, with x
  forward, is positive forwards — eq. (38)–(39) and §III.D: a forward acceleration rocks the bust backwards,
  θ̈ = −m_t ẍ ρ cos(θ+φ)/(J_t + m_t ρ²) < 0 with φ = −π/6. The plant therefore uses θ = −q for its position
  q: T_g(q) = −G_s m_t g ρ sin(φ − q), T_ẍ(q) = +G_s m_t ρ cos(φ − q) ẍ. With φ = −π/6 gravity pulls the seat
  backwards (towards +q; holding current < 0) and a forward cabin acceleration tips it backwards.
* eq. (6): p_1 "tread (mm)" is the screw pitch in metres (appendix: 0.025 m).

Drive (each axis): a digital PI current loop sampled at the substep rate (dt/substeps; 10 kHz by default, the
usual PWM/current-loop rate of servo drives) on the armature voltage of eq. (1), with back-emf feed-forward
k_emf·q̇, gains K_p = L ω_c (ω_c = 2π·1 kHz, capped at the sampling's deadbeat gain) and an integral gain
(1 − e^(−hR/L))·K_p per sample — the discrete form of K_i = R ω_c whose zero cancels the ZOH armature pole
exactly, so the current follows its reference with one real pole (0.38 per 0.1 ms on the rail) and no overshoot.
The output voltage is limited to ±bus_voltage. Anti-windup by integrator tracking: while the voltage is limited,
the integral term is set to R·i, its steady-state value (with the cancellation, z − R·i is a mode that decays only
at R/L — 7.8 ms on the rail — so any windup would show as a slow current overshoot). The current
reference is the demand clamped to ±current_peak, reduced by an i²t foldback to ±current_continuous: the full
peak current is available for ``peak_time`` seconds from cold (i²t account A = ∫(i² − I_c²)dt reaching the budget
B = (I_pk² − I_c²)·peak_time), then over the next FOLDBACK_BAND·B the limit falls continuously to the continuous
current, as lim² − I_c² = (I_pk² − I_c²)·√(x/band), x = (1 + band − A/B): under a sustained demand
dx/dt = −√(x/band)/peak_time, so the limit reaches I_c in exactly 2·band·peak_time (0.4 s after the 2 s of peak),
with no switching (a limit that jumps chatters when the demand sits above I_c). Cooling: A decreases at
I_c² − i² when i < I_c.

Integration: per substep the voltage (PWM average) and the non-linear torques (Coulomb, gravity, load, end-stop
spring) are held, and the linear part (i, q̇, q) is advanced with its exact zero-order-hold discretisation
(matrix exponential, cached per parameters and substep): the electrical pole L/R needs no small step, step_voltage
reproduces eq. (13) to rounding, and only the (physical) discrete current loop sets the smallest substep count —
the current-loop gain is capped at the deadbeat gain of the sampling rate (≥ 7 substeps at dt = 1 ms keep ω_c).

End stops: rail and seat have hard inelastic stops (position clamped at ±end_stop, velocity into the stop zeroed);
the wheel's end of lock is a stiff spring + damper. Either sets ``end_stop`` in the state returned by the step.

Capability (figures of §II.B; checked in tests/platform/test_plant.py, g = 9.81 m/s² as in the appendix):

* rail: J_1 = 1.085 kg·m, so 1.32 g needs (J_1·1.32 g + f_s1)/k_t = 13.1 A and 0.66 g needs 6.6 A. The peak speed
  3.95 m/s is √(2·1.32 g·0.6 m) = 3.94 m/s — what peak acceleration gives over half the rail, from an end to the
  centre. At 3.95 m/s the motor turns at 993 rad/s (9480 rpm) and the back-emf is 1280 V: with the printed k_e the
  paper's figure needs a bus above 1.31 kV (1.40 kV here); a real NX620 drive on a 560 V bus would top out at
  ≈ 1.6 m/s.
* seat: J_2 = 0.537 kg·m² (94 % of it the RX320 rotor seen through the 1005:1 motor-to-seat ratio); the vestibule
  figures θ̈ = 0.127 g/0.95 m = 1.31 rad/s² and 0.662 g/0.95 m = 6.84 rad/s² need 4.9 A and 25.3 A, plus the
  holding current against gravity (≤ 1.6 A over ±10°) and the Coulomb torque (0.41 A), so that even the direction
  against gravity reaches the figure: 6.9 A continuous and 27.3 A peak.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.common.jit import kernel
from services.platform.params import (
    G_PAPER,
    V_PER_KRPM,
    PlantParams,
    RailParams,
    SeatParams,
    WheelParams,
    load_platform,
)

__all__ = [
    "DEFAULT_SUBSTEPS",
    "FOLDBACK_BAND",
    "G_PAPER",
    "RUN_COLUMNS",
    "V_PER_KRPM",
    "PlantParams",
    "PlantState",
    "RailParams",
    "SeatParams",
    "WheelParams",
    "holding_current",
    "initial_state",
    "load_platform",
    "rail_transfer_function",
    "run",
    "step",
    "step_voltage",
    "torque_to_accel",
]

DEFAULT_SUBSTEPS = 10  # at dt = 1 ms: 10 kHz current loop (closed-loop pole 0.38 on the rail, 0.37 on the seat)
FOLDBACK_BAND = 0.1  # [-] the i²t limit falls from peak to continuous over this share of the i²t budget
RUN_COLUMNS = ("position", "velocity", "acceleration", "current", "torque", "i2t", "end_stop", "voltage")
"""Columns of :func:`run`'s output (SI; end_stop 0/1)."""




class PlantState(NamedTuple):
    """State of one axis after a step (SI in the axis' joint coordinate)."""

    position: float  # [m | rad]
    velocity: float  # [m/s | rad/s]
    acceleration: float  # [m/s² | rad/s²] mean over the last step, (v_end − v_start)/dt
    current: float  # [A] armature current
    torque: float  # [N·m] motor electromagnetic torque k_t·i
    i2t: float  # [-] thermal account / budget: 0 cold, 1 = the foldback starts, 1 + FOLDBACK_BAND = continuous
    end_stop: bool  # an end stop was touched in the last step
    voltage: float = 0.0  # [V] armature voltage applied in the last substep
    integrator: float = 0.0  # [V] integral term of the current-loop PI


def initial_state(p: PlantParams, position: float = 0.0, current: float = 0.0) -> PlantState:
    """At rest at ``position`` with the current loop settled at ``current`` (e.g. :func:`holding_current`)."""
    if not (math.isfinite(position) and abs(position) <= p.end_stop):
        raise ValueError(f"position must be within ±end_stop ({p.end_stop}), got {position!r}")
    if not (math.isfinite(current) and abs(current) <= p.current_peak):
        raise ValueError(f"current must be within ±current_peak ({p.current_peak}), got {current!r}")
    return PlantState(position, 0.0, 0.0, current, p.k_t * current, 0.0, False, p.R * current, p.R * current)


def holding_current(p: PlantParams, position: float = 0.0) -> float:
    """[A] current that balances gravity at rest at ``position`` (seat: −T_g(q)/k_t; 0 for rail and wheel)."""
    if isinstance(p, SeatParams):
        return p.gravity_gain * math.sin(p.phi - position) / p.k_t
    return 0.0


def torque_to_accel(p: PlantParams) -> float:
    """[SI/s² per N·m] joint acceleration per N·m of motor torque, friction-free: 1/J_1, 1/J_2 or 1/J."""
    return 1.0 / p.inertia


def rail_transfer_function(p: RailParams) -> tuple[list[float], list[float]]:
    """Eq. (13) X/U_1 = k_t/(s[(J_1 s + f_1)(L s + R) + 2πN/p k_e k_t]): numerator, denominator (descending s).

    Linear part only: the Coulomb torque f_s is not in eq. (13).
    """
    j, f = p.inertia, p.viscous
    return [p.k_t], [j * p.L, j * p.R + f * p.L, f * p.R + p.emf * p.k_t, 0.0]


# --- integrator -------------------------------------------------------------------------------------------------

# per (params, dt, substeps): (params, coefficients) — the params object is kept so its id cannot be reused
_CACHE: dict[tuple[int, float, int], tuple[PlantParams, NDArray[np.float64]]] = {}


def _zoh(p: PlantParams, h: float) -> list[float]:
    """Exact ZOH discretisation of x = (i, q̇, q) with inputs (u [V], τ [N·m at the motor]) over h."""
    from scipy.linalg import expm

    a = np.zeros((5, 5))
    a[0, 0] = -p.R / p.L
    a[0, 1] = -p.emf / p.L
    a[0, 3] = 1.0 / p.L
    a[1, 0] = p.k_t / p.inertia
    a[1, 1] = -p.viscous / p.inertia
    a[1, 4] = 1.0 / p.inertia
    a[2, 1] = 1.0
    e = expm(a * h)
    return [float(e[r, c]) for r in range(3) for c in (0, 1, 3, 4)]


def _coefficients(p: PlantParams, dt: float, substeps: int) -> NDArray[np.float64]:
    key = (id(p), dt, substeps)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is p:
        return hit[1]
    if not (isinstance(p, RailParams | SeatParams | WheelParams)):
        raise TypeError(f"unsupported parameters {type(p).__name__}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    h = dt / substeps
    # Digital PI on the ZOH-exact armature model i' = a i + b (u − e), a = exp(−hR/L), b = (1 − a)/R. With the
    # integral gain (1 − a) K_p per sample (the discrete form of K_i = R ω_c) the integral's zero cancels the
    # pole a exactly: w = z − R i then decays as a^k whatever the reference, and i follows the reference with
    # the single pole 1 − b K_p. K_p = L ω_c, capped at the deadbeat gain 1/b (sampling limits the bandwidth),
    # so the loop never rings nor overshoots whatever the substep.
    a = math.exp(-h * p.R / p.L)
    b = (1.0 - a) / p.R
    kp = min(p.L * 2.0 * math.pi * p.current_bandwidth, 1.0 / b)
    kih = (1.0 - a) * kp
    phi = _zoh(p, h)
    ic, ipk = p.current_continuous, p.current_peak
    budget = (ipk * ipk - ic * ic) * p.peak_time  # [A²·s] i²t above I_c² before the foldback starts
    if budget <= 0.0:
        budget = 1.0  # I_pk = I_c: no foldback needed (the limit is I_c either way)
    if isinstance(p, SeatParams):
        grav, coup, phase = p.gravity_gain, p.coupling_gain, p.phi
    else:
        grav, coup, phase = 0.0, 0.0, 0.0
    if isinstance(p, WheelParams):
        hard, ks, cs, coulomb = 0.0, p.stop_stiffness, p.stop_damping, p.coulomb
    else:
        hard, ks, cs, coulomb = 1.0, 0.0, 0.0, p.coulomb
    coef = np.array((kp, kih, p.bus_voltage, p.emf if p.emf_feedforward else 0.0, ic, ipk, ic * ic, h / budget,
                     1.0 + FOLDBACK_BAND, (ipk * ipk - ic * ic) / math.sqrt(FOLDBACK_BAND), coulomb,
                     1.0 / p.velocity_epsilon, p.load_gain, grav, coup, phase, p.end_stop, hard, ks, cs, p.k_t, p.R,
                     *phi), dtype=np.float64)
    if len(_CACHE) > 64:
        _CACHE.clear()
    _CACHE[key] = (p, coef)
    return coef


STATE_SIZE = 9
"""A plant state as the kernels hold it: the fields of :class:`PlantState` in order, end_stop 0.0/1.0."""


@kernel("void(float64[::1], float64, float64, int64, float64[::1], float64, float64, boolean, float64)")
def advance(x: NDArray[np.float64], demand: float, dt: float, n: int, k: NDArray[np.float64], load: float,
            rail_accel: float, open_loop: bool, voltage: float) -> None:
    """n substeps of ``dt``/n on the state ``x`` (in place); ``open_loop``: ``voltage`` applied, no current loop
    and no limits, else the current loop tracks ``demand`` [A]. ``k``: :func:`_coefficients`."""
    kp, kih, vbus, kff, ic, ipk, ic2, dth, band_end, slope = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8], k[9]
    coulomb, inv_eps, load_gain, grav, coup, phase, qmax, hard, ks, cs = (k[10], k[11], k[12], k[13], k[14], k[15],
                                                                          k[16], k[17], k[18], k[19])
    kt, res = k[20], k[21]
    aii, aiv, biu, bit, avi, avv, bvu, bvt, aqi, aqv, bqu, bqt = (k[22], k[23], k[24], k[25], k[26], k[27], k[28],
                                                                  k[29], k[30], k[31], k[32], k[33])
    q, v, i, th, u, z = x[0], x[1], x[3], x[5], x[7], x[8]
    v0 = v
    hit = False
    sat = False
    tau_load = load_gain * load
    for _ in range(n):
        if not open_loop:
            # i²t foldback: full peak up to th = 1, then lim² − I_c² ∝ √(distance to th = 1 + FOLDBACK_BAND)
            if th <= 1.0:
                lim = ipk
            elif th >= band_end:
                lim = ic
            else:
                lim = math.sqrt(ic2 + slope * math.sqrt(band_end - th))
            r = demand if -lim <= demand <= lim else (lim if demand > 0.0 else -lim)
            err = r - i
            uu = kp * err + z + kff * v
            sat = True  # voltage limit; anti-windup: the integral tracks the resistive drop R·i (below)
            if uu > vbus:
                u = vbus
            elif uu < -vbus:
                u = -vbus
            else:
                u = uu
                z += kih * err
                sat = False
            th += (i * i - ic2) * dth
            if th < 0.0:
                th = 0.0
            elif th > band_end:
                th = band_end
        else:
            u = voltage
        tau = tau_load - coulomb * math.tanh(v * inv_eps)
        if grav != 0.0:
            # the paper's θ is backwards-negative; ours (q) backwards-positive: θ = −q in eq. (19)
            tau += -grav * math.sin(phase - q) + coup * math.cos(phase - q) * rail_accel
        if hard == 0.0:  # spring-damper end of lock (wheel)
            if q > qmax:
                tau -= max(0.0, ks * (q - qmax) + cs * v)
                hit = True
            elif q < -qmax:
                tau += max(0.0, ks * (-qmax - q) - cs * v)
                hit = True
        i, v, q = (aii * i + aiv * v + biu * u + bit * tau,
                   avi * i + avv * v + bvu * u + bvt * tau,
                   q + aqi * i + aqv * v + bqu * u + bqt * tau)
        if sat:
            z = res * i
        if hard != 0.0:  # inelastic stops (rail, seat)
            if q > qmax:
                q = qmax
                if v > 0.0:
                    v = 0.0
                hit = True
            elif q < -qmax:
                q = -qmax
                if v < 0.0:
                    v = 0.0
                hit = True
        elif q > qmax or q < -qmax:
            hit = True
    x[0] = q
    x[1] = v
    x[2] = (v - v0) / dt
    x[3] = i
    x[4] = kt * i
    x[5] = th
    x[6] = 1.0 if hit else 0.0
    x[7] = u
    x[8] = z


@kernel("void(float64[::1], float64, float64, int64, float64[::1], float64, float64)")
def advance_current(x: NDArray[np.float64], demand: float, dt: float, n: int, k: NDArray[np.float64], load: float,
                    rail_accel: float) -> None:
    """:func:`advance` with the current loop tracking ``demand`` [A] (NaN: 0)."""
    advance(x, demand if demand == demand else 0.0, dt, n, k, load, rail_accel, False, 0.0)


def to_array(s: PlantState) -> NDArray[np.float64]:
    """``s`` as a kernel's state array (:data:`STATE_SIZE` float64)."""
    return np.array(s, dtype=np.float64)


def from_array(x: NDArray[np.float64]) -> PlantState:
    q, v, a, i, t, th, hit, u, z = x.tolist()
    return PlantState(q, v, a, i, t, th, hit != 0.0, u, z)


def step(s: PlantState, current_demand: float, dt: float, p: PlantParams, load: float = 0.0,
         substeps: int = DEFAULT_SUBSTEPS, rail_accel: float = 0.0) -> PlantState:
    """Advance one axis by ``dt`` with its drive's current loop tracking ``current_demand`` [A].

    The demand is clamped to ±current_peak and, through the i²t account, to ±current_continuous; a NaN demand is
    taken as 0. ``load``: rail — external force on the cabin [N], forward +; seat — external moment about the
    seat axis [N·m], θ +; wheel — the driver's hand torque [N·m], counter-clockwise +. ``rail_accel``: the
    cabin's acceleration ẍ [m/s²] felt by the seat (eq. (19)); ignored by the other axes.
    """
    k = _coefficients(p, dt, substeps)
    x = to_array(s)
    advance_current(x, float(current_demand), float(dt), substeps, k, float(load), float(rail_accel))
    return from_array(x)


def step_voltage(s: PlantState, voltage: float, dt: float, p: PlantParams, load: float = 0.0,
                 substeps: int = DEFAULT_SUBSTEPS, rail_accel: float = 0.0) -> PlantState:
    """Advance by ``dt`` with the armature voltage ``voltage`` [V] applied open loop (no current loop, no current
    or voltage limits, i²t unchanged); the end stops still act. With f_s = 0 the rail is exactly eq. (13)."""
    k = _coefficients(p, dt, substeps)
    x = to_array(s)
    advance(x, 0.0, float(dt), substeps, k, float(load), float(rail_accel), True, float(voltage))
    return from_array(x)


@kernel("void(float64[::1], float64[::1], float64[::1], float64, int64, float64[::1], float64[::1], float64[:, ::1])")
def _run(x: NDArray[np.float64], currents: NDArray[np.float64], loads: NDArray[np.float64], dt: float, n: int,
         k: NDArray[np.float64], accs: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    for j in range(currents.shape[0]):
        advance_current(x, currents[j], dt, n, k, loads[j], accs[j])
        for c in range(out.shape[1]):
            out[j, c] = x[c]


def run(currents: ArrayLike, dt: float, p: PlantParams, s: PlantState | None = None,
        load: float | ArrayLike = 0.0, substeps: int = DEFAULT_SUBSTEPS,
        rail_accel: float | ArrayLike = 0.0) -> tuple[NDArray[np.float64], PlantState]:
    """Step through ``currents`` [A] (1-D); ``load``/``rail_accel`` scalars or arrays of the same length.

    Returns the (N, len(RUN_COLUMNS)) outputs and the final state; identical to a loop of :func:`step`.
    """
    c = np.array(currents, dtype=np.float64)
    if c.ndim != 1:
        raise ValueError(f"currents must be 1-D, got shape {c.shape}")
    n = c.shape[0]
    loads = np.array(np.broadcast_to(np.asarray(load, dtype=np.float64), (n,)))
    accs = np.array(np.broadcast_to(np.asarray(rail_accel, dtype=np.float64), (n,)))
    state = initial_state(p) if s is None else s
    k = _coefficients(p, dt, substeps)
    out = np.empty((n, len(RUN_COLUMNS)))
    x = to_array(state)
    _run(x, c, loads, float(dt), substeps, k, accs, out)
    return out, from_array(x)
