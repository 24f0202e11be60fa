"""Plant models of the drives: eq. (13) against scipy, the paper's capability figures, gravity, wheel, batch runs.

Reference values: the paper (seed 000_daa77c823780d990) — appendix VI for the parameters, §II.B for the figures
(rail ±0.66 g continuous, ±1.32 g peak, 3.95 m/s; seat ±10°, ±0.127 g / ±0.662 g at the vestibule 0.95 m from the
seat axis), eq. (13) for the rail's transfer function and eq. (19) for the seat's gravity balance.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from services.common.params import ConfigError
from services.platform import plant as P

G = 9.81  # [m/s²] the paper's g (appendix B)
DT = 0.001
RAIL, SEAT, WHEEL = P.load_platform()
VESTIBULE = 0.95  # [m] seat axis to the driver's vestibule (§II.B)


def settle(p: P.PlantParams, demand: float, n: int, s: P.PlantState | None = None, **kw: float) -> P.PlantState:
    s = P.initial_state(p) if s is None else s
    for _ in range(n):
        s = P.step(s, demand, DT, p, **kw)  # type: ignore[arg-type]
    return s


# --- configuration -------------------------------------------------------------------------------------------


def test_config_matches_defaults() -> None:
    pairs: list[tuple[P.PlantParams, P.PlantParams]] = [
        (RAIL, P.RailParams()), (SEAT, P.SeatParams()), (WHEEL, P.WheelParams())]
    for loaded, default in pairs:
        for f in dataclasses.fields(default):
            a, b = getattr(loaded, f.name), getattr(default, f.name)
            assert a == pytest.approx(b, rel=1e-6), f.name


@pytest.mark.parametrize(("text", "message"), [
    ("[rail]\nR = -1.0\n[seat]\n[wheel]\n", r"rail.*R must be"),
    ("[rail]\n[seat]\nlever = 0.2\n[wheel]\n", r"seat\.lever: unknown parameter"),
    ("[rail]\ninertia = 1.0\n[seat]\n[wheel]\n", r"rail\.inertia: unknown parameter"),  # derived, not a key
    ("[rail]\nk_t = 'big'\n[seat]\n[wheel]\n", r"rail\.k_t: expected a number"),
    ("[rail]\n[seat]\n", r"missing table \[wheel\]"),
])
def test_config_errors_name_the_field(tmp_path: Path, text: str, message: str) -> None:
    bad = tmp_path / "platform.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=message):
        P.load_platform(bad)


def test_bad_arguments() -> None:
    s = P.initial_state(RAIL)
    with pytest.raises(ValueError, match="dt"):
        P.step(s, 1.0, 0.0, RAIL)
    with pytest.raises(ValueError, match="substeps"):
        P.step(s, 1.0, DT, RAIL, substeps=0)
    with pytest.raises(ValueError, match="position"):
        P.initial_state(RAIL, 0.7)
    with pytest.raises(ValueError, match="current_peak"):
        P.RailParams(current_peak=1.0)


# --- rail ----------------------------------------------------------------------------------------------------


def test_rail_reflected_inertia_by_hand() -> None:
    # eq. (11) with appendix VI: J_1 = 2π/p J_a + 2π/p J_s + p/(2πη) M (N = 1)
    k = 2 * math.pi / 0.025
    j1 = k * 98e-5 + k * 17e-5 + 0.025 / (2 * math.pi * 0.9) * 180.0
    f1 = 0.025 / (2 * math.pi * 0.9) * 0.1  # third term with f_x1 (printed f_s1); f_a1 = 0
    assert RAIL.inertia == pytest.approx(j1, rel=1e-9)
    assert j1 == pytest.approx(1.0848, abs=1e-4)
    assert RAIL.viscous == pytest.approx(f1, rel=1e-6)
    assert P.torque_to_accel(RAIL) == pytest.approx(1 / j1, rel=1e-9)
    # back-emf: 135 V/krpm = 135/(1000·2π/60) V·s/rad; eq. (12) 2πN k_e/p
    assert RAIL.emf == pytest.approx(k * 135 / (1000 * 2 * math.pi / 60), rel=1e-6)
    num, den = P.rail_transfer_function(RAIL)
    assert num == [pytest.approx(1.07)]
    assert den == pytest.approx([j1 * 0.0192, j1 * 2.47 + f1 * 0.0192, f1 * 2.47 + RAIL.emf * 1.07, 0.0], rel=1e-6)


def test_rail_step_voltage_equals_lsim_of_eq13() -> None:
    # eq. (13) is the linear model: compare with the Coulomb torque f_s set to 0 in a copy (with it, it is not linear)
    p = dataclasses.replace(RAIL, f_s=0.0)
    num, den = P.rail_transfer_function(p)
    n, u = 300, 20.0  # 0.3 s of a 20 V step: ≈ 17 mm, far from the stops
    t = np.arange(n + 1) * DT
    _, x_ref, _ = signal.lsim((num, den), np.full(n + 1, u), t)
    s = P.initial_state(p)
    x = [0.0]
    for _ in range(n):
        s = P.step_voltage(s, u, DT, p)
        x.append(s.position)
    assert not s.end_stop
    assert float(np.max(np.abs(np.asarray(x) - x_ref))) < 1e-7 * float(np.max(np.abs(x_ref)))
    # steady state: ẋ → U k_t/(f R + k_emf k_t) ≈ U/k_emf (eq. (13) at s → 0, times s)
    assert s.velocity == pytest.approx(u * p.k_t / (p.viscous * p.R + p.emf * p.k_t), rel=1e-3)


def test_rail_acceleration_capability() -> None:
    # §II.B: ±1.32 g at peak current, ±0.66 g continuous (10 ms after the demand: the current loop has settled)
    for demand, figure in ((1e9, 1.32), (RAIL.current_continuous, 0.66)):
        for sign in (1.0, -1.0):
            s = settle(RAIL, sign * demand, 10)
            assert sign * s.acceleration / G == pytest.approx(figure, rel=0.1)
            assert sign * s.acceleration / G == pytest.approx(figure, rel=0.01)  # the model is closer than that


def test_rail_peak_speed_over_half_the_rail() -> None:
    # §II.B: 3.95 m/s = √(2·1.32 g·0.6 m) — from the rear stop to the centre at peak current
    assert math.sqrt(2 * 1.32 * G * 0.6) == pytest.approx(3.95, abs=0.01)
    s = P.initial_state(RAIL, -0.6)
    n = 0
    while s.position < 0.0:
        s = P.step(s, 1e9, DT, RAIL)
        n += 1
    assert s.velocity == pytest.approx(3.95, rel=0.1)
    assert s.velocity == pytest.approx(3.95, rel=0.02)
    assert s.voltage < RAIL.bus_voltage  # still tracking the peak current: the bus is high enough
    assert abs(s.current) == pytest.approx(RAIL.current_peak, rel=1e-3)


def test_i2t_folds_a_sustained_peak_back_to_continuous() -> None:
    # documented: peak for peak_time, then the limit reaches I_c in 2·FOLDBACK_BAND·peak_time (2.0 s + 0.4 s)
    p = dataclasses.replace(RAIL, end_stop=100.0, bus_voltage=1e5)  # long rail, so only the current matters
    t_fold = p.peak_time * (1 + 2 * P.FOLDBACK_BAND)
    out, s = P.run(np.full(int(t_fold / DT) + 100, -1e9), DT, p)
    i = -out[:, P.RUN_COLUMNS.index("current")]
    assert i[int(0.99 * p.peak_time / DT)] == pytest.approx(p.current_peak, rel=1e-6)
    mid = i[int(0.5 * (p.peak_time + t_fold) / DT)]
    assert p.current_continuous < mid < p.current_peak
    assert np.all(np.diff(i[int(p.peak_time / DT):]) <= 1e-9)  # falls monotonically, no chattering
    assert i[int(t_fold / DT) + 20] == pytest.approx(p.current_continuous, rel=1e-3)
    assert s.i2t == pytest.approx(1 + P.FOLDBACK_BAND)
    # cooling: demand 0 lets the account fall; the peak comes back
    _, s2 = P.run(np.zeros(3000), DT, p, s)
    assert s2.i2t < s.i2t - 0.5
    s3 = P.step(s2, 1e9, DT, p)
    assert s3.current == pytest.approx(p.current_peak, rel=1e-3)


def test_rail_end_stops() -> None:
    for sign in (1.0, -1.0):
        s = P.initial_state(RAIL)
        hit_at = None
        for n in range(1500):
            s = P.step(s, sign * 1e9, DT, RAIL)
            assert abs(s.position) <= 0.6 + 1e-3
            if s.end_stop and hit_at is None:
                hit_at = n
        assert hit_at is not None and 200 < hit_at < 600  # √(2·0.6/12.95) = 0.30 s, then speed-limited
        assert s.end_stop and s.position == sign * 0.6 and s.velocity == 0.0
        back = P.step(s, -sign * RAIL.current_continuous, DT, RAIL)
        assert sign * back.velocity < 0.0  # leaves the stop when pulled away
    assert not P.step(P.initial_state(RAIL), 1.0, DT, RAIL).end_stop


# --- seat ----------------------------------------------------------------------------------------------------


def hand_holding_current(theta: float) -> float:
    """eq. (19) at rest, through the screw (14) and the lever (20), by hand with appendix VI's values."""
    m_t, g, rho, phi = 90.0, 9.81, 0.33, -math.pi / 6
    geometry = 0.005 / (2 * math.pi * 0.8 * 0.16 * 5.0)  # p_2/(2π η_2 l N_2): seat-axis moment → motor torque
    # minisim's seat angle is backwards-positive, the paper's θ forwards-positive: θ_paper = −theta
    return m_t * g * rho * math.sin(phi - theta) * geometry / 0.145


@pytest.mark.parametrize("deg", [-10.0, 0.0, 10.0])
def test_seat_static_balance(deg: float) -> None:
    th = math.radians(deg)
    ih = hand_holding_current(th)
    assert P.holding_current(SEAT, th) == pytest.approx(ih, rel=1e-9)
    assert ih < 0  # φ = −π/6: gravity pulls the seat backwards (+θ); at θ = 0 ih = −1.249 A
    s = settle(SEAT, ih, 500, P.initial_state(SEAT, th, ih))
    assert abs(s.position - th) < 1e-9 and abs(s.velocity) < 1e-9
    assert s.current == pytest.approx(ih, rel=1e-9)
    # without current the seat falls backwards with (T_g − Coulomb)/J_2 once it moves (the Coulomb torque
    # f_a2 + f_s2/N_2 = 0.06 N·m opposes the fall; T_g = −k_t·ih is 0.12–0.23 N·m over ±10°)
    s = settle(SEAT, 0.0, 100, P.initial_state(SEAT, th, ih))
    assert s.velocity > 0.0
    expected = (-ih * 0.145 - 0.05 - 0.05 / 5) / SEAT.inertia
    assert s.acceleration == pytest.approx(expected, rel=0.05)


def test_seat_reflected_inertia_by_hand() -> None:
    # eq. (22) with appendix VI (J_t2 = 17.71 kg·m², J_a2 = 5e-4, J_s2 = 0.626e-5)
    k = 2 * math.pi * 0.16 / 0.005
    j2 = k * 5 * 5e-4 + k / 5 * 0.626e-5 + 0.005 / (2 * math.pi * 0.8 * 0.16 * 5) * (17.71 + 90 * 0.33**2)
    assert SEAT.inertia == pytest.approx(j2, rel=1e-9)
    assert j2 == pytest.approx(0.537, abs=1e-3)


@pytest.mark.parametrize("deg", [-10.0, 0.0, 10.0])
def test_seat_vestibule_acceleration_capability(deg: float) -> None:
    # §II.B: ±0.127 g continuous, ±0.662 g peak at the vestibule; θ̈ = a/0.95 m
    th = math.radians(deg)
    for demand, figure in ((SEAT.current_continuous, 0.127), (1e9, 0.662)):
        acc = []
        for sign in (1.0, -1.0):
            s = settle(SEAT, sign * demand, 15, P.initial_state(SEAT, th, P.holding_current(SEAT, th)))
            acc.append(sign * s.acceleration * VESTIBULE / G)
        weaker = min(acc)  # the direction against gravity (−θ, forwards): the limits are sized for it
        assert weaker >= 0.9 * figure
        if deg == 0.0:
            assert weaker == pytest.approx(figure, rel=0.1)


def test_seat_reaches_ten_degrees() -> None:
    ten = math.radians(10.0)
    for sign in (1.0, -1.0):
        s = P.initial_state(SEAT, 0.0, P.holding_current(SEAT, 0.0))
        n = 0
        while sign * s.position < ten:
            s = P.step(s, sign * 1e9, DT, SEAT)
            n += 1
            assert not s.end_stop and n < 1000
        assert n < 400  # ≈ √(2·10°/6.8 rad/s²) = 0.23 s
        s = settle(SEAT, sign * 1e9, 500, s)  # and the hard stop at 12° holds it
        assert s.end_stop and s.position == sign * math.radians(12.0) and s.velocity == 0.0


def test_seat_rail_acceleration_coupling() -> None:
    # eq. (19)/(38): a forward cabin acceleration ẍ tips the seat (and the bust) backwards, +m_t ρ cos(φ) ẍ at
    # θ = 0 in minisim's backwards-positive angle (through the geometry factor)
    ih = P.holding_current(SEAT)
    s = settle(SEAT, ih, 20, P.initial_state(SEAT, 0.0, ih), rail_accel=5.0)
    geometry = 0.005 / (2 * math.pi * 0.8 * 0.16 * 5.0)
    torque = geometry * 90.0 * 0.33 * math.cos(-math.pi / 6) * 5.0 - SEAT.coulomb  # moving backwards: − Coulomb
    assert s.velocity > 0
    assert s.acceleration == pytest.approx(torque / SEAT.inertia, rel=0.05)


# --- wheel ---------------------------------------------------------------------------------------------------


def test_wheel_hand_torque_terminal_speed() -> None:
    p = dataclasses.replace(WHEEL, end_stop=1000.0)
    torque = 0.35
    s = settle(p, 0.0, 6000, load=torque)  # 7.5 time constants J/b = 0.8 s
    assert s.velocity == pytest.approx((torque - p.coulomb) / p.damping, rel=0.01)  # 5 rad/s
    assert abs(s.current) < 1e-6  # the drive's current loop holds zero torque against the back-emf


def test_wheel_end_of_lock() -> None:
    s = P.initial_state(WHEEL)
    v_hit = None
    worst = 0.0
    for _ in range(5000):
        s = P.step(s, 0.0, DT, WHEEL, load=5.0)
        if s.end_stop and v_hit is None:
            v_hit = s.velocity
        worst = max(worst, s.position)
    assert v_hit is not None and s.end_stop
    # a critically damped stop penetrates less than the undamped v/ω_n plus the static deflection
    omega = math.sqrt(WHEEL.stop_stiffness / WHEEL.J)
    assert worst - WHEEL.end_stop < v_hit / omega + 5.0 / WHEEL.stop_stiffness
    assert abs(s.velocity) < 1e-3  # stopped, held by the spring: 5 N·m/500 N·m/rad
    assert s.position == pytest.approx(WHEEL.end_stop + 5.0 / WHEEL.stop_stiffness, abs=1e-4)
    s = settle(WHEEL, 0.0, 300, s, load=-4.0)  # pushed back, it leaves the stop
    assert s.position < WHEEL.end_stop and not s.end_stop


# --- batch, properties ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("p", [RAIL, SEAT, WHEEL], ids=["rail", "seat", "wheel"])
def test_step_equals_run_equals_halves(p: P.PlantParams) -> None:
    rng = np.random.default_rng(6)
    currents = rng.normal(0.0, p.current_peak, 400)
    loads = rng.normal(0.0, 1.0, 400)
    s = P.initial_state(p)
    rows = []
    for c, ld in zip(currents, loads, strict=True):
        s = P.step(s, float(c), DT, p, load=float(ld))
        rows.append(s[:8])
    out, last = P.run(currents, DT, p, load=loads)
    assert np.array_equal(out, np.asarray(rows, dtype=float))
    assert last == s
    a, sa = P.run(currents[:150], DT, p, load=loads[:150])
    b, sb = P.run(currents[150:], DT, p, sa, load=loads[150:])
    assert np.array_equal(np.vstack([a, b]), out) and sb == last
    assert P.step(P.initial_state(p), math.nan, DT, p) == P.step(P.initial_state(p), 0.0, DT, p)


demands = st.lists(st.tuples(st.floats(allow_nan=False, allow_infinity=False, width=64),
                             st.integers(min_value=1, max_value=40)), min_size=1, max_size=25)


@pytest.mark.parametrize("p", [RAIL, SEAT, WHEEL], ids=["rail", "seat", "wheel"])
@settings(max_examples=40, deadline=None)
@given(seq=demands)
def test_current_never_exceeds_peak(p: P.PlantParams, seq: list[tuple[float, int]]) -> None:
    # The loop itself never overshoots; the back-emf feed-forward uses the speed at the start of each 0.1 ms
    # substep, so a fast change of speed leaks a little: rail/seat < 1e-4 of the peak (seen: 1e-6), wheel < 1 %
    # when the rim bounces off its end-of-lock spring near its no-load speed (≈ 90 rad/s; seen: 0.07 %).
    tol = 1e-4 if not isinstance(p, P.WheelParams) else 0.01
    s = P.initial_state(p)
    for demand, n in seq:
        for _ in range(n):
            s = P.step(s, demand, DT, p)
            assert abs(s.current) <= p.current_peak * (1 + tol)
            assert all(math.isfinite(x) for x in s[:6] + s[7:])
            assert abs(s.position) <= p.end_stop + (0.0 if not isinstance(p, P.WheelParams) else 1.0)
