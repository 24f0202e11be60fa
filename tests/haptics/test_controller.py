"""Bilateral controller: steady state against the aligning moment (vehicle model and linear tire theory),
direction-dependent efficiency, friction, end of lock, saturations, run/step/halves equality."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.jit import python_of
from services.common.params import ConfigError
from services.haptics import controller as ctl
from services.haptics.controller import ControllerParams, HapticsParams
from services.vehicle import model as car

P = ctl.load_haptics_params()
LP = P.linkage


def hold(p: HapticsParams, angle: float, aligning: float, speed: float, n: int = 3000,
         s: ctl.ControllerState | None = None) -> tuple[ctl.ControllerState, ctl.Output]:
    """The wheel held still at ``angle`` (a rigid hand) for n samples."""
    s = ctl.initial_state(p, angle) if s is None else s
    o = None
    for _ in range(n):
        s, o = ctl.step(s, ctl.HapticsInput(angle, 0.0, aligning, speed), p)
    assert o is not None
    return s, o


def steady_cornering(steer: float, speed: float = 60 / 3.6, seconds: float = 6.0) -> car.Outputs:
    vp = car.load_vehicle_params()
    cs = car.initial_state(vp, speed=speed, automatic=True)
    out = None
    for _ in range(round(seconds / 0.001)):
        v = out.speed if out is not None else speed
        cs, out = car.step(cs, car.Controls(min(max(0.25 + 0.5 * (speed - v), 0.0), 1.0), 0.0, 0.0, 1, steer), vp,
                           0.001, automatic=True)
    assert out is not None
    return out


def test_config_file_is_the_defaults() -> None:
    assert ctl.load_haptics_params() == HapticsParams()


def test_steady_state_wheel_torque_is_aligning_moment_through_ratio_and_efficiency() -> None:
    """Steady cornering at 60 km/h (vehicle model): the held wheel's torque is η_b·M/n to 1e-9.

    Reference for M itself (linear tire theory, Pacejka 2012 §3.2 / Gillespie 1992 ch. 8): in a steady turn the
    front axle carries F_yf = m a_y l_r/L and M = −(t_0 + t_m)·F_yf at small slip; the brush model's pneumatic
    trail falls with the slip (Pacejka eq. 3.40), so the model's |M| is a little below (within 15 %)."""
    out = steady_cornering(math.radians(30.0))
    m, ay = out.aligning_torque, out.ay
    vp = car.load_vehicle_params()
    lr = vp.body.wheelbase - vp.body.lf
    m_lin = -(vp.tire.trail + vp.tire.mechanical_trail) * vp.body.mass * ay * lr / vp.body.wheelbase
    assert 2.0 < ay < 4.0 and m < 0
    assert 0.85 * abs(m_lin) < abs(m) <= abs(m_lin)
    # from the unloaded equilibrium: the virtual rack creeps through its (smoothed) Coulomb friction to the new one
    _s, o = hold(P, out.steer, m, out.speed, n=12_000)
    expected = LP.efficiency_backward * m / LP.ratio            # −4.6 N·m at a_y ≈ 3 m/s²
    assert o.torque == pytest.approx(expected, rel=1e-9)
    assert ctl.steady_torque(m, LP) == pytest.approx(expected)
    assert o.column_torque == pytest.approx(-expected, rel=1e-9)
    assert not o.saturated and o.injected_damping == 0.0
    # the driver holding the wheel feels the restoring torque: the motor pushes back towards the centre
    assert o.torque < 0 < out.steer


@pytest.mark.parametrize("m", [60.0, -60.0])
def test_steering_against_the_moment_costs_more_than_holding(m: float) -> None:
    """Quasi-static steer-in at ω = 0.5 rad/s against M: |τ| = |M|/(η_f n) + C_r + b ω (friction, damping)
    vs. returning with M: |τ| = η_b |M|/n − C_r − b ω. Hysteresis = the gear losses plus twice the friction."""
    speed = 0.0
    b = LP.rack_damping + ctl.speed_damping(speed, P.controller) + LP.column_damping * 0 + LP.wheel_damping
    w = 0.5
    results = {}
    for sign in (+1, -1):          # +1: the wheel moves against M, −1: with it
        vel = -sign * w * math.copysign(1.0, m)
        s = ctl.initial_state(P, 0.0, m)
        q = 0.0
        o = None
        for _ in range(2000):
            s, o = ctl.step(s, ctl.HapticsInput(q, vel, m, speed), P)
            q += vel * P.controller.dt
        assert o is not None
        results[sign] = abs(o.torque)
    against = abs(m) / (LP.efficiency_forward * LP.ratio) + LP.rack_coulomb + b * w
    withm = LP.efficiency_backward * abs(m) / LP.ratio - LP.rack_coulomb - b * w
    assert results[+1] == pytest.approx(against, rel=2e-3)
    assert results[-1] == pytest.approx(withm, rel=2e-3)


def test_gear_factor_is_continuous_and_bounded() -> None:
    cp = P.controller
    assert ctl.gear_factor(50.0, 0.0, LP, cp) == LP.efficiency_backward
    assert ctl.gear_factor(50.0, 1e-9, LP, cp) == LP.efficiency_backward          # moving with M
    assert ctl.gear_factor(50.0, -1e-9, LP, cp) == pytest.approx(LP.efficiency_backward, abs=1e-6)
    assert ctl.gear_factor(50.0, -10.0, LP, cp) == pytest.approx(1 / LP.efficiency_forward)
    assert ctl.gear_factor(-50.0, 10.0, LP, cp) == pytest.approx(1 / LP.efficiency_forward)
    assert ctl.gear_factor(0.0, 10.0, LP, cp) == LP.efficiency_backward


def test_speed_dependent_damping() -> None:
    cp = P.controller
    assert ctl.speed_damping(0.0, cp) == cp.damping_standstill
    assert ctl.speed_damping(cp.damping_speed / 2, cp) == pytest.approx((cp.damping_standstill
                                                                         + cp.damping_high_speed) / 2)
    assert ctl.speed_damping(100.0, cp) == cp.damping_high_speed


def test_coulomb_friction_is_felt_at_low_speed() -> None:
    """Turning the wheel slowly (0.2 rad/s, no aligning moment, at rest) costs the rack's Coulomb friction."""
    s = ctl.initial_state(P)
    q, w = 0.0, 0.2
    for _ in range(1000):
        s, o = ctl.step(s, ctl.HapticsInput(q, w, 0.0, 0.0), P)
        q += w * 0.001
    b = LP.rack_damping + P.controller.damping_standstill + LP.wheel_damping
    assert -o.torque == pytest.approx(LP.rack_coulomb * math.tanh(w / P.controller.friction_velocity) + b * w,
                                      rel=1e-3)


def test_end_of_lock_pushes_back_and_torque_saturates() -> None:
    cp = P.controller
    _inside, o_in = hold(P, cp.lock_angle - 0.1, 0.0, 0.0, n=200)
    assert abs(o_in.torque) < 1e-6
    # the wheel held 0.1 rad beyond the lock: spring of the stop in series with the torsion bar, k_s k/(k_s + k)
    _, o = hold(P, cp.lock_angle + 0.01, 0.0, 0.0, n=3000)
    k_series = cp.lock_stiffness * LP.column_stiffness / (cp.lock_stiffness + LP.column_stiffness)
    assert o.torque == pytest.approx(-k_series * 0.01, rel=1e-3)
    _, o = hold(P, -cp.lock_angle - 0.5, 0.0, 0.0, n=3000)
    assert o.torque == cp.torque_max and o.saturated              # far beyond: saturated at +8 N·m


def test_torque_rate_limit() -> None:
    """A step of aligning moment of 200 N·m·n: the torque climbs by at most rate·dt per sample."""
    cp = P.controller
    s = ctl.initial_state(P)
    prev = 0.0
    seen_sat = False
    for _ in range(50):
        s, o = ctl.step(s, ctl.HapticsInput(0.0, 0.0, -200.0 * LP.ratio, 0.0), P)
        assert abs(o.torque - prev) <= cp.torque_rate_max * cp.dt + 1e-12
        assert abs(o.torque) <= cp.torque_max
        seen_sat |= o.saturated
        prev = o.torque
    assert seen_sat


def test_run_equals_step_loop_and_halves() -> None:
    rng = np.random.default_rng(7)
    n = 600
    t = np.arange(n) * 0.001
    u = np.column_stack([0.5 * np.sin(2 * np.pi * 0.7 * t), 0.5 * 2 * np.pi * 0.7 * np.cos(2 * np.pi * 0.7 * t),
                         rng.normal(0, 30, n), np.full(n, 15.0)])
    y, sf = ctl.run(u, P)
    s = ctl.initial_state(P)
    rows = []
    for q, w, m, v in u.tolist():
        s, o = ctl.step(s, ctl.HapticsInput(q, w, m, v), P)
        rows.append(o.torque)
    assert np.array_equal(y[:, 0], np.array(rows)) and s == sf
    y1, s1 = ctl.run(u[:250], P)
    y2, s2 = ctl.run(u[250:], P, s1)
    assert np.array_equal(np.vstack([y1, y2]), y) and s2 == sf
    with pytest.raises(ValueError, match="shape"):
        ctl.run(u[:, :3], P)


def test_params_validate_and_toml_errors(tmp_path: object) -> None:
    with pytest.raises(ValueError, match="substeps"):
        ControllerParams(substeps=0)
    with pytest.raises(ValueError, match="torque_max"):
        ControllerParams(torque_max=-1.0)
    from pathlib import Path

    assert isinstance(tmp_path, Path)
    bad = tmp_path / "h.toml"
    bad.write_text("[controller]\ntorque_maxx = 3.0\n")
    with pytest.raises(ConfigError, match="torque_maxx"):
        ctl.load_haptics_params(bad)
    bad.write_text("[linkage]\nratio = 18.0\n[passivity]\nenabled = false\n")
    p = ctl.load_haptics_params(bad)
    assert p.linkage.ratio == 18.0 and not p.passivity.enabled
    assert dataclasses.replace(p, linkage=LP).linkage.ratio == 16.0


@settings(max_examples=80, deadline=None)
@given(th=st.floats(-9.0, 9.0), om=st.floats(-30.0, 30.0), qw=st.floats(-9.0, 9.0), wv=st.floats(-30.0, 30.0),
       aligning=st.floats(-4000.0, 4000.0), speed=st.floats(0.0, 60.0), n=st.integers(1, 8))
def test_the_compiled_rack_is_its_python(th: float, om: float, qw: float, wv: float, aligning: float, speed: float,
                                         n: int) -> None:
    """The virtual rack's compiled loop (services/common/jit.py) gives its Python source's numbers bit for bit,
    the end of lock and both saturations included (|θ| up to 9 rad, aligning moments up to 4 kN·m)."""
    b = LP.rack_damping + ctl.speed_damping(speed, P.controller)
    args = (th, om, qw, wv, b, aligning, P.controller.dt / n, ctl._constants(P), n)
    assert ctl._rack(*args) == python_of(ctl._rack)(*args)
