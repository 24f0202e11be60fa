"""The vehicle step's physical parts on their own (services/vehicle/model.py: gearing, engine_drive, wheel_loads,
tyres, driveline, planar, sprung, head_motion): plain physics sanity, independent of how step composes them."""

from __future__ import annotations

import dataclasses
import math

import pytest

from services.common.physics import G
from services.vehicle import model

P = model.load_vehicle_params()
D = model._derived(P)


def test_wheel_loads_at_rest_are_the_static_loads_and_carry_the_weight() -> None:
    s = model.initial_state(P)
    fz, w_n = model.wheel_loads(s, P, D)
    front, rear = model.static_wheel_loads(P)
    assert fz == pytest.approx((front, front, rear, rear), rel=1e-12)
    assert sum(fz) == pytest.approx(P.body.mass * G, rel=1e-12) == pytest.approx(w_n, rel=1e-12)


def test_braking_moves_load_forward_and_a_left_turn_loads_the_right_wheels() -> None:
    s = model.initial_state(P)
    fz_b, _ = model.wheel_loads(s._replace(ax=-5.0), P, D)
    fz_0, _ = model.wheel_loads(s, P, D)
    assert fz_b[0] > fz_0[0] and fz_b[2] < fz_0[2] and sum(fz_b) == pytest.approx(sum(fz_0))
    fz_l, _ = model.wheel_loads(s._replace(ay=4.0), P, D)        # +y is left: the outer wheels are the right ones
    assert fz_l[1] > fz_l[0] and fz_l[3] > fz_l[2]


def test_free_rolling_tyres_make_no_force_and_the_body_coasts() -> None:
    v = 20.0
    s = model.initial_state(P, speed=v)
    fz, w_n = model.wheel_loads(s, P, D)
    ty = model.tyres(s, P, D, 0.0, 0.0, fz)
    assert max(abs(f) for f in ty.fx) < 1e-6 * P.body.mass and max(abs(f) for f in ty.fy) < 1e-9
    pl = model.planar(s, P, D, 0.001, ty, s.wheel_speeds, w_n)
    # only the aerodynamic drag and rolling resistance decelerate it
    drag = D.k_aero * v * v + P.aero.rolling_resistance * w_n
    assert pl.ax == pytest.approx(-drag / D.m, rel=1e-3) and pl.ay == pytest.approx(0.0, abs=1e-9)
    assert pl.vx == pytest.approx(v + 0.001 * pl.ax)


def test_the_head_feels_gravity_at_rest_and_the_braking_in_a_steady_stop() -> None:
    s = model.initial_state(P)
    sp = model.sprung(s, P, D, 0.001, 0.0, 0.0)
    pl = model.Planar(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    f, w = model.head_motion(P, D, pl, sp)
    assert f == pytest.approx((0.0, 0.0, G), abs=1e-12) and w == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    f, _ = model.head_motion(P, D, pl._replace(ax=-3.0), sp)      # braking: the specific force points back
    assert f[0] == pytest.approx(-3.0, rel=1e-9)


def test_a_level_road_and_a_grade_give_the_weights_component() -> None:
    p = dataclasses.replace(P, road=dataclasses.replace(P.road, grade=0.05))
    d = model._derived(p)
    s = model.initial_state(p)
    _, w_n = model.wheel_loads(s, p, d)
    assert w_n == pytest.approx(p.body.mass * G * math.cos(0.05), rel=1e-12)


def test_the_automatic_upshifts_above_the_schedule_and_the_clutch_opens_in_neutral() -> None:
    s = model.initial_state(P, speed=15.0, automatic=True)
    g1 = model.gearing(s._replace(auto_gear=1, shift_timer=0.0), P, D, 1.0, 0.0, 1, 0.001, True)
    assert g1.gear == 2 and g1.shift_timer == P.gearbox.min_shift_interval      # 15 m/s in first: over-revved
    g0 = model.gearing(s, P, D, 0.0, 0.0, 0, 0.001, True)
    assert g0.gear == 0 and g0.capacity == 0.0 and g0.ratio == 0.0
