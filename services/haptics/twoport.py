"""The steering linkage as two-port (quadripole) elements in chain (ABCD) form, paper §II.C and Fig. 4.

Each element relates (torque T, angular velocity ω) at its input port 1 (driver side) to those at its output
port 2 (road side), in the Laplace domain::

    [T1]   [A(s)  B(s)] [T2]        T2 = torque the element applies to what follows it,
    [ω1] = [C(s)  D(s)] [ω2]        ω2 = velocity of the output port, in the direction of T2

so the output of one element is the input of the next and the whole linkage is the matrix product of its
elements, driver first (the paper: "interconnection of all matrices (corresponding to their product) forms the
final system"). Force–voltage analogy: torque is the effort (voltage), angular velocity the flow (current).

Elements (steering-wheel coordinates up to the gear, road-wheel coordinates after it; values in
:class:`LinkageParams`)::

    wheel (inertia J_w, damping b_w to ground)   [[1, J_w s + b_w], [0, 1]]        same ω, torque drops
    column torsion bar (stiffness k, damping c)  [[1, 0], [s/(k + c s), 1]]        same T, ω differs (twist)
    rack at the pinion (mass m, viscous f, arm)  [[1, J_r s + b_r], [0, 1]]        J_r = m r_p² + J_kp/n²,
                                                                                   b_r = f r_p² + b_speed(v)
    steering gear (ratio n, efficiency)          [[e/n, 0], [0, n]]                ω1 = n ω2, T1 = e T2/n
    tire/road (aligning stiffness K_a)           [[1, K_a/s], [0, 1]]              M_lin = −K_a δ

Rack. The rack (with its tie rods, and the two road wheels' steering inertia J_kp about their kingpins carried to
it through the steering arm l = n r_p) moves rigidly with the pinion, x = r_p θ_p, so its mass and viscous
friction are referred to the pinion as J = m r_p², b = f r_p² (and J_kp/n² for the road wheels). It is placed at
the pinion side of the gear: the gear's losses then act on the tire/road load only, which is how the controller
(:mod:`services.haptics.controller`) renders it, so the linear chain and the time-domain model are one model.
Its Coulomb friction is not linear and is not in the chain (the controller has it).

Steering gear and its efficiency. An ideal transformer of ratio n (steering-wheel angle per road-wheel angle,
power conserving: T1 ω1 = T2 ω2) plus losses proportional to the transmitted torque (tooth friction). Losses
oppose the power flow, so they are direction dependent:

* forward (driver drives the road wheels, power flows 1 → 2): T2 = η_f n T1, i.e. e = 1/η_f;
* backward (the road drives the steering wheel, power flows 2 → 1): T1 = η_b T2/n, i.e. e = η_b.

The driver therefore feels η_b M/n of an aligning moment M when the wheel returns (or is held, see the
controller) and must push M/(η_f n) to steer against it. A linear two-port cannot switch with the power flow, so
:func:`gear` takes the direction; det = e (≠ 1): the lossy gear is not reciprocal, and with e < 1 passive.

Tire/road port. The front axle's self-aligning moment M (from the vehicle model, ``VehicleState.aligning_torque``)
is the load; linearised about straight running it is a torsional spring to ground about the steering axes,
M = −K_a δ (K_a = 2 (t_p + t_m) C_α in a quasi-static cornering, larger or smaller with the yaw dynamics), which
is the chain's last element; any remaining moment is an effort source at its port 2.

Other forms (Hannaford 1989, "A design framework for teleoperators with kinesthetic feedback", IEEE Trans.
Robotics and Automation 5(4), §II; conversions as in Pozar, *Microwave Engineering*, 4th ed., Table 4.2), with
Δ = AD − BC:

* impedance, flows into the network at both ports: [T1; T2] = Z [ω1; −ω2],  Z = [[A, Δ], [1, D]]/C  (C ≠ 0);
* hybrid (Hannaford's teleoperator form, port 1 = hand, port 2 = environment):
  [T1; −ω2] = H [ω1; T2],  H = [[B, Δ], [−1, C]]/D  (D ≠ 0). h11 is the input impedance with the far end free,
  h12 the torque transmission, −h21 the velocity transmission, h22 the output admittance with the hand fixed;
  the ideal (transparent) teleoperator is H = [[0, 1], [−1, 0]] (identity chain matrix).

Every function evaluates at an array of complex frequencies ``s`` (e.g. ``2j·π·f``) and returns an array of shape
``s.shape + (2, 2)``. No state, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Direction",
    "LinkageParams",
    "cascade",
    "chain_from_hybrid",
    "chain_from_impedance",
    "column",
    "efficiency_factor",
    "gear",
    "hybrid",
    "impedance",
    "input_impedance",
    "rack",
    "steering_chain",
    "tire",
    "transmission",
    "wheel",
]

Direction = Literal["forward", "backward"]
"""Power flow through the gear: 'forward' driver → road, 'backward' road → driver."""

CArray = NDArray[np.complex128]


@dataclass(frozen=True, slots=True)
class LinkageParams:
    """The modelled steering linkage of a compact car (manual rack and pinion, no assistance)."""

    wheel_inertia: float = 0.04  # [kg·m²] steering wheel (rim + hub); the cabin's rim supplies it physically
    wheel_damping: float = 0.02  # [N·m·s/rad] column bearings, rendered on the measured wheel velocity
    column_stiffness: float = 80.0  # [N·m/rad] torsion bar + column + intermediate shaft (≈ 1.4 N·m/°)
    column_damping: float = 0.3  # [N·m·s/rad] torsion-bar structural damping
    ratio: float = 16.0  # [-] n, steering-wheel angle per road-wheel angle (= config/vehicle.toml [steering])
    efficiency_forward: float = 0.90  # [-] η_f, driver → road (rack-and-pinion 0.85–0.95)
    efficiency_backward: float = 0.85  # [-] η_b, road → driver (slightly lower: back-driving a rack)
    rack_mass: float = 3.0  # [kg] rack + tie rods
    pinion_radius: float = 0.008  # [m] r_p: 50 mm of rack travel per pinion turn
    road_wheel_inertia: float = 1.5  # [kg·m²] both front wheels about their steering axes (J_kp)
    rack_viscous: float = 250.0  # [N·s/m] rack seals and guide (0.016 N·m·s/rad at the pinion)
    rack_friction: float = 50.0  # [N] rack Coulomb friction (0.4 N·m at the pinion)
    aligning_stiffness: float = 3000.0  # [N·m/rad] K_a, linear tire/road load for the frequency-domain chain

    def __post_init__(self) -> None:
        for name in ("wheel_inertia", "column_stiffness", "ratio", "efficiency_forward", "efficiency_backward",
                     "pinion_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("wheel_damping", "column_damping", "rack_mass", "road_wheel_inertia", "rack_viscous",
                     "rack_friction", "aligning_stiffness"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("efficiency_forward", "efficiency_backward"):
            if getattr(self, name) > 1.0:
                raise ValueError(f"{name} must be <= 1, got {getattr(self, name)!r}")
        if self.rack_inertia <= 0:
            raise ValueError("rack_mass and road_wheel_inertia cannot both be 0 (the virtual rack needs inertia)")

    @property
    def rack_inertia(self) -> float:
        """[kg·m²] J_r = m r_p² + J_kp/n²: rack and road wheels referred to the pinion."""
        return self.rack_mass * self.pinion_radius ** 2 + self.road_wheel_inertia / self.ratio ** 2

    @property
    def rack_damping(self) -> float:
        """[N·m·s/rad] f r_p²: rack viscous friction at the pinion."""
        return self.rack_viscous * self.pinion_radius ** 2

    @property
    def rack_coulomb(self) -> float:
        """[N·m] rack Coulomb friction at the pinion, F_c r_p."""
        return self.rack_friction * self.pinion_radius


def _s(s: ArrayLike) -> CArray:
    return np.asarray(s, dtype=np.complex128)


def _mat(a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike, shape: tuple[int, ...]) -> CArray:
    out = np.empty((*shape, 2, 2), dtype=np.complex128)
    out[..., 0, 0] = a
    out[..., 0, 1] = b
    out[..., 1, 0] = c
    out[..., 1, 1] = d
    return out


def series_impedance(s: ArrayLike, inertia: float, damping: float = 0.0, stiffness: float = 0.0) -> CArray:
    """Element whose ports share one velocity: [[1, Z], [0, 1]], Z = J s + b + K/s (an inertia, a damper or a
    spring to ground)."""
    ss = _s(s)
    z = inertia * ss + damping + (stiffness / ss if stiffness else 0.0)
    return _mat(1.0, z, 0.0, 1.0, ss.shape)


def wheel(s: ArrayLike, p: LinkageParams) -> CArray:
    """Steering wheel: inertia and damping to ground."""
    return series_impedance(s, p.wheel_inertia, p.wheel_damping)


def column(s: ArrayLike, p: LinkageParams) -> CArray:
    """Column torsion bar: spring k parallel to damper c between its ports, [[1, 0], [s/(k + c s), 1]]."""
    ss = _s(s)
    return _mat(1.0, 0.0, ss / (p.column_stiffness + p.column_damping * ss), 1.0, ss.shape)


def rack(s: ArrayLike, p: LinkageParams, extra_damping: float = 0.0) -> CArray:
    """Rack (and road wheels) referred to the pinion; ``extra_damping`` [N·m·s/rad]: the speed-dependent damping
    the controller adds at the pinion (:func:`services.haptics.controller.speed_damping`)."""
    return series_impedance(s, p.rack_inertia, p.rack_damping + extra_damping)


def efficiency_factor(p: LinkageParams, direction: Direction) -> float:
    """e of the gear: 1/η_f forward (driver → road), η_b backward (road → driver)."""
    if direction == "forward":
        return 1.0 / p.efficiency_forward
    if direction == "backward":
        return p.efficiency_backward
    raise ValueError(f"direction must be 'forward' or 'backward', got {direction!r}")


def gear(s: ArrayLike, p: LinkageParams, direction: Direction = "backward") -> CArray:
    """Steering gear: ideal transformer of ratio n with torque efficiency, [[e/n, 0], [0, n]]."""
    ss = _s(s)
    e = efficiency_factor(p, direction)
    return _mat(e / p.ratio, 0.0, 0.0, p.ratio, ss.shape)


def tire(s: ArrayLike, p: LinkageParams) -> CArray:
    """Tire/road: the linear aligning stiffness as a torsional spring to ground, [[1, K_a/s], [0, 1]]."""
    return series_impedance(s, 0.0, 0.0, p.aligning_stiffness)


def cascade(*elements: CArray) -> CArray:
    """Chain matrix of elements connected output to input, first = driver side: their product."""
    if not elements:
        raise ValueError("cascade needs at least one element")
    out = elements[0]
    for m in elements[1:]:
        out = out @ m
    return out


def steering_chain(s: ArrayLike, p: LinkageParams, direction: Direction = "backward",
                   extra_damping: float = 0.0) -> CArray:
    """The whole linkage, wheel → column → rack → gear → tire/road (Fig. 4 of the paper)."""
    return cascade(wheel(s, p), column(s, p), rack(s, p, extra_damping), gear(s, p, direction), tire(s, p))


def input_impedance(k: CArray, load: ArrayLike = 0.0) -> CArray:
    """T1/ω1 with port 2 terminated by the impedance ``load`` = T2/ω2 (0: free end): (A Z_L + B)/(C Z_L + D)."""
    zl = np.asarray(load, dtype=np.complex128)
    a, b, c, d = k[..., 0, 0], k[..., 0, 1], k[..., 1, 0], k[..., 1, 1]
    out: CArray = (a * zl + b) / (c * zl + d)
    return out


def transmission(k: CArray, load: ArrayLike = 0.0) -> CArray:
    """ω2/ω1 with port 2 terminated by ``load``: 1/(C Z_L + D) (velocity transmission)."""
    zl = np.asarray(load, dtype=np.complex128)
    out: CArray = 1.0 / (k[..., 1, 0] * zl + k[..., 1, 1])
    return out


def _det(k: CArray) -> CArray:
    out: CArray = k[..., 0, 0] * k[..., 1, 1] - k[..., 0, 1] * k[..., 1, 0]
    return out


def impedance(k: CArray) -> CArray:
    """Impedance matrix [T1; T2] = Z [ω1; −ω2] of a chain matrix: [[A, Δ], [1, D]]/C (C = 0 → ZeroDivisionError)."""
    c = k[..., 1, 0]
    if np.any(c == 0):
        raise ZeroDivisionError("no impedance form: C = 0 (an element without compliance, e.g. a rigid inertia)")
    return _mat(k[..., 0, 0] / c, _det(k) / c, 1.0 / c, k[..., 1, 1] / c, c.shape)


def chain_from_impedance(z: CArray) -> CArray:
    """Inverse of :func:`impedance`: A = Z11/Z21, B = Δz/Z21, C = 1/Z21, D = Z22/Z21 (Δz = Z11 Z22 − Z12 Z21)."""
    z21 = z[..., 1, 0]
    dz = _det(z)
    return _mat(z[..., 0, 0] / z21, dz / z21, 1.0 / z21, z[..., 1, 1] / z21, z21.shape)


def hybrid(k: CArray) -> CArray:
    """Hybrid matrix [T1; −ω2] = H [ω1; T2] of a chain matrix (Hannaford 1989): [[B, Δ], [−1, C]]/D."""
    d = k[..., 1, 1]
    if np.any(d == 0):
        raise ZeroDivisionError("no hybrid form: D = 0")
    return _mat(k[..., 0, 1] / d, _det(k) / d, -1.0 / d, k[..., 1, 0] / d, d.shape)


def chain_from_hybrid(h: CArray) -> CArray:
    """Inverse of :func:`hybrid`: D = −1/h21, B = −h11/h21, C = −h22/h21, A = (Δ + BC)/D with Δ = h12 D."""
    h21 = h[..., 1, 0]
    d = -1.0 / h21
    b = -h[..., 0, 0] / h21
    c = -h[..., 1, 1] / h21
    a = (h[..., 0, 1] * d + b * c) / d
    return _mat(a, b, c, d, h21.shape)
