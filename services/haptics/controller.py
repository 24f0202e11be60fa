"""Bilateral controller of the force-feedback steering wheel (paper §II.C: "a bilateral controller emulating both
the mechanical linkage and the tire/road interaction").

Teleoperation structure: the motorised cabin wheel is the master; the slave is a virtual rack (the rack, tie rods
and road wheels referred to the pinion, :class:`~services.haptics.twoport.LinkageParams`) simulated inside the
controller; the column torsion bar is the virtual coupling between them. From the measured wheel angle θ_w and
velocity ω_w (drives axis 3, counter-clockwise +) the controller integrates the slave and returns the torsion
bar's reaction as the motor torque (position–force / "virtual coupling" scheme, Colgate et al. 1995)::

    T_tb  = k (θ_w − θ_p) + c (ω_w − ω_p)                                    torsion bar, twist wheel − pinion
    J_r ω̇_p = T_tb − (b_r + b_v(v)) ω_p − C_r tanh(ω_p/ω_c) + e(M, ω_p) M/n − T_lock(θ_p, ω_p)
    τ_link = −⟨T_tb⟩ − b_w ω_w                                              motor torque (mean over the step)
    τ      = rate_limit(sat(τ_link − α ω_w))                                α from the passivity controller

with b_v(v) the speed-dependent damping (:func:`speed_damping`), C_r the rack's Coulomb friction, T_lock the
end-of-lock stops (one-sided spring + damper beyond ±``lock_angle``), M the front-axle aligning moment
(``VehicleState.aligning_torque``, counter-clockwise +) and e the gear's direction-dependent efficiency
(:func:`gear_factor`; η_b when the road drives or the wheel is held, 1/η_f when the driver steers against M).
The steering wheel's inertia is the physical rim's (the controller does not feed acceleration back).

Steady state (ω = 0): T_tb = e M/n with e = η_b, so the wheel holds the aligning moment through the gear ratio and
efficiency, τ = η_b M/n (:func:`steady_torque`); steering slowly against M it costs M/(η_f n) plus the friction.

Saturation. The aligning moment's torque at the pinion and the virtual coupling's torque are capped at the motor's
``torque_max`` inside the model: the virtual rack is driven by what the wheel can actually be given. A
torque-capped spring is still elastic (a flat-topped characteristic, a function of the twist only), so the rendered
network stays passive; clipping only the output would leave the virtual rack driven by a torque the port never
delivered, and its release would then return energy that never came in. The torque-rate limit has no such
counterpart: its (small) effect on the energy is the passivity controller's business.

Integration: ``substeps`` semi-implicit Euler steps per sample, the wheel angle extrapolated as θ_w + ω_w t
within the sample (its best estimate while the torque is held). Every term is in steering-wheel units (rad,
N·m at the pinion, which turns with the wheel: the column ratio is 1). Pure functions, state passed explicitly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.common.jit import kernel, per_object
from services.common.params import CONFIG_DIR, load_params
from services.haptics import passivity
from services.haptics.passivity import PassivityParams, PassivityState
from services.haptics.twoport import LinkageParams

__all__ = [
    "RUN_COLUMNS",
    "ControllerParams",
    "ControllerState",
    "HapticsParams",
    "Output",
    "gear_factor",
    "initial_state",
    "load_haptics_params",
    "run",
    "speed_damping",
    "steady_torque",
    "step",
    "stored_energy",
]


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Rendering settings of the bilateral controller."""

    dt: float = 0.001  # [s] sample period (1 kHz, the haptics loop)
    substeps: int = 4  # [-] virtual-rack integration steps per sample (0.25 ms)
    damping_standstill: float = 0.05  # [N·m·s/rad] speed-dependent damping at the pinion at v = 0
    damping_high_speed: float = 0.25  # [N·m·s/rad] … reached at ``damping_speed`` and above (free-control
    #                                   stability at speed, like an EPS damping map)
    damping_speed: float = 30.0  # [m/s]
    friction_velocity: float = 0.02  # [rad/s] ω_c, Coulomb smoothing C_r tanh(ω_p/ω_c)
    efficiency_velocity: float = 0.05  # [rad/s] ω_e, blend of the gear efficiency from η_b (held) to 1/η_f
    lock_angle: float = 7.33  # [rad] end of lock at the wheel, ±420° (inside the cabin wheel's ±450° hard stop)
    lock_stiffness: float = 500.0  # [N·m/rad] end-of-lock spring on the virtual pinion
    lock_damping: float = 2.0  # [N·m·s/rad] end-of-lock damper (only pushes out of the stop)
    torque_max: float = 8.0  # [N·m] motor torque saturation (cabin wheel: 10 N·m peak, 4 N·m continuous)
    torque_rate_max: float = 2000.0  # [N·m/s] torque-rate saturation (8 N·m in 4 ms)

    def __post_init__(self) -> None:
        for name in ("dt", "damping_speed", "friction_velocity", "efficiency_velocity", "lock_angle",
                     "torque_max", "torque_rate_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("damping_standstill", "damping_high_speed", "lock_stiffness", "lock_damping"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")


@dataclass(frozen=True, slots=True)
class HapticsParams:
    """Everything of config/haptics.toml: [linkage], [controller], [passivity]."""

    linkage: LinkageParams = field(default_factory=LinkageParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    passivity: PassivityParams = field(default_factory=PassivityParams)


def load_haptics_params(path: str | Path | None = None) -> HapticsParams:
    """Defaults overridden by a TOML file (default config/haptics.toml); errors name the file and field."""
    return load_params(HapticsParams, CONFIG_DIR / "haptics.toml" if path is None else path)


class ControllerState(NamedTuple):
    pinion: float  # [rad] virtual pinion angle θ_p (steering-wheel units)
    pinion_rate: float  # [rad/s] ω_p
    torque: float  # [N·m] motor torque commanded at the last sample (held over the current interval)
    wheel_angle: float  # [rad] wheel angle measured at the last sample
    road_work: float  # [J] work of the aligning moment on the virtual rack over the current interval
    po: PassivityState  # passivity observer/controller


class HapticsInput(NamedTuple):
    """One sample of the controller's inputs (the shape of the cueing cores' ``step(s, u, p)``)."""

    wheel_angle: float  # [rad] measured (Kalman-filtered) steering-wheel angle, counter-clockwise +
    wheel_velocity: float  # [rad/s]
    aligning: float  # [N·m] aligning moment of the front tyres (vehicle/state.aligning_torque)
    speed: float  # [m/s] vehicle speed


class Output(NamedTuple):
    torque: float  # [N·m] motor torque command, counter-clockwise +
    injected_damping: float  # [N·m·s/rad] α of the passivity controller at this sample
    energy: float  # [J] observed energy E(n)
    column_torque: float  # [N·m] torsion-bar torque (what a torque sensor in the column would read)
    saturated: bool  # a torque limit acted (output, rate, coupling or road torque at ±torque_max)


RUN_COLUMNS = ("torque", "injected_damping", "energy", "column_torque", "saturated", "pinion", "pinion_rate")
"""Columns of :func:`run`'s output."""


def speed_damping(speed: float, p: ControllerParams) -> float:
    """[N·m·s/rad] b_v(v): linear from ``damping_standstill`` at rest to ``damping_high_speed`` at
    ``damping_speed`` and above."""
    x = min(abs(speed) / p.damping_speed, 1.0)
    return p.damping_standstill + (p.damping_high_speed - p.damping_standstill) * x


def gear_factor(aligning: float, pinion_rate: float, lp: LinkageParams, cp: ControllerParams) -> float:
    """e of the lossy gear for the aligning moment: η_b when the road does work or nothing moves (M ω_p ≥ 0),
    rising continuously to 1/η_f as the pinion moves against M (the driver does the work)."""
    against = -pinion_rate if aligning > 0.0 else (pinion_rate if aligning < 0.0 else 0.0)
    eb = lp.efficiency_backward
    if against <= 0.0:
        return eb
    return eb + (1.0 / lp.efficiency_forward - eb) * math.tanh(against / cp.efficiency_velocity)


def steady_torque(aligning: float, lp: LinkageParams) -> float:
    """[N·m] motor torque with the wheel held still under the aligning moment M: η_b M/n."""
    return lp.efficiency_backward * aligning / lp.ratio


def stored_energy(pinion: float, pinion_rate: float, wheel_angle: float, p: HapticsParams) -> float:
    """[J] energy the virtual linkage stores: rack kinetic energy, torsion-bar potential (flat-topped at
    ``torque_max``: linear in the twist beyond it), end-of-lock spring."""
    lp, cp = p.linkage, p.controller
    k = lp.column_stiffness
    d = abs(wheel_angle - pinion)
    dc = cp.torque_max / k
    u_tb = 0.5 * k * d * d if d <= dc else cp.torque_max * (d - 0.5 * dc)
    x = abs(pinion) - cp.lock_angle
    u_lock = 0.5 * cp.lock_stiffness * x * x if x > 0 else 0.0
    return 0.5 * lp.rack_inertia * pinion_rate * pinion_rate + u_tb + u_lock


def initial_state(p: HapticsParams, wheel_angle: float = 0.0, aligning: float = 0.0,
                  torque: float = 0.0) -> ControllerState:
    """Virtual rack at rest in equilibrium with the wheel at ``wheel_angle`` under ``aligning``; the observer
    starts with the energy the pre-twisted torsion bar stores. ``torque``: the torque held at the start."""
    lp = p.linkage
    t_tb = -steady_torque(aligning, lp)          # equilibrium: T_tb + η_b M/n = 0
    pinion = wheel_angle - t_tb / lp.column_stiffness
    stored = stored_energy(pinion, 0.0, wheel_angle, p)
    return ControllerState(pinion, 0.0, torque, wheel_angle, 0.0, passivity.initial_state(stored))


def step(s: ControllerState, u: HapticsInput, p: HapticsParams) -> tuple[ControllerState, Output]:
    """One sample: observe the last interval's energy, integrate the virtual rack over the next, command τ."""
    wheel_angle, wheel_velocity, aligning, speed = u
    lp, cp = p.linkage, p.controller
    dt = cp.dt
    # passivity observer: energy in over the interval that just ended (wheel port + road port)
    e_in = -s.torque * (wheel_angle - s.wheel_angle) + s.road_work
    po = passivity.observe(s.po, e_in, wheel_velocity, dt, p.passivity,
                           stored_energy(s.pinion, s.pinion_rate, wheel_angle, p))
    # virtual rack over the coming interval
    n = cp.substeps
    b = lp.rack_damping + speed_damping(speed, cp)
    th, om, tb_sum, road, sat = _rack(s.pinion, s.pinion_rate, wheel_angle, wheel_velocity, b, aligning, dt / n,
                                      _constants(p), n)
    tmax = cp.torque_max
    t_col = tb_sum / n
    tau = -t_col - lp.wheel_damping * wheel_velocity - po.alpha * wheel_velocity
    if tau > tmax:
        tau, sat = tmax, True
    elif tau < -tmax:
        tau, sat = -tmax, True
    dmax = cp.torque_rate_max * dt
    if tau > s.torque + dmax:
        tau, sat = s.torque + dmax, True
    elif tau < s.torque - dmax:
        tau, sat = s.torque - dmax, True
    return (ControllerState(th, om, tau, wheel_angle, road, po),
            Output(tau, po.alpha, po.energy, t_col, sat))


def _build_constants(p: HapticsParams) -> NDArray[np.float64]:
    """The constants of :func:`_rack` (built once per parameters: :func:`_constants`)."""
    lp, cp = p.linkage, p.controller
    return np.array([lp.column_stiffness, lp.column_damping, 1.0 / lp.rack_inertia, lp.rack_coulomb,
                     1.0 / cp.friction_velocity, cp.lock_angle, cp.lock_stiffness, cp.lock_damping, cp.torque_max,
                     lp.efficiency_backward, lp.efficiency_forward, cp.efficiency_velocity, lp.ratio])


def _constants(p: HapticsParams) -> NDArray[np.float64]:
    return per_object(p, _build_constants)


@kernel("Tuple((float64, float64, float64, float64, boolean))(float64, float64, float64, float64, float64, float64, "
        "float64, float64[::1], int64)")
def _rack(th: float, om: float, wheel_angle: float, wheel_velocity: float, b: float, aligning: float, h: float,
          kc: NDArray[np.float64], n: int) -> tuple[float, float, float, float, bool]:
    """The virtual rack over one sample: ``n`` semi-implicit Euler steps of ``h`` from (θ_p, ω_p) against the wheel
    extrapolated from (``wheel_angle``, ``wheel_velocity``); ``kc``: :func:`_constants`. Returns θ_p, ω_p, the sum
    of the torsion-bar torques, the road port's work and whether a torque was saturated."""
    k, c, inv_j, coul, inv_wc, lock, ks, cs, tmax = kc[0], kc[1], kc[2], kc[3], kc[4], kc[5], kc[6], kc[7], kc[8]
    eb, ef, ev, ratio = kc[9], kc[10], kc[11], kc[12]
    m_n = aligning / ratio
    sat = False
    tb_sum = 0.0
    road = 0.0
    for j in range(n):
        qw = wheel_angle + wheel_velocity * (j + 0.5) * h
        t_tb = k * (qw - th) + c * (wheel_velocity - om)
        if t_tb > tmax:           # the coupling transmits what the motor can render (see the module docstring)
            t_tb, sat = tmax, True
        elif t_tb < -tmax:
            t_tb, sat = -tmax, True
        # gear_factor: η_b when the road does work or nothing moves, rising to 1/η_f as the pinion moves against M
        against = -om if aligning > 0.0 else (om if aligning < 0.0 else 0.0)
        e = eb if against <= 0.0 else eb + (1.0 / ef - eb) * math.tanh(against / ev)
        tau_road = e * m_n
        if tau_road > tmax:       # more than the wheel could render anyway
            tau_road, sat = tmax, True
        elif tau_road < -tmax:
            tau_road, sat = -tmax, True
        f = t_tb - b * om - coul * math.tanh(om * inv_wc) + tau_road
        if th > lock:
            f -= max(0.0, ks * (th - lock) + cs * om)
        elif th < -lock:
            f += max(0.0, ks * (-lock - th) - cs * om)
        om += h * f * inv_j
        th_new = th + h * om
        road += tau_road * (th_new - th)
        th = th_new
        tb_sum += t_tb
    return th, om, tb_sum, road, sat


def run(u: ArrayLike, p: HapticsParams, s: ControllerState | None = None
        ) -> tuple[NDArray[np.float64], ControllerState]:
    """Step through rows (wheel_angle, wheel_velocity, aligning, speed); returns (N, len(RUN_COLUMNS)) outputs
    and the final state — identical to a loop of :func:`step`."""
    a = np.asarray(u, dtype=float)
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"u must have shape (N, 4): wheel_angle, wheel_velocity, aligning, speed; got {a.shape}")
    state = initial_state(p) if s is None else s
    out = np.empty((a.shape[0], len(RUN_COLUMNS)))
    for i, (q, w, m, v) in enumerate(a.tolist()):
        state, o = step(state, HapticsInput(q, w, m, v), p)
        out[i] = (o.torque, o.injected_damping, o.energy, o.column_torque, float(o.saturated), state.pinion,
                  state.pinion_rate)
    return out, state
