"""The cabin's limits, one source for every service: the safety envelope's per-axis limits (the gateway enforces
them) and the travel, speed and acceleration the cueing plans within (``config/gateway.toml``).

The rail's usable travel is the soft limits (±0.55 m) inside the hard end stops of the 1.2 m rail (±0.60 m,
``config/platform.toml`` ``end_stop``): cueing that plans to ±0.6 m would be clipped by the gateway near the ends.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.common.params import CONFIG_DIR, ConfigError, load_toml
from services.common.physics import G

LIMITS_FILE = CONFIG_DIR / "gateway.toml"


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """Limits of one CSP axis, SI (m or rad, /s, /s², /s³).

    Defaults: the rail (DESIGN.md, issue 6): soft limits ±0.55 m inside the hard end stops at ±0.60 m; 2.0 m/s;
    0.66 g, the NX620's continuous acceleration (paper §II); jerk 60 m/s³ (0 → 0.66 g in 0.11 s); return to
    neutral at 0.1 m/s² (below the 0.17 m/s² otolith threshold, services/cueing/vestibular.py) and 0.1 m/s.
    """

    soft_min: float = -0.55
    soft_max: float = 0.55
    velocity: float = 2.0
    acceleration: float = 0.66 * G
    jerk: float = 60.0
    neutral: float = 0.0
    watchdog_s: float = 0.050
    neutral_acceleration: float = 0.1
    neutral_velocity: float = 0.1
    quick_stop_deceleration: float = 0.5 * G
    brake_fraction: float = 0.9
    """[-] a_brake = brake_fraction·acceleration: the plan's deceleration, the bound's a_brake."""

    def __post_init__(self) -> None:
        for name in ("soft_min", "soft_max", "velocity", "acceleration", "jerk", "neutral", "watchdog_s",
                     "neutral_acceleration", "neutral_velocity", "quick_stop_deceleration", "brake_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        for name in ("velocity", "acceleration", "jerk", "watchdog_s", "neutral_acceleration", "neutral_velocity",
                     "quick_stop_deceleration"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.brake_fraction <= 1:
            raise ValueError(f"brake_fraction must be in (0, 1], got {self.brake_fraction!r}")
        if not self.soft_min < self.neutral < self.soft_max:
            raise ValueError(f"need soft_min < neutral < soft_max, got {self.soft_min}, {self.neutral}, "
                             f"{self.soft_max}")
        for name in ("neutral_acceleration", "quick_stop_deceleration"):
            if getattr(self, name) > self.acceleration:
                raise ValueError(f"{name} ({getattr(self, name)}) must not exceed acceleration ({self.acceleration})")
        if self.neutral_velocity > self.velocity:
            raise ValueError(f"neutral_velocity ({self.neutral_velocity}) must not exceed velocity ({self.velocity})")

    @property
    def a_brake(self) -> float:
        return self.brake_fraction * self.acceleration


SEAT_LIMITS = AxisLimits(
    soft_min=math.radians(-10.0), soft_max=math.radians(10.0),  # end stops at ±12°
    velocity=math.radians(20.0),
    acceleration=0.127 * G / 0.95,  # [rad/s²] 0.127 g continuous at the vestibule, 0.95 m from the axis (issue 6)
    jerk=math.radians(750.0),  # 0 → full acceleration in 0.1 s, as the rail
    neutral_acceleration=math.radians(2.0),  # 0.035 rad/s²: 0.033 m/s² tangential at the vestibule (< 0.17)
    neutral_velocity=math.radians(2.0),  # below the 3 °/s rotation threshold (vestibular.TILT_RATE_THRESHOLD)
    quick_stop_deceleration=math.radians(50.0),
)
"""The seat's defaults (rad): ±10° soft limits, the RX320 axis's continuous capability, a sub-threshold return."""

RAIL_LIMITS = AxisLimits()


@dataclass(frozen=True, slots=True)
class TorqueLimits:
    """Limits of the steering wheel's torque command: ±max_torque [N·m], slew ≤ max_rate [N·m/s]."""

    max_torque: float = 8.0
    max_rate: float = 400.0
    watchdog_s: float = 0.050

    def __post_init__(self) -> None:
        for name in ("max_torque", "max_rate", "watchdog_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


# --- configuration ---------------------------------------------------------------------------------

_RAIL_KEYS = {  # key → (field, factor to SI)
    "soft_min_m": ("soft_min", 1.0), "soft_max_m": ("soft_max", 1.0), "velocity_mps": ("velocity", 1.0),
    "acceleration_g": ("acceleration", G), "jerk_mps3": ("jerk", 1.0), "neutral_m": ("neutral", 1.0),
    "neutral_acceleration_mps2": ("neutral_acceleration", 1.0), "neutral_velocity_mps": ("neutral_velocity", 1.0),
    "quick_stop_deceleration_g": ("quick_stop_deceleration", G), "brake_fraction": ("brake_fraction", 1.0),
}
_D = math.pi / 180
_SEAT_KEYS = {
    "soft_min_deg": ("soft_min", _D), "soft_max_deg": ("soft_max", _D), "velocity_dps": ("velocity", _D),
    "acceleration_dps2": ("acceleration", _D), "jerk_dps3": ("jerk", _D), "neutral_deg": ("neutral", _D),
    "neutral_acceleration_dps2": ("neutral_acceleration", _D), "neutral_velocity_dps": ("neutral_velocity", _D),
    "quick_stop_deceleration_dps2": ("quick_stop_deceleration", _D), "brake_fraction": ("brake_fraction", 1.0),
}
_WHEEL_KEYS = {"max_torque_nm": ("max_torque", 1.0), "max_rate_nmps": ("max_rate", 1.0)}


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _table(doc: dict[str, Any], name: str, keys: dict[str, tuple[str, float]], p: Path) -> dict[str, float]:
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{p}: [{name}] must be a table")
    unknown = sorted(set(table) - set(keys))
    if unknown:
        raise ConfigError(f"{p}:[{name}].{unknown[0]}: unknown key (known: {', '.join(sorted(keys))})")
    return {keys[k][0]: _number(v, f"{p}:[{name}].{k}") * keys[k][1] for k, v in table.items()}


END_STOP_MARGIN = 0.05
"""The soft limits must stay this fraction of the end stop inside it (rail ±0.57 m of ±0.60 m, seat ±11.4° of
±12°): the envelope's last millimetres of braking land before the hard stop, never on it."""


def check_against_platform(limits: tuple[AxisLimits, AxisLimits, TorqueLimits], platform: Any) -> None:
    """Refuse limits the hardware cannot honour (ValueError naming the axis and the bound): soft limits inside the
    end stops with :data:`END_STOP_MARGIN`, the rail's velocity below its no-load speed at the bus voltage and its
    acceleration below what the peak current gives the moving mass (eqs. 1–13 of the platform model), the wheel's
    torque below its motor's peak. (A limits file with the soft limits at ±50 m against ±0.6 m end stops was once
    accepted.)"""
    rail, seat, wheel = limits
    prail, pseat, pwheel = platform
    for name, lim, p in (("rail", rail, prail), ("seat", seat, pseat)):
        bound = (1.0 - END_STOP_MARGIN) * p.end_stop
        if max(abs(lim.soft_min), abs(lim.soft_max)) > bound + 1e-12:
            raise ValueError(f"[{name}] soft limits [{lim.soft_min:g}, {lim.soft_max:g}] reach beyond "
                             f"{bound:g} ({1 - END_STOP_MARGIN:g} of the end stops at ±{p.end_stop:g})")
    ratio = 2.0 * math.pi * prail.N / prail.p            # motor rad per metre of cabin travel
    v_max = prail.bus_voltage / (prail.k_e * ratio)
    if rail.velocity > v_max:
        raise ValueError(f"[rail] velocity {rail.velocity:g} m/s is more than the drive's no-load speed at its bus "
                         f"voltage, {v_max:.3g} m/s")
    force = prail.k_t * prail.current_peak * ratio * prail.eta
    mass = prail.M + (prail.J_a + prail.J_s) * ratio * ratio
    a_max = force / mass
    if rail.acceleration > a_max:
        raise ValueError(f"[rail] acceleration {rail.acceleration / G:.3g} g is more than the peak current gives the "
                         f"moving mass, {a_max / G:.3g} g")
    t_max = pwheel.k_t * pwheel.current_peak * getattr(pwheel, "N", 1.0)
    if wheel.max_torque > t_max:
        raise ValueError(f"[wheel] max torque {wheel.max_torque:g} N·m is more than the motor's peak, {t_max:.3g} N·m")


def load_limits(path: str | Path | None = None) -> tuple[AxisLimits, AxisLimits, TorqueLimits]:
    """(rail, seat, wheel) limits of ``config/gateway.toml`` (or ``path``), SI; errors name the field.

    The file uses the units in the key names (degrees for the seat, g for the rail's accelerations);
    ``[watchdog] timeout_ms`` applies to all three axes.
    """
    p = Path(path) if path is not None else LIMITS_FILE
    doc = load_toml(p)
    unknown = sorted(set(doc) - {"rail", "seat", "wheel", "watchdog"})
    if unknown:
        raise ConfigError(f"{p}: unknown table [{unknown[0]}] (known: rail, seat, wheel, watchdog)")
    wd = _table(doc, "watchdog", {"timeout_ms": ("watchdog_s", 1e-3)}, p)
    out: list[Any] = []
    base: tuple[Any, ...] = (RAIL_LIMITS, SEAT_LIMITS, TorqueLimits())
    for (name, keys), b in zip((("rail", _RAIL_KEYS), ("seat", _SEAT_KEYS), ("wheel", _WHEEL_KEYS)), base,
                               strict=True):
        vals = _table(doc, name, keys, p)
        vals.update(wd)
        try:
            out.append(dataclasses.replace(b, **vals))
        except ValueError as exc:
            raise ConfigError(f"{p}:[{name}]: {exc}") from None
    limits = (out[0], out[1], out[2])
    from services.platform.params import load_platform  # here: the limits alone need no platform parameters

    try:
        check_against_platform(limits, load_platform())
    except ValueError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    return limits
