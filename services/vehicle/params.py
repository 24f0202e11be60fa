"""The vehicle's parameters (config/vehicle.toml): body, aerodynamics, road, tyres, engine, clutch, gearbox,
brakes, steering — frozen dataclasses with their checks, apart from the model (services/vehicle/model.py, whose
step is compiled) so that a service that only reads them (the driver's view, the recorder's Foxglove channels,
the cueing's cabin) loads no compiled code."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

from services.common.params import CONFIG_DIR, load_params

__all__ = [
    "AeroParams",
    "BodyParams",
    "BrakeParams",
    "ClutchParams",
    "EngineParams",
    "GearboxParams",
    "RoadParams",
    "SteeringParams",
    "TireParams",
    "VehicleParams",
    "load_vehicle_params",
]


# --- parameters ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BodyParams:
    """Mass, inertias, geometry, suspension, head position of a compact hatchback (VW Polo / Toyota Yaris class)."""

    mass: float = 1200.0  # [kg] total: ≈ 1120 kg kerb of a 1.4 l compact + driver
    unsprung_mass: float = 140.0  # [kg] 4 × 35 kg (wheel, tyre, brake, hub, half the link masses)
    izz: float = 1800.0  # [kg m²] yaw; ≈ m k² with k ≈ 1.22 m (≈ 0.48 × wheelbase, typical of compacts)
    ixx: float = 400.0  # [kg m²] sprung mass about the roll axis
    iyy: float = 1600.0  # [kg m²] sprung mass about the pitch axis
    wheelbase: float = 2.55  # [m] L
    lf: float = 1.0  # [m] CG to front axle: 61 % of the weight on the front axle (FWD, transverse engine)
    track_front: float = 1.46  # [m]
    track_rear: float = 1.44  # [m]
    h_sprung: float = 0.58  # [m] sprung-mass CG height (whole car ≈ 0.55 m with the unsprung at wheel centre)
    h_roll_centre: float = 0.10  # [m] roll axis height (MacPherson front / twist beam rear: 0.05–0.15 m)
    roll_stiffness: float = 50000.0  # [N m/rad] K_φ, springs + anti-roll bars: roll gradient ≈ 6.4 °/g
    roll_damping: float = 3100.0  # [N m s/rad] C_φ: ζ = C/(2√(K I_xx)) ≈ 0.35
    roll_stiffness_front: float = 0.6  # [-] front share of K_φ (more at the front: understeer)
    pitch_stiffness: float = 139000.0  # [N m/rad] K_θ = 2 k_f l_f² + 2 k_r l_r², k_f = 22, k_r = 20 kN/m
    #                                    (ride ≈ 1.3 Hz front, 1.5 Hz rear): dive ≈ 2.5 °/g
    pitch_damping: float = 10400.0  # [N m s/rad] C_θ: ζ ≈ 0.35
    head: tuple[float, float, float] = (-0.25, 0.37, 0.62)  # [m] driver's head from the CG, sprung-body axes:
    #                                    a little behind the CG, left seat (LHD), ≈ 1.2 m above the road

    def __post_init__(self) -> None:
        for name in ("mass", "izz", "ixx", "iyy", "wheelbase", "lf", "track_front", "track_rear", "h_sprung",
                     "roll_stiffness", "pitch_stiffness"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not 0 <= self.unsprung_mass < self.mass:
            raise ValueError(f"unsprung_mass must be in [0, mass), got {self.unsprung_mass!r}")
        if not 0 < self.lf < self.wheelbase:
            raise ValueError(f"lf must be in (0, wheelbase), got {self.lf!r}")
        if not 0 <= self.roll_stiffness_front <= 1:
            raise ValueError(f"roll_stiffness_front must be in [0, 1], got {self.roll_stiffness_front!r}")
        if min(self.roll_damping, self.pitch_damping) < 0:
            raise ValueError("roll_damping and pitch_damping must be >= 0")


@dataclass(frozen=True, slots=True)
class AeroParams:
    """Driving resistances."""

    air_density: float = 1.2  # [kg/m³] ρ at ≈ 20 °C, sea level
    drag_coefficient: float = 0.32  # [-] c_d of compact hatchbacks (Polo IV 0.32, Yaris II 0.29–0.31)
    frontal_area: float = 2.1  # [m²] A ≈ 0.85 × width 1.65 m × height 1.5 m
    rolling_resistance: float = 0.012  # [-] c_rr of passenger tyres on asphalt (0.010–0.015, Gillespie 1992)
    rolling_resistance_speed: float = 0.1  # [m/s] below this speed c_rr fades linearly to 0 (no force at rest)


@dataclass(frozen=True, slots=True)
class RoadParams:
    """Road surface and grade (constant over the run)."""

    mu: float = 1.0  # [-] friction scale of the surface (1 = dry asphalt; 0.5 wet, 0.1–0.2 ice)
    grade: float = 0.0  # [rad] road grade, uphill (nose up) positive


@dataclass(frozen=True, slots=True)
class TireParams:
    """175/65 R14-class tyre, magic formula (Pacejka 2012 notation) and wheel."""

    radius: float = 0.29  # [m] loaded rolling radius (unloaded 0.292 m: 14" rim + 0.65 × 175 mm)
    wheel_inertia: float = 0.9  # [kg m²] wheel + tyre + disc + half shaft (0.7–1.0 for 14" wheels)
    fz0: float = 2950.0  # [N] nominal load ≈ mean static wheel load m g/4 (≥ it, so Σμ_i Fz_i ≤ μ_0 m g)
    mu0: float = 1.0  # [-] peak friction at the nominal load on dry asphalt
    mu_load: float = -0.1  # [-] p_Dy2: friction falls 10 % per +100 % load (Pacejka 2012, Table 4.2 ≈ −0.1)
    slip_stiffness: float = 20.0  # [-] c_κ = K_x/F_z, longitudinal slip stiffness per load (15–25)
    cornering_stiffness: float = 17.0  # [1/rad] p_Ky1: K_y(F_z0) = 17 × 0.92 × 2950 ≈ 46 kN/rad (≈ 15.7/rad)
    cornering_stiffness_load: float = 1.5  # [-] p_Ky2: load at which K_y peaks = 1.5 F_z0 (degressive)
    shape: float = 1.5  # [-] C: peak at λ ≈ 2.6 (α ≈ 8°, κ ≈ 0.13), sliding f(∞) = sin(Cπ/2) = 0.71 of peak
    curvature: float = 0.0  # [-] E (≤ 1); 0 = the plain sine-arctangent shape
    trail: float = 0.025  # [m] pneumatic trail at zero slip t_0 = a/3 (contact half length a ≈ 75 mm)
    mechanical_trail: float = 0.02  # [m] caster trail of the front suspension
    low_speed: float = 0.5  # [m/s] v_low: slip denominators never below it (stability, see module docstring)

    def __post_init__(self) -> None:
        for name in ("radius", "wheel_inertia", "fz0", "mu0", "slip_stiffness", "cornering_stiffness",
                     "cornering_stiffness_load", "shape", "low_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not 1.0 < self.shape < 2.0:
            raise ValueError(f"shape must be in (1, 2), got {self.shape!r}")
        if self.curvature > 1.0:
            raise ValueError(f"curvature must be <= 1, got {self.curvature!r}")


_RPM_POINTS = (500.0, 800.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 3500.0, 4000.0, 4400.0, 5000.0, 5500.0,
               6000.0, 6500.0, 7000.0)
_THROTTLE_POINTS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
_TORQUE_MAP = (
    (-7.0, -8.0, -9.0, -10.0, -11.0, -12.5, -14.0, -15.5, -17.0, -18.5, -20.5, -22.5, -25.0, -27.5, -30.0),
    (6.6, 7.9, 8.4, 8.2, 7.3, 5.6, 3.5, 1.4, -1.0, -3.2, -7.1, -10.8, -15.2, -19.8, -24.5),
    (18.3, 21.7, 23.6, 24.3, 23.7, 21.9, 19.6, 17.0, 14.0, 11.2, 5.7, 0.5, -5.7, -12.2, -19.0),
    (36.9, 43.9, 48.1, 50.6, 51.0, 49.6, 47.3, 44.6, 40.9, 37.4, 29.5, 21.8, 12.7, 2.8, -8.0),
    (50.0, 59.8, 65.9, 70.3, 71.9, 71.4, 69.7, 67.4, 63.8, 60.1, 50.9, 41.6, 30.1, 17.3, 3.0),
    (64.4, 77.6, 86.3, 93.8, 98.1, 100.0, 100.4, 100.2, 98.3, 95.7, 86.3, 75.7, 61.7, 45.0, 25.0),
    (69.2, 83.9, 93.6, 103.0, 109.2, 113.2, 115.9, 118.1, 118.7, 118.4, 111.2, 102.0, 88.3, 70.4, 47.0),
    (70.0, 85.0, 95.0, 105.0, 112.0, 117.0, 121.0, 125.0, 128.0, 130.0, 127.0, 122.0, 113.0, 100.0, 80.0),
)


@dataclass(frozen=True, slots=True)
class EngineParams:
    """1.4 l 16-valve naturally aspirated petrol, ≈ 71 kW at 6000 rpm, 130 N·m at 4400 rpm (config/vehicle.toml)."""

    inertia: float = 0.15  # [kg m²] crankshaft + flywheel + clutch pressure plate (0.1–0.2 for 1.2–1.6 l)
    idle_rpm: float = 800.0  # [rpm] idle governor target
    stall_rpm: float = 350.0  # [rpm] a running engine below this stops (stalls)
    start_rpm: float = 500.0  # [rpm] a cranked engine fires and runs above this
    starter_torque: float = 40.0  # [N m] at the crankshaft while cranking (reaches start_rpm in ≈ 0.25 s)
    auto_restart: bool = True  # crank without the start button (manual: clutch fully down; automatic: always)
    rev_limit_rpm: float = 6500.0  # [rpm] fuel cut: throttle fades to 0 over rev_limit_band below this
    rev_limit_band: float = 100.0  # [rpm]
    governor_kp: float = 0.001  # [1/rpm] idle PI governor (throttle per rpm below idle): loop τ ≈ 50 ms
    governor_ki: float = 0.002  # [1/(rpm s)]
    governor_max: float = 0.15  # [-] governor authority (idle-air valve): ≈ 34 N·m at 800 rpm
    rpm_points: tuple[float, ...] = _RPM_POINTS  # [rpm] map columns (outside: clamped)
    throttle_points: tuple[float, ...] = _THROTTLE_POINTS  # [-] map rows
    torque_map: tuple[tuple[float, ...], ...] = _TORQUE_MAP  # [N m] net brake torque; throttle 0 = motoring drag

    def __post_init__(self) -> None:
        if len(self.torque_map) != len(self.throttle_points) or any(
                len(r) != len(self.rpm_points) for r in self.torque_map):
            raise ValueError("torque_map must have one row per throttle point and one column per rpm point")
        for name, pts in (("rpm_points", self.rpm_points), ("throttle_points", self.throttle_points)):
            if len(pts) < 2 or any(b <= a for a, b in itertools.pairwise(pts)):
                raise ValueError(f"{name} must have >= 2 strictly increasing values")
        if self.throttle_points[0] != 0.0 or self.throttle_points[-1] != 1.0:
            raise ValueError("throttle_points must run from 0 to 1")
        if not (0 < self.stall_rpm < self.start_rpm < self.idle_rpm < self.rev_limit_rpm):
            raise ValueError("need 0 < stall_rpm < start_rpm < idle_rpm < rev_limit_rpm")
        if not self.inertia > 0:
            raise ValueError(f"inertia must be > 0, got {self.inertia!r}")


@dataclass(frozen=True, slots=True)
class ClutchParams:
    """Dry single-plate clutch; pedal 0 = released (engaged), 1 = fully down (open)."""

    max_torque: float = 220.0  # [N m] capacity fully engaged: 1.7 × peak engine torque (usual 1.3–1.8)
    pedal_points: tuple[float, ...] = (0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0)  # [-] pedal travel
    capacity: tuple[float, ...] = (1.0, 1.0, 0.85, 0.55, 0.25, 0.06, 0.0, 0.0)  # [-] share of max_torque:
    #                                    bite point at ≈ 0.75 travel, fully engaged in the upper 20 %
    auto_engage_rpm: float = 1100.0  # [rpm] automatic mode: capacity 0 at or below (no creep at idle)
    auto_full_rpm: float = 3500.0  # [rpm] automatic mode: full capacity at or above (launch ≈ 2200 rpm)

    def __post_init__(self) -> None:
        if len(self.pedal_points) != len(self.capacity) or len(self.pedal_points) < 2:
            raise ValueError("pedal_points and capacity must have the same length >= 2")
        if any(b <= a for a, b in itertools.pairwise(self.pedal_points)):
            raise ValueError("pedal_points must increase strictly")
        if not self.auto_full_rpm > self.auto_engage_rpm:
            raise ValueError("auto_full_rpm must be > auto_engage_rpm")


@dataclass(frozen=True, slots=True)
class GearboxParams:
    """Five-speed manual transaxle of the class (e.g. VW 02T family, rounded), front-wheel drive."""

    ratios: tuple[float, ...] = (3.45, 1.94, 1.29, 0.97, 0.80)  # [-] gears 1..5
    reverse: float = 3.18  # [-] reverse ratio (magnitude)
    final_drive: float = 4.06  # [-] final drive: 5th at 100 km/h ≈ 2980 rpm, v_max ≈ 5600 rpm in 5th
    efficiency: float = 0.92  # [-] gearbox + final drive + joints (torque ratio, both directions)
    upshift_rpm_min: float = 2500.0  # [rpm] automatic: upshift at throttle 0 …
    upshift_rpm_max: float = 6200.0  # [rpm] … and at full throttle (linear in between)
    downshift_rpm_min: float = 1300.0  # [rpm] automatic: downshift at throttle 0 …
    downshift_rpm_max: float = 3000.0  # [rpm] … and at full throttle (kick-down)
    min_shift_interval: float = 0.5  # [s] automatic: no new shift sooner than this after one

    def __post_init__(self) -> None:
        if not 1 <= len(self.ratios) <= 9 or any(r <= 0 for r in self.ratios) or self.reverse <= 0:
            raise ValueError("ratios (1 to 9 of them) and reverse must be > 0")
        if not 0 < self.efficiency <= 1 or self.final_drive <= 0:
            raise ValueError("need 0 < efficiency <= 1 and final_drive > 0")


@dataclass(frozen=True, slots=True)
class BrakeParams:
    """Hydraulic brakes, torque linear in pedal travel."""

    max_torque: float = 4800.0  # [N m] all four wheels at full pedal: locks every wheel at μ = 1 (front
    #                                    needs μ Fz R ≈ 1400 N·m per wheel at 1 g, it gets 1800)
    front_share: float = 0.75  # [-] share of the torque on the front axle (typ. 0.7–0.8)
    abs: bool = True  # ideal ABS: per-wheel torque ≤ abs_utilisation·μ Fz R while the wheel rolls faster than
    abs_utilisation: float = 0.95  # [-] … (keeps the slip on the stable side of the peak)
    abs_min_speed: float = 2.0  # [m/s] … this speed (ABS inactive below, as in production systems)


@dataclass(frozen=True, slots=True)
class SteeringParams:
    """Steering: road-wheel angle = steering-wheel angle / ratio (parallel: both front wheels alike)."""

    ratio: float = 16.0  # [-] overall steering ratio (compact cars 14–18)
    max_road_wheel_angle: float = 0.6  # [rad] ≈ 34° at the lock

    def __post_init__(self) -> None:
        if not (self.ratio > 0 and self.max_road_wheel_angle > 0):
            raise ValueError("ratio and max_road_wheel_angle must be > 0")


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """The whole car; every TOML table of config/vehicle.toml is one field here."""

    body: BodyParams = field(default_factory=BodyParams)
    aero: AeroParams = field(default_factory=AeroParams)
    road: RoadParams = field(default_factory=RoadParams)
    tire: TireParams = field(default_factory=TireParams)
    engine: EngineParams = field(default_factory=EngineParams)
    clutch: ClutchParams = field(default_factory=ClutchParams)
    gearbox: GearboxParams = field(default_factory=GearboxParams)
    brakes: BrakeParams = field(default_factory=BrakeParams)
    steering: SteeringParams = field(default_factory=SteeringParams)


def load_vehicle_params(path: str | Path | None = None) -> VehicleParams:
    """Parameters from a TOML file (default: config/vehicle.toml); errors name the file and field."""
    return load_params(VehicleParams, CONFIG_DIR / "vehicle.toml" if path is None else path)
