"""Bust dynamics of the seat + driver system, paper §III.D eq. (38)–(39) (from §II.D.2 eq. (15)–(19)).

The seat (or only its back) and the driver form one rigid body hinged on the seat's rotation axis O₁, with
its centre of gravity G at the distance ρ from the axis, the line O₁G making the angle φ with the vertical
z₁ at θ = 0. Free of the screw force (F_t2 = 0 in eq. (19)) and carried by a cabin of longitudinal
acceleration ẍ, the body's angular acceleration is, in the paper's frame (eq. (38))::

    θ̈_p = [m g ρ sin(φ + θ_p) − m ẍ ρ cos(φ + θ_p)] / (J + m ρ²)
           └── gravity term ──┘   └── acceleration term, eq. (39) ──┘

Only the acceleration term is cued (the gravity term is there at rest too; the screw, or in a car the seat's
structure, balances it)::

    θ̈_v,p = −m ẍ ρ cos(φ + θ_p) / (J + m ρ²)                                              eq. (39)

Checks and corrections of the printed equations (seed 000_daa77c823780d990):

* (38) is (19) with F_t2 = 0, term by term — gravity with +, the acceleration with − — checked symbolically by
  tests/seat/test_bust.py. Its sign agrees with §III.D's text and Fig. 16's ("the driver's bust rocks in the
  reverse direction of the acceleration", "the seat's linear acceleration occurs in the opposite direction of
  the vehicle acceleration"): for ẍ > 0 and |φ + θ| < 90° (G above the axis), θ̈_v,p < 0 while the paper's θ
  is positive in the sense that moves G toward +x (eq. (16)–(17): ∂(O₁G)/∂θ = ρ(cos, 0, −sin)).
* (18) "by neglecting the second order term θ̇²": nothing is neglected — the θ̇² terms of γ(G), eq. (17),
  cancel exactly in the moment about y₁ (ρ cos·(−θ̇²ρ sin) − ρ sin·(−θ̇²ρ cos) = 0), so (18), (19) and (38)
  are exact for the rigid hinged body, not small-rate approximations.
* (18) names J_t2 "the whole seat and driver mass"; it is an inertia about G [kg·m²] (appendix: 17.71).
* §III.D's "a similar modeling approach as described in section II.C.2" is §II.D.2 (the seat model).
* Sign convention: minisim's seat angle (messages.SeatSetpoint, the gateway's axis 2) is positive
  *backwards* (the driver reclines), the rail's x positive forward. The paper's θ is positive toward +x
  (forward), so θ = −θ_p here and, with ψ = −φ the angle of O₁G behind the vertical::

      θ̈ = [−m g ρ sin(φ − θ) + m ẍ ρ cos(φ − θ)] / (J + m ρ²)

  A forward acceleration rocks the bust backwards (θ̈_v > 0): the opposite direction, as the paper says.
  The appendix's φ = −π/6 puts G 30° behind the vertical through the axis.

Parameters of the whole seat are the plant's, config/platform.toml [seat] (J_t, m_t, ρ, φ, g; one source of
truth with services/platform/plant.py); those of the seat back alone are in config/seat.toml [back].
Everything here is pure: floats or numpy arrays in, same out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from services.common.params import CONFIG_DIR, ConfigError, load_params, load_toml

PARTS = ("seat", "back")
"""The paper's manual switch (§II.B.2, Fig. 3): the whole seat or only the seat back rotates."""

SEAT_CONFIG = CONFIG_DIR / "seat.toml"
PLATFORM_CONFIG = CONFIG_DIR / "platform.toml"

X = TypeVar("X", float, np.ndarray)


@dataclass(frozen=True, slots=True)
class BustParams:
    """The hinged body of eq. (38): seat (or seat back) + driver (or the driver's upper body)."""

    J: float = 17.71  # [kg·m²] inertia about G, J_t2 of eq. (18) (appendix B)
    m: float = 90.0  # [kg] mass M_t (appendix B)
    rho: float = 0.33  # [m] axis O₁ to G (appendix B)
    phi: float = -math.pi / 6  # [rad] angle of O₁G from z₁ at θ = 0, paper's sense (toward +x positive)
    g: float = 9.81  # [m/s²] as in appendix B
    head_radius: float = 0.95  # [m] axis to the driver's vestibule (§II.B.2: "≈ 0.95 m")

    def __post_init__(self) -> None:
        for name in ("J", "m", "rho", "phi", "g", "head_radius"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        for name in ("J", "rho", "g", "head_radius"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.m <= 0:
            raise ValueError(f"m must be > 0, got {self.m!r}")
        if self.J + self.m * self.rho**2 <= 0:
            raise ValueError("J + m ρ² must be > 0")

    @property
    def inertia(self) -> float:
        """[kg·m²] J + m ρ², the inertia about the seat axis (denominator of (38))."""
        return self.J + self.m * self.rho**2


def gravity_term(theta: X, p: BustParams) -> X:
    """[rad/s²] gravity's share of eq. (38), backwards positive; ``theta`` backwards positive [rad]."""
    out: X = -p.m * p.g * p.rho * np.sin(p.phi - theta) / p.inertia
    return out


def acceleration_term(xdd: X, p: BustParams, theta: X | float = 0.0) -> X:
    """[rad/s²] eq. (39): the bust's angular acceleration from the cabin's acceleration ``xdd`` [m/s², forward +],
    backwards positive (so of the sign of ``xdd``: the bust rocks the opposite way to the acceleration)."""
    out: X = p.m * xdd * p.rho * np.cos(p.phi - theta) / p.inertia
    return out


def angular_acceleration(theta: X, xdd: X, p: BustParams) -> X:
    """[rad/s²] eq. (38), backwards positive: gravity term + acceleration term."""
    out: X = gravity_term(theta, p) + acceleration_term(xdd, p, theta)
    return out


def paper_angular_acceleration(theta_p: float, xdd: float, p: BustParams) -> float:
    """Eq. (38) exactly as printed, in the paper's sense of θ (toward +x positive) — for cross-checks."""
    return (p.m * p.g * p.rho * math.sin(p.phi + theta_p) - p.m * xdd * p.rho * math.cos(p.phi + theta_p)) / p.inertia


def gain(p: BustParams) -> float:
    """[rad/s² per m/s²] c = ∂θ̈_v/∂ẍ at θ = 0: eq. (39) is θ̈_v = c·ẍ at the neutral posture (c > 0 when G is
    above the axis). In a car the seat does not rotate, so the bust's tendency is evaluated at θ = 0."""
    return p.m * p.rho * math.cos(p.phi) / p.inertia


def seat_linear(theta_dd: X, p: BustParams) -> X:
    """[m/s², forward +] linear (tangential) acceleration at the vestibule of a seat angular acceleration
    ``theta_dd`` (backwards +): −r·θ̈ — a backward rocking moves the head backwards."""
    out: X = -p.head_radius * theta_dd
    return out


def combined_cue(a_platform: X, theta_dd: X, p: BustParams) -> X:
    """[m/s², forward +] what the bust is subjected to (§III.D, Fig. 16): the platform's acceleration and, at
    the same time, the seat's linear acceleration in the opposite direction — the difference of the two."""
    out: X = a_platform + seat_linear(theta_dd, p)
    return out


def car_reference(ax: X, p: BustParams) -> X:
    """[m/s², forward +] the same combination in the car: the vehicle's acceleration and the bust's rocking
    from eq. (39) at θ = 0, ax − r·c·ax. :func:`combined_cue` should reproduce it."""
    out: X = ax + seat_linear(gain(p) * ax, p)
    return out


# --- parameters -----------------------------------------------------------------------------------------


def _seat_table(path: str | Path) -> dict[str, Any]:
    doc = load_toml(path)
    table = doc.get("seat")
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: missing table [seat]")
    return table


def seat_bust(platform: str | Path | None = None, head_radius: float = 0.95) -> BustParams:
    """The whole seat's bust from the plant's parameters, ``config/platform.toml`` [seat] (J_t, m_t, rho, phi, g).

    Read through services.platform.params.SeatParams (read-only), so the seat cueing and the emulated
    drive use the same numbers.
    """
    from services.platform.params import SeatParams

    path = PLATFORM_CONFIG if platform is None else Path(platform)
    sp = load_params(SeatParams, path, table="seat")
    return BustParams(J=sp.J_t, m=sp.m_t, rho=sp.rho, phi=sp.phi, g=sp.g, head_radius=head_radius)


def back_bust(path: str | Path | None = None) -> BustParams:
    """The seat back alone with the driver's upper body, ``config/seat.toml`` [back] (values justified there)."""
    return load_params(BustParams, SEAT_CONFIG if path is None else path, table="back")


def bust_for(part: str, *, seat_config: str | Path | None = None, platform: str | Path | None = None) -> BustParams:
    """BustParams of ``part`` ('seat' or 'back'). The whole seat's head radius comes from ``seat.toml`` [seat]."""
    if part not in PARTS:
        raise ConfigError(f"unknown seat part {part!r} (known: {', '.join(PARTS)})")
    if part == "back":
        return back_bust(seat_config)
    cfg = SEAT_CONFIG if seat_config is None else Path(seat_config)
    table = _seat_table(cfg)
    unknown = sorted(set(table) - {"head_radius"})
    if unknown:
        raise ConfigError(f"{cfg}:seat.{unknown[0]}: unknown key (the seat's bust comes from platform.toml; "
                          "only head_radius here)")
    r = table.get("head_radius", 0.95)
    if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) or r < 0:
        raise ConfigError(f"{cfg}:seat.head_radius: expected a finite number >= 0, got {r!r}")
    return seat_bust(platform, float(r))
