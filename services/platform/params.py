"""The platform's parameters (config/platform.toml [rail], [seat], [wheel]; the paper's appendix VI): the axes'
drives and mechanics as frozen dataclasses with their derived terms and checks. The model that steps them, and
the corrections of the printed paper, are in services/platform/plant.py (compiled); a service that only reads
the parameters (the seat's bust, the cueing's tuning) imports this module and loads no compiled code."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from services.common.params import CONFIG_DIR, load_params

__all__ = ["G_PAPER", "V_PER_KRPM", "PlantParams", "RailParams", "SeatParams", "WheelParams", "load_platform"]

V_PER_KRPM = 60.0 / (2.0 * math.pi * 1000.0)  # [V·s/rad per V/krpm] 1 V/krpm = 9.549e-3 V·s/rad
G_PAPER = 9.81  # [m/s²] gravity as in the paper's appendix B


def _positive(obj: object, names: Sequence[str]) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")


def _non_negative(obj: object, names: Sequence[str]) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


def _check_drive(p: RailParams | SeatParams | WheelParams) -> None:
    _positive(p, ("R", "L", "k_t", "current_continuous", "current_peak", "bus_voltage", "current_bandwidth",
                  "peak_time", "end_stop", "velocity_epsilon"))
    _non_negative(p, ("k_e",))
    if p.current_peak < p.current_continuous:
        raise ValueError(f"current_peak ({p.current_peak}) must be >= current_continuous ({p.current_continuous})")


def _set(obj: object, **values: float) -> None:
    for k, v in values.items():
        object.__setattr__(obj, k, v)


def _derived() -> float:
    """A field computed in ``__post_init__`` (not a constructor or TOML key)."""
    return field(init=False, repr=False, compare=False)  # type: ignore[no-any-return]


@dataclass(frozen=True, slots=True)
class RailParams:
    """Longitudinal axis: Parvex NX620 + ball screw + 180 kg cabin, eq. (1)–(13), appendix VI."""

    # actuator NX620, appendix A
    R: float = 2.47  # [Ω] armature resistance R_1, eq. (1)
    L: float = 19.2e-3  # [H] armature inductance L_1, eq. (1)
    J_a: float = 98e-5  # [kg·m²] rotor inertia J_a1, eq. (2)
    f_a: float = 0.0  # [N·m·s/rad] rotor viscous friction f_a1 ≈ 0, eq. (2)
    N: float = 1.0  # [-] reduction N_1, eq. (10)
    k_t: float = 1.07  # [N·m/A] torque constant k_t1, eq. (3)
    k_e: float = 135.0 * V_PER_KRPM  # [V·s/rad] back-emf k_e1 = 135 V/krpm (printed "V/rpm") = 1.289, eq. (3)
    # screw-nut and cabin, appendix B
    J_s: float = 17e-5  # [kg·m²] screw inertia J_s1, eq. (5)
    f_s: float = 0.0405  # [N·m] screw-nut Coulomb torque ("f_s1 = 0.0405 N.m"; viscous is impossible, see module)
    p: float = 0.025  # [m] screw pitch p_1 (per screw revolution), eq. (6), (9)
    eta: float = 0.9  # [-] screw efficiency η_1, eq. (6)
    M: float = 180.0  # [kg] cabin + seat + driver, eq. (4)
    f_x: float = 0.1  # [N·s/m] guide-way viscous friction f_x1 (printed "N.m"), eq. (4)
    # drive (chosen to reproduce §II.B: ±0.66 g continuous, ±1.32 g peak, 3.95 m/s)
    current_continuous: float = 6.6  # [A] (J·0.66 g + f_s)/k_t = 6.60 A
    current_peak: float = 13.1  # [A] (J·1.32 g + f_s)/k_t = 13.16 A
    peak_time: float = 2.0  # [s] peak current from cold before the i²t foldback (a 1.2 m stroke lasts < 0.5 s)
    bus_voltage: float = 1400.0  # [V] ≥ k_emf·3.95 m/s + R·I_pk = 1280 + 32 V (see module docstring)
    current_bandwidth: float = 1000.0  # [Hz] current-loop bandwidth ω_c/2π: K_p = L ω_c, K_i = R ω_c
    emf_feedforward: bool = True  # add k_emf·q̇ to the PI output (usual in servo drives)
    end_stop: float = 0.60  # [m] hard stops at ±0.60 m (1.2 m rail, §II.B)
    velocity_epsilon: float = 1e-3  # [m/s] Coulomb smoothing C·tanh(ẋ/v_ε)
    # derived (eq. (11), (12); not configurable)
    inertia: float = _derived()  # J_1 [N·m per m/s² = kg·m]
    viscous: float = _derived()  # f_1 [N·m per m/s]
    coulomb: float = _derived()  # [N·m] at the motor
    emf: float = _derived()  # 2πN k_e/p [V per m/s], eq. (12)
    load_gain: float = _derived()  # p/(2πηN) [N·m per N of external force on the cabin]

    def __post_init__(self) -> None:
        _positive(self, ("J_a", "N", "p", "eta", "M"))
        _non_negative(self, ("f_a", "J_s", "f_s", "f_x"))
        _check_drive(self)
        if self.eta > 1:
            raise ValueError(f"eta must be <= 1, got {self.eta!r}")
        k = 2.0 * math.pi / self.p  # [rad/m] screw revolutions per metre, eq. (9)
        g = self.p / (2.0 * math.pi * self.eta * self.N)  # eq. (6) through the reduction
        _set(self,
             inertia=k * self.N * self.J_a + k / self.N * self.J_s + g * self.M,  # eq. (11) J_1
             viscous=k * self.N * self.f_a + g * self.f_x,  # eq. (11) f_1, third term f_x1 (printed f_s1)
             coulomb=self.f_s / self.N,
             emf=k * self.N * self.k_e,  # eq. (12)
             load_gain=g)


@dataclass(frozen=True, slots=True)
class SeatParams:
    """Seat tilt axis: Parvex RX320 + belt (N = 5) + ball screw + lever, seat and driver, eq. (14)–(22)."""

    # actuator RX320, appendix A
    R: float = 0.56  # [Ω] R_2
    L: float = 5.3e-3  # [H] L_2
    J_a: float = 5e-4  # [kg·m²] J_a2
    f_a: float = 0.05  # [N·m] rotor Coulomb torque ("f_a2 = 0.05 N.m"; as viscous it would be 50 N·m·s/rad at θ)
    N: float = 5.0  # [-] belt reduction N_2
    k_t: float = 0.145  # [N·m/A] k_t2
    k_e: float = 15.2 * V_PER_KRPM  # [V·s/rad] k_e2 = 15.2 V/krpm (printed "V/rpm") = 0.1452 ≈ k_t2
    # screw-nut, seat and driver, appendix B
    J_s: float = 0.626e-5  # [kg·m²] J_s2
    f_s: float = 0.05  # [N·m] screw Coulomb torque f_s2 (appendix garbled, see module)
    p: float = 0.005  # [m] pitch p_2
    eta: float = 0.8  # [-] η_2
    l: float = 0.16  # [m] lever: screw axis to seat axis, eq. (19), (20)  # noqa: E741
    J_t: float = 17.71  # [kg·m²] seat + driver about their centre of gravity G, eq. (18)
    m_t: float = 90.0  # [kg] seat + driver M_t
    rho: float = 0.33  # [m] seat axis O_1 to G
    phi: float = -math.pi / 6  # [rad] angle of O_1G from z_1 at θ = 0
    g: float = G_PAPER  # [m/s²]
    # drive (chosen to reproduce §II.B at the vestibule, 0.95 m: ±0.127 g continuous, ±0.662 g peak, ±10°)
    current_continuous: float = 6.9  # [A] (J·1.311 rad/s² + max|T_g| + C)/k_t = 6.88 A
    current_peak: float = 27.3  # [A] (J·6.836 rad/s² + max|T_g| + C)/k_t = 27.34 A
    peak_time: float = 2.0  # [s]
    bus_voltage: float = 325.0  # [V] rectified 230 V mains; no-load speed 2.2 rad/s at the seat
    current_bandwidth: float = 1000.0  # [Hz]
    emf_feedforward: bool = True
    end_stop: float = math.radians(12.0)  # [rad] hard stops at ±12° (range ±10°, §II.B)
    velocity_epsilon: float = 1e-3  # [rad/s] Coulomb smoothing
    # derived (eq. (21), (22))
    inertia: float = _derived()  # J_2 [N·m per rad/s² = kg·m²]
    viscous: float = _derived()  # f_2 = 0 (both seat frictions are Coulomb)
    coulomb: float = _derived()  # [N·m] f_a + f_s/N at the motor
    emf: float = _derived()  # 2πlN k_e/p [V per rad/s]
    load_gain: float = _derived()  # G_s = p/(2πηlN) [N·m at the motor per N·m about the seat axis]
    gravity_gain: float = _derived()  # G_s m_t g ρ [N·m]: T_g(q) = −gravity_gain·sin(φ − q)  (θ_paper = −q)
    coupling_gain: float = _derived()  # G_s m_t ρ [N·m per m/s²]: T_ẍ(q) = coupling_gain·cos(φ − q)·ẍ

    def __post_init__(self) -> None:
        _positive(self, ("J_a", "N", "p", "eta", "l", "m_t", "rho"))
        _non_negative(self, ("f_a", "J_s", "f_s", "J_t", "g"))
        _check_drive(self)
        if not math.isfinite(self.phi):
            raise ValueError(f"phi must be finite, got {self.phi!r}")
        if self.eta > 1:
            raise ValueError(f"eta must be <= 1, got {self.eta!r}")
        k = 2.0 * math.pi * self.l / self.p  # [-] screw rad per seat rad, eq. (20)
        gs = self.p / (2.0 * math.pi * self.eta * self.l * self.N)  # eq. (14) + lever + reduction
        _set(self,
             inertia=k * self.N * self.J_a + k / self.N * self.J_s + gs * (self.J_t + self.m_t * self.rho ** 2),
             viscous=0.0,
             coulomb=self.f_a + self.f_s / self.N,
             emf=k * self.N * self.k_e,
             load_gain=gs,
             gravity_gain=gs * self.m_t * self.g * self.rho,
             coupling_gain=gs * self.m_t * self.rho)


@dataclass(frozen=True, slots=True)
class WheelParams:
    """Steering wheel: direct-drive brushless motor + wheel (not in the paper; typical haptic-wheel values)."""

    J: float = 0.04  # [kg·m²] rim + hub (≈ 0.03) + rotor (≈ 0.01)
    damping: float = 0.05  # [N·m·s/rad] bearings, motor iron losses
    coulomb: float = 0.1  # [N·m] bearings, seals
    k_t: float = 0.5  # [N·m/A]
    k_e: float = 0.5  # [V·s/rad] = k_t in SI
    R: float = 0.8  # [Ω]
    L: float = 2.0e-3  # [H]
    current_continuous: float = 8.0  # [A] 4 N·m continuous
    current_peak: float = 20.0  # [A] 10 N·m peak
    peak_time: float = 2.0  # [s]
    bus_voltage: float = 48.0  # [V]
    current_bandwidth: float = 1000.0  # [Hz]
    emf_feedforward: bool = True
    end_stop: float = math.radians(450.0)  # [rad] end of lock ±450° = ±7.85 rad
    stop_stiffness: float = 500.0  # [N·m/rad] 10 N·m of hand torque press 1.1° into the stop
    stop_damping: float = 9.0  # [N·m·s/rad] ≈ 2√(k_s J): critically damped bounce
    velocity_epsilon: float = 0.01  # [rad/s] Coulomb smoothing
    # derived (same names as the other axes, so the integrator is shared)
    inertia: float = _derived()  # J
    viscous: float = _derived()  # damping
    emf: float = _derived()  # k_e
    load_gain: float = _derived()  # 1: the hand torque acts on the rim directly

    def __post_init__(self) -> None:
        _positive(self, ("J", "stop_stiffness"))
        _non_negative(self, ("damping", "coulomb", "stop_damping"))
        _check_drive(self)
        _set(self, inertia=self.J, viscous=self.damping, emf=self.k_e, load_gain=1.0)


PlantParams = RailParams | SeatParams | WheelParams


def load_platform(path: str | Path | None = None) -> tuple[RailParams, SeatParams, WheelParams]:
    """[rail], [seat], [wheel] of a TOML file (default config/platform.toml); errors name the file and field."""
    f = CONFIG_DIR / "platform.toml" if path is None else path
    return (load_params(RailParams, f, table="rail"), load_params(SeatParams, f, table="seat"),
            load_params(WheelParams, f, table="wheel"))
