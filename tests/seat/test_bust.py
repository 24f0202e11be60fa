"""Bust dynamics, paper §III.D eq. (38)–(39): derivation, sign, the Fig. 16 numbers, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.cueing.vestibular import SPECIFIC_FORCE_THRESHOLD
from services.platform.plant import load_platform
from services.seat import bust
from services.seat.bust import BustParams

SEAT = bust.bust_for("seat")
BACK = bust.bust_for("back")
angles = st.floats(-0.5, 0.5)
accels = st.floats(-15.0, 15.0)


def _hinged_body_accel(theta_p: float, theta_dot: float, xdd: float, p: BustParams) -> float:
    """θ̈ of the hinged body from the vectors of eq. (15)–(17) (paper's frame, x forward, z up, rotation about +y),
    θ̇² terms kept: moment balance about O₁, J θ̈ + [O₁G × m γ(G)]_y = [O₁G × m g]_y, solved for θ̈ (it is linear)."""
    a = p.phi + theta_p
    og = p.rho * np.array([math.sin(a), 0.0, math.cos(a)])
    grav = np.array([0.0, 0.0, -p.g])

    def residual(tdd: float) -> float:
        gamma = (np.array([xdd, 0.0, 0.0]) + tdd * p.rho * np.array([math.cos(a), 0.0, -math.sin(a)])
                 - theta_dot**2 * p.rho * np.array([math.sin(a), 0.0, math.cos(a)]))          # eq. (16)–(17)
        return float(p.J * tdd + np.cross(og, p.m * gamma)[1] - np.cross(og, p.m * grav)[1])

    r0, r1 = residual(0.0), residual(1.0)
    return -r0 / (r1 - r0)


@settings(max_examples=100, deadline=None)
@given(theta=angles, theta_dot=st.floats(-3.0, 3.0), xdd=accels)
def test_eq38_is_the_moment_balance_exactly_and_theta_dot_squared_cancels(theta: float, theta_dot: float,
                                                                         xdd: float) -> None:
    """(38) = (19) with F_t2 = 0, and (18)'s "neglected" θ̇² terms cancel exactly in the moment (any θ̇)."""
    expect = _hinged_body_accel(theta, theta_dot, xdd, SEAT)
    assert bust.paper_angular_acceleration(theta, xdd, SEAT) == pytest.approx(expect, rel=1e-9, abs=1e-9)
    # minisim's backwards-positive θ is the paper's −θ
    assert bust.angular_acceleration(-theta, xdd, SEAT) == pytest.approx(-expect, rel=1e-9, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(theta=angles, xdd=accels)
def test_gravity_and_acceleration_terms_separate(theta: float, xdd: float) -> None:
    total = bust.angular_acceleration(theta, xdd, SEAT)
    assert total == pytest.approx(bust.gravity_term(theta, SEAT) + bust.acceleration_term(xdd, SEAT, theta), abs=1e-12)
    assert bust.angular_acceleration(theta, 0.0, SEAT) == pytest.approx(bust.gravity_term(theta, SEAT), abs=1e-12)
    assert bust.acceleration_term(0.0, SEAT, theta) == 0.0


def test_fig16_bust_acceleration_is_opposite_and_the_bust_feels_the_difference() -> None:
    """§III.D, Fig. 16: a 3 m/s² platform acceleration, appendix B values (J_t 17.71, m_t 90, ρ 0.33, φ = −π/6).

    By hand: J + mρ² = 17.71 + 90·0.33² = 27.511 kg·m²; eq. (39): −90·3·0.33·cos(π/6)/27.511 = −2.8048 rad/s²
    (paper's sense: opposite to ẍ); at the vestibule 0.95 m (§II.B.2) the seat's linear acceleration is
    −0.95·2.8048 = −2.6646 m/s², opposite to the platform's; the bust is subjected to the difference,
    3 − 2.6646 = 0.3354 m/s², which exceeds the 0.17 m/s² perception threshold (Reid & Nahon 1985), as the text says.
    """
    assert SEAT.inertia == pytest.approx(27.511, abs=1e-9)
    paper = bust.paper_angular_acceleration(0.0, 3.0, SEAT) - bust.paper_angular_acceleration(0.0, 0.0, SEAT)
    assert paper == pytest.approx(-2.8048, abs=1e-4)
    assert paper < 0 < 3.0                                                        # opposite sign to ẍ
    back_rock = bust.acceleration_term(3.0, SEAT)                                 # minisim: backwards positive
    assert back_rock == pytest.approx(2.8048, abs=1e-4)
    lin = bust.seat_linear(back_rock, SEAT)
    assert lin == pytest.approx(-2.6646, abs=1e-4)
    felt = bust.combined_cue(3.0, back_rock, SEAT)
    assert felt == pytest.approx(3.0 - 2.6646, abs=1e-4)
    assert felt == pytest.approx(bust.car_reference(3.0, SEAT), abs=1e-12)
    assert felt > SPECIFIC_FORCE_THRESHOLD
    # the gravity term, separated: G 30° behind the vertical pulls backwards, 90·9.81·0.33·sin(π/6)/27.511
    assert bust.gravity_term(0.0, SEAT) == pytest.approx(5.2953, abs=1e-4)


def test_the_whole_seat_uses_the_plants_parameters() -> None:
    """One source of truth: config/platform.toml [seat] (services/platform/plant.py SeatParams)."""
    _, sp, _ = load_platform()
    assert (SEAT.J, SEAT.m, SEAT.rho, SEAT.phi, SEAT.g) == (sp.J_t, sp.m_t, sp.rho, sp.phi, sp.g)
    assert SEAT.head_radius == 0.95


def test_the_back_is_lighter_and_rocks_more_per_unit_acceleration() -> None:
    assert BACK.inertia < SEAT.inertia and BACK.rho < SEAT.rho and BACK.m < SEAT.m
    assert bust.gain(BACK) > bust.gain(SEAT) > 0
    assert bust.gain(SEAT) == pytest.approx(90 * 0.33 * math.cos(math.pi / 6) / 27.511, rel=1e-12)


def test_the_seat_axis_can_deliver_the_cueing_limit_against_gravity() -> None:
    """The seat cueing's 1.311 rad/s² (0.127 g at 0.95 m, §II.B.2) is within the plant's continuous current,
    with the worst gravity moment over ±10° and the Coulomb torque: (k_t I_c − C − max|T_g|)/J_2."""
    from services.seat.cueing import SeatCueingParams

    _, sp, _ = load_platform()
    worst_gravity = sp.gravity_gain * max(abs(math.sin(t + sp.phi)) for t in np.linspace(-0.1746, 0.1746, 101))
    capability = (sp.k_t * sp.current_continuous - sp.coulomb - worst_gravity) / sp.inertia
    limit = SeatCueingParams().accel_max
    assert limit == pytest.approx(0.127 * 9.80665 / 0.95, rel=2e-3)
    assert capability >= limit


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="m must be > 0"):
        BustParams(m=0.0)
    with pytest.raises(ValueError, match="finite"):
        BustParams(phi=math.nan)
