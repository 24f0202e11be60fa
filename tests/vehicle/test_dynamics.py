"""Handling, suspension, head outputs, clutch/engine behaviour, chunking and determinism of the vehicle core."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing

import numpy as np
import pytest

from services.common.params import CONFIG_DIR, ConfigError
from services.vehicle import model as M

P = M.load_vehicle_params()
DT = 0.001
COL = {c: i for i, c in enumerate(M.OUTPUT_COLUMNS)}
B = P.body
MS = B.mass - B.unsprung_mass
LR = B.wheelbase - B.lf


def hold_speed(s: M.CarState, v: float, steer: float, n: int, brake: float = 0.0) -> tuple[M.CarState, M.Outputs]:
    """Step with a PI throttle holding vx at v (automatic gearbox)."""
    integ = 0.0
    o = None
    for _ in range(n):
        e = v - s.vx
        integ += e * DT
        thr = min(max(0.3 * e + 0.1 * integ + 0.1, 0.0), 1.0)
        s, o = M.step(s, M.Controls(thr, brake, 0.0, 1, steer), P, DT, automatic=True)
    assert o is not None
    return s, o


def axle_cornering_stiffness(fz: float) -> float:
    """Two tyres: 2 K_y(F_z), K_y = p_Ky1 F_z0 sin(2 atan(F_z/(p_Ky2 F_z0))) (Pacejka 2012, eq. 4.E25)."""
    t = P.tire
    return 2 * t.cornering_stiffness * t.fz0 * math.sin(2 * math.atan(fz / (t.cornering_stiffness_load * t.fz0)))


@pytest.fixture(scope="module")
def cornering() -> list[M.Outputs]:
    outs = []
    for sw in (0.05, 0.1, 0.15, 0.2):
        _, o = hold_speed(M.initial_state(P, speed=20.0, automatic=True), 20.0, sw, 10000)
        outs.append(o)
    return outs


def test_understeer_gradient_matches_linear_bicycle(cornering: list[M.Outputs]) -> None:
    """δ = L/R + K_us a_y, K_us = (m/L)(l_r/C_f − l_f/C_r) (Gillespie 1992, eq. 6-15), C at the static loads."""
    ff, fr = M.static_wheel_loads(P)
    k_us = B.mass / B.wheelbase * (LR / axle_cornering_stiffness(ff) - B.lf / axle_cornering_stiffness(fr))
    ay = np.array([o.ay for o in cornering])
    excess = np.array([o.road_wheel_angle - B.wheelbase * o.yaw_rate / o.speed for o in cornering])
    slope = np.polyfit(ay, excess, 1)[0]
    print(f"understeer gradient: simulated {slope:.3e}, bicycle model {k_us:.3e} rad/(m/s²) "
          f"({math.degrees(k_us) * M.G:.2f} °/g)")
    assert ay.max() < 2.0  # linear range
    assert k_us > 0
    assert abs(slope - k_us) <= 0.1 * k_us


def test_roll_in_a_turn_matches_static_transfer(cornering: list[M.Outputs]) -> None:
    """Steady roll: (K_φ − m_s g h_φ) φ = m_s h_φ a_y (moment balance of the sprung mass about the roll axis)."""
    h_phi = B.h_sprung - B.h_roll_centre
    for o in cornering:
        expected = MS * h_phi * o.ay / (B.roll_stiffness - MS * M.G * h_phi)
        assert o.roll > 0  # left turn, body rolls to the right (ISO 8855: right side down positive)
        assert abs(o.roll - expected) <= 0.03 * expected
        assert abs(o.roll - MS * h_phi * o.ay / B.roll_stiffness) <= 0.15 * expected  # the first order


def test_aligning_torque_restores_the_steering(cornering: list[M.Outputs]) -> None:
    """M_z = −(t_p + t_m) F_y,front: opposes a left steer; about (t_0 + t_m)·m a_y l_r/L at low slip."""
    for o in cornering:
        approx = -(P.tire.trail + P.tire.mechanical_trail) * B.mass * o.ay * LR / B.wheelbase
        assert o.aligning_torque < 0
        assert approx * 1.2 <= o.aligning_torque <= approx * 0.7


def test_pitch_under_braking_matches_static_transfer() -> None:
    """Steady pitch: (K_θ − m_s g h_s) θ = −m_s h_s a_x (pitch centre on the ground), nose down when braking."""
    s = M.initial_state(P, speed=25.0)
    out, _ = M.run(np.tile([0.0, 0.3, 1.0, 0, 0.0], (2000, 1)), P, DT, s)
    ax = out[-1, COL["ax"]]
    theta = out[-1, COL["pitch"]]
    expected = -MS * B.h_sprung * ax / (B.pitch_stiffness - MS * M.G * B.h_sprung)
    assert ax < -3.0
    assert theta > 0
    assert abs(theta - expected) <= 0.03 * expected
    # the accelerometer at the head feels the deceleration plus gravity through the dive: a cos θ − g sin θ
    fx = out[-1, COL["head_fx"]]
    assert abs(fx - (ax * math.cos(theta) - M.G * math.sin(theta))) < 0.05


def test_head_specific_force_at_rest_is_plus_g() -> None:
    out, _ = M.run(np.tile([0.0, 1.0, 1.0, 1, 0.0], (1000, 1)), P, DT, M.initial_state(P))
    np.testing.assert_allclose(out[-1, [COL["head_fx"], COL["head_fy"], COL["head_fz"]]], [0, 0, M.G], atol=1e-9)
    np.testing.assert_allclose(out[-1, [COL["head_wx"], COL["head_wy"], COL["head_wz"]]], 0, atol=1e-12)


def test_head_specific_force_in_steady_acceleration() -> None:
    """f ≈ (a, 0, g): exactly f_x = a cos θ − g sin θ, f_z = a sin θ + g cos θ (nose-up pitch θ < 0)."""
    s = M.initial_state(P, speed=15.0, gear=2)
    out, _ = M.run(np.tile([0.6, 0.0, 0.0, 2, 0.0], (3000, 1)), P, DT, s)
    a, th = out[-1, COL["ax"]], out[-1, COL["pitch"]]
    f = out[-1, [COL["head_fx"], COL["head_fy"], COL["head_fz"]]]
    assert a > 1.0 and th < 0
    assert abs(f[0] - (a * math.cos(th) - M.G * math.sin(th))) < 0.02
    assert abs(f[0] - a) < abs(M.G * th) + 0.02  # the pitch correction g|θ| is all that separates f_x from a
    assert abs(f[1]) < 1e-6
    assert abs(f[2] - M.G) < 0.05


def test_head_angular_velocity_in_a_turn(cornering: list[M.Outputs]) -> None:
    """ω_z at the head = ψ̇ cos θ cos φ − θ̇ sin φ ≈ yaw rate in a steady turn."""
    for o in cornering:
        assert abs(o.head_angular_velocity[2] - o.yaw_rate * math.cos(o.roll)) < 1e-4


def test_launch_with_clutch_and_throttle() -> None:
    s = M.initial_state(P)
    rows = []
    for i in range(6000):
        t = i * DT
        clutch = 1.0 if t < 0.5 else max(0.0, 1 - (t - 0.5) / 1.5)
        rows.append([0.3, 0.0, clutch, 1, 0.0])
    out, s = M.run(np.array(rows), P, DT, s)
    assert not s.stalled
    assert out[-1, COL["speed"]] > 5.0
    assert M.CLUTCH_STATES[int(out[-1, COL["clutch"]])] == "locked"
    assert "slipping" in {M.CLUTCH_STATES[int(c)] for c in out[:, COL["clutch"]]}
    assert out[:, COL["rpm"]].min() > P.engine.idle_rpm * 0.8
    # locked: engine speed = overall ratio × mean front wheel speed
    i1 = P.gearbox.ratios[0] * P.gearbox.final_drive
    assert abs(s.engine_speed - i1 * 0.5 * (s.wheel_speeds[0] + s.wheel_speeds[1])) < 1e-9


def test_clutch_release_without_throttle_stalls_then_restarts() -> None:
    """Momentum: J_e ω_idle shared with m R²/i² ≫ J_e drops the engine far below stall_rpm."""
    s = M.initial_state(P)
    rows = [[0.0, 0.0, 1.0 if i < 500 else max(0.0, 1 - (i - 500) / 200), 1, 0.0] for i in range(3000)]
    out, s = M.run(np.array(rows), P, DT, s)
    assert s.stalled
    assert out[-1, COL["stalled"]] == 1.0
    # restart: press the clutch and the start button, the engine fires and idles
    s2 = s
    for _ in range(3000):
        s2, o = M.step(s2, M.Controls(0.0, 1.0, 1.0, 1, 0.0, start=True), P, DT)
    assert not s2.stalled and abs(o.engine_rpm - P.engine.idle_rpm) < 50


def test_no_start_without_clutch_or_button() -> None:
    s = M.initial_state(P, engine_running=False)
    out, s = M.run(np.tile([0.0, 1.0, 0.0, 1, 0.0], (2000, 1)), P, DT, s)
    assert s.stalled and out[-1, COL["rpm"]] == 0.0


def test_never_creeps_with_the_brake_held() -> None:
    """|x| < 1 mm over 10 s: idling in gear with the clutch down, then in neutral with the clutch up."""
    s = M.initial_state(P)
    out1, s = M.run(np.tile([0.0, 1.0, 1.0, 1, 0.0], (10000, 1)), P, DT, s)
    out2, s = M.run(np.tile([0.0, 1.0, 0.0, 0, 0.0], (10000, 1)), P, DT, s)
    out = np.vstack([out1, out2])
    assert np.abs(out[:, COL["x"]]).max() < 1e-3
    assert np.abs(out[:, COL["y"]]).max() < 1e-3
    assert np.all(out[:, [COL["wheel_fl"], COL["wheel_fr"], COL["wheel_rl"], COL["wheel_rr"]]] == 0.0)
    assert not s.stalled


def test_no_jitter_after_stopping() -> None:
    """After a stop with the brake held, speeds are exactly zero (stick), not oscillating around it."""
    s = M.initial_state(P, speed=5.0, gear=0)
    out, s = M.run(np.tile([0.0, 0.5, 1.0, 0, 0.0], (5000, 1)), P, DT, s)
    tail = out[-1000:]
    assert np.all(tail[:, [COL["wheel_fl"], COL["wheel_fr"], COL["wheel_rl"], COL["wheel_rr"]]] == 0.0)
    assert np.abs(tail[:, COL["speed"]]).max() < 1e-9
    assert np.ptp(tail[:, COL["x"]]) < 1e-9


def _trace(n: int = 4000) -> np.ndarray:
    t = np.arange(n) * DT
    return np.column_stack([
        np.clip(0.5 + 0.5 * np.sin(t), 0, 1), np.where(t > 3.0, 0.4, 0.0), np.where(t < 0.3, 1.0, 0.0),
        np.ones(n), 0.5 * np.sin(2 * t),
    ])


def test_run_equals_halves_equals_step_loop() -> None:
    u = _trace()
    s0 = M.initial_state(P, speed=8.0, gear=1)
    whole, s_whole = M.run(u, P, DT, s0)
    a, s_mid = M.run(u[:1700], P, DT, s0)
    b, s_half = M.run(u[1700:], P, DT, s_mid)
    s = s0
    rows = []
    for r in u:
        s, o = M.step(s, M.Controls(r[0], r[1], r[2], int(r[3]), r[4]), P, DT)
        rows.append(M.outputs_row(o))
    assert np.array_equal(whole, np.vstack([a, b]))
    assert np.array_equal(whole, np.array(rows))
    assert s_whole == s_half == s
    assert whole.shape == (len(u), len(M.OUTPUT_COLUMNS))


def test_determinism() -> None:
    u = _trace(3000)
    a, _ = M.run(u, P, DT, M.initial_state(P, speed=8.0, gear=1), automatic=True)
    b, _ = M.run(u, P, DT, M.initial_state(P, speed=8.0, gear=1), automatic=True)
    assert np.array_equal(a, b)
    assert np.all(np.isfinite(a))


def test_outputs_names_match_the_vehicle_state_message() -> None:
    from services.common.messages import VehicleState

    fields = set(VehicleState.__struct_fields__) - {"t", "stamp_ns", "lane", "input_stamp_ns"}
    assert fields == set(M.Outputs._fields)


def test_toml_keys_match_dataclass_fields() -> None:
    with (CONFIG_DIR / "vehicle.toml").open("rb") as fh:
        doc = tomllib.load(fh)
    hints = typing.get_type_hints(M.VehicleParams)
    assert set(doc) == {f.name for f in dataclasses.fields(M.VehicleParams)}
    for name, table in doc.items():
        assert set(table) == {f.name for f in dataclasses.fields(hints[name])}, name
    assert M.load_vehicle_params() == M.VehicleParams()  # the file documents the defaults


def test_bad_parameter_names_the_field(tmp_path: typing.Any) -> None:
    f = tmp_path / "v.toml"
    f.write_text("[tire]\nradius = -1.0\n")
    with pytest.raises(ConfigError, match="tire"):
        M.load_vehicle_params(f)
    f.write_text("[body]\nmas = 1.0\n")
    with pytest.raises(ConfigError, match=r"body\.mas"):
        M.load_vehicle_params(f)


def test_tyre_force_is_mu_limited_and_linear_at_small_slip() -> None:
    """|F| ≤ μ F_z for any slip; F_y = K_y tan α and F_x = K_x κ in the linear range (slope 1 of f at 0)."""
    t = P.tire
    fz = t.fz0
    for vl, vt, w in ((20, 0, 25), (20, 0, 0), (20, 5, 60), (0.2, 0.3, 50), (-5, 1, 0)):
        fx, fy, jac, _, mu = M.tire_forces(t, 1.0, fz, vl, vt, w / t.radius * t.radius)
        assert math.hypot(fx, fy) <= mu * fz * (1 + 1e-12)
        assert jac >= 0
    fx, fy, _, _, _ = M.tire_forces(t, 1.0, fz, 20.0, -0.02, (20.0 + 0.002) / t.radius)
    ky = t.cornering_stiffness * t.fz0 * math.sin(2 * math.atan(1 / t.cornering_stiffness_load))
    assert abs(fy - ky * 0.001) < 0.01 * ky * 0.001
    assert abs(fx - t.slip_stiffness * fz * 1e-4) < 0.01 * t.slip_stiffness * fz * 1e-4


def test_reverse_launch_moves_backwards() -> None:
    rows = [[0.3, 0.0, 1.0 if i < 500 else max(0.0, 1 - (i - 500) / 1500), -1, 0.0] for i in range(4000)]
    out, s = M.run(np.array(rows), P, DT, M.initial_state(P))
    assert not s.stalled
    assert s.vx < -3.0 and out[-1, COL["x"]] < -3.0
    assert out[-1, COL["gear"]] == -1


def test_automatic_holds_with_brake_then_drives_away() -> None:
    """Automatic: no creep in D at idle with the brake held (launch clutch open below auto_engage_rpm)."""
    s = M.initial_state(P, automatic=True)
    out, s = M.run(np.tile([0.0, 1.0, 0.0, 1, 0.0], (5000, 1)), P, DT, s, automatic=True)
    assert np.abs(out[:, COL["x"]]).max() < 1e-3
    assert M.CLUTCH_STATES[int(out[-1, COL["clutch"]])] == "open"
    out, s = M.run(np.tile([0.5, 0.0, 0.0, 1, 0.0], (5000, 1)), P, DT, s, automatic=True)
    assert out[-1, COL["speed"]] > 8.0 and not s.stalled and s.gear >= 2
