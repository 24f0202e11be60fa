"""The compiled vehicle step (services/vehicle/model.py on services/common/jit.py) gives the numbers of its own
Python source bit for bit: each part and the whole step over random states, controls and parameters; the
kernels' own CPython arithmetic (hypot, remainder) is CPython's; a batch of n steps is n steps, also when stopped
and continued."""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Any

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from services.common.jit import python_of
from services.vehicle import model as M

P = M.load_vehicle_params()
VARIANTS: dict[str, M.VehicleParams] = {
    "default": P,
    "ice, no ABS, E = 0.6": dataclasses.replace(P, road=dataclasses.replace(P.road, mu=0.2),
                                                brakes=dataclasses.replace(P.brakes, abs=False),
                                                tire=dataclasses.replace(P.tire, curvature=0.6)),
    "grade, no auto restart": dataclasses.replace(P, road=dataclasses.replace(P.road, grade=0.08),
                                                  engine=dataclasses.replace(P.engine, auto_restart=False)),
}
DT = 0.001


def bits(v: Any) -> bytes:
    """The IEEE bytes of a number or a sequence of them (so −0.0 ≠ 0.0 and NaN = NaN of the same payload)."""
    return np.asarray(v, dtype=np.float64).tobytes()


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def states(draw: st.DrawFn) -> tuple[M.CarState, M.VehicleParams]:
    """A car anywhere in its envelope: rolling or stopped, wheels slipping or not, engine near the gearbox' speed
    (so the clutch may lock) or anywhere, stalled or running."""
    p = VARIANTS[draw(st.sampled_from(sorted(VARIANTS)))]
    d = M._derived(p)
    v = draw(st.one_of(st.just(0.0), fl(-8.0, 45.0)))
    w0 = v / p.tire.radius
    wheel = st.one_of(st.just(w0), st.just(0.0), fl(-0.3, 0.3).map(lambda s: w0 * (1 + s) + s))
    wheels = (draw(wheel), draw(wheel), draw(wheel), draw(wheel))
    gear = draw(st.integers(-1, d.n_gears))
    near = abs(d.ratios[gear + 1] * 0.5 * (wheels[0] + wheels[1])) * (1 + draw(fl(-0.02, 0.02)))
    engine = draw(st.one_of(st.just(near), fl(0.0, 700.0)))
    s = M.CarState(
        t=draw(fl(0.0, 100.0)), x=draw(fl(-1e3, 1e3)), y=draw(fl(-1e3, 1e3)), z_road=draw(fl(-10.0, 10.0)),
        yaw=draw(fl(-20.0, 20.0)), vx=v, vy=draw(fl(-2.0, 2.0)), yaw_rate=draw(fl(-1.0, 1.0)),
        roll=draw(fl(-0.05, 0.05)), roll_rate=draw(fl(-0.5, 0.5)), pitch=draw(fl(-0.05, 0.05)),
        pitch_rate=draw(fl(-0.5, 0.5)), wheel_speeds=wheels, engine_speed=engine, stalled=draw(st.booleans()),
        clutch_locked=draw(st.booleans()), clutch_torque=draw(fl(-250.0, 250.0)), gear=gear,
        auto_gear=draw(st.integers(1, d.n_gears)), shift_timer=draw(st.one_of(st.just(0.0), fl(0.0, 0.5))),
        governor=draw(fl(0.0, 0.15)), ax=draw(fl(-10.0, 10.0)), ay=draw(fl(-10.0, 10.0)),
    )
    return s, p


controls = st.builds(M.Controls, throttle=fl(-0.1, 1.1), brake=st.one_of(st.just(0.0), fl(-0.1, 1.1)),
                     clutch=st.one_of(st.just(0.0), st.just(1.0), fl(-0.1, 1.1)), gear=st.integers(-2, 7),
                     steer=fl(-12.0, 12.0), start=st.booleans())


@settings(max_examples=150, deadline=None)
@given(sp=states(), u=controls, automatic=st.booleans())
def test_each_part_of_the_step_is_its_python(sp: tuple[M.CarState, M.VehicleParams], u: M.Controls,
                                             automatic: bool) -> None:
    s, p = sp
    k = M._derived(p).k
    x = M._state_vector(s)
    thr, brk, clu = (min(max(c, 0.0), 1.0) for c in (u.throttle, u.brake, u.clutch))
    sel = float(max(-1, min(u.gear, len(p.gearbox.ratios))))
    delta = min(max(u.steer / p.steering.ratio, -0.6), 0.6)

    def check(kernel: Any, *args: Any) -> Any:
        r = kernel(*args)
        assert bits(r) == bits(python_of(kernel)(*args)), kernel.__name__
        return r

    g = check(M._gearing, x, k, thr, clu, sel, DT, automatic)
    e = check(M._engine_drive, x, k, thr, clu, g[0], u.start, DT, automatic)
    fz = check(M._wheel_loads, x, k)
    ty, ty_py = np.zeros(M.N_TYRE), np.zeros(M.N_TYRE)
    M._tyres(x, k, delta, brk, fz[:4], ty)
    python_of(M._tyres)(x, k, delta, brk, fz[:4], ty_py)
    assert bits(ty) == bits(ty_py)
    dl = check(M._driveline, x, k, DT, g[4], g[3], e[0], e[2], ty)
    pl = check(M._planar, x, k, DT, ty, dl[1:5], fz[4])
    sp_ = check(M._sprung, x, k, DT, pl[0], pl[1])
    check(M._head_motion, k, pl[0], pl[1], pl[2], pl[5], *sp_)
    # the whole step: state in place, outputs
    a, b = x.copy(), x.copy()
    out_a, out_b = np.zeros(M.N_OUT), np.zeros(M.N_OUT)
    M._step(a, k, *u[:3], float(u.gear), u.steer, u.start, DT, automatic, np.zeros(M.N_TYRE), out_a)
    python_of(M._step)(b, k, *u[:3], float(u.gear), u.steer, u.start, DT, automatic, np.zeros(M.N_TYRE), out_b)
    assert bits(a) == bits(b) and bits(out_a) == bits(out_b)


@settings(max_examples=200, deadline=None)
@given(fz=st.one_of(st.just(0.0), fl(-100.0, 9000.0)), vl=st.one_of(st.just(0.0), fl(-50.0, 50.0)),
       vt=st.one_of(st.just(0.0), fl(-10.0, 10.0)), slip=st.one_of(st.just(0.0), st.just(1e-13), fl(-2.0, 2.0)),
       mu=fl(0.05, 1.2), variant=st.sampled_from(sorted(VARIANTS)))
@example(fz=5e-324, vl=0.0, vt=0.0, slip=0.0, mu=0.25, variant="default")   # μ·F_z underflows to 0 (found by CI)
def test_one_tyre_is_its_python(fz: float, vl: float, vt: float, slip: float, mu: float, variant: str) -> None:
    """All branches: no load (a subnormal one included), the linear limit λ < 1e-9, adhesion, sliding past λ = 3."""
    t = VARIANTS[variant].tire
    k = M._derived(VARIANTS[variant]).k
    omega = vl / t.radius * (1 + slip) + slip
    f = M._tire(k, mu, fz, vl, vt, omega)
    assert bits(f) == bits(python_of(M._tire)(k, mu, fz, vl, vt, omega))
    assert bits(M.tire_forces(t, mu, fz, vl, vt, omega)) == bits(f)


def test_twenty_thousand_tyres_are_their_python() -> None:
    """A sweep that would catch the ~1-in-1000 cases where x·x (LLVM's pow(x, 2.0)) is not CPython's x ** 2."""
    rng = np.random.default_rng(11)
    k = M._derived(P).k
    for fz, vl, vt, slip in zip(rng.uniform(0.0, 8000.0, 20000).tolist(), rng.uniform(-40.0, 40.0, 20000).tolist(),
                                rng.normal(0.0, 1.0, 20000).tolist(), rng.normal(0.0, 0.2, 20000).tolist(),
                                strict=True):
        omega = vl / P.tire.radius * (1 + slip)
        assert bits(M._tire(k, 1.0, fz, vl, vt, omega)) == bits(python_of(M._tire)(k, 1.0, fz, vl, vt, omega))


def same_float(a: float, b: float) -> bool:
    return bits(a) == bits(b) or (math.isnan(a) and math.isnan(b))


@settings(max_examples=5000, deadline=None)
@given(a=st.floats(), b=st.floats())
def test_hypot_is_cpythons(a: float, b: float) -> None:
    """Every float, subnormals, zeros of both signs, infinities and NaN included."""
    assert same_float(M._hypot(a, b), math.hypot(a, b))
    assert same_float(python_of(M._hypot)(a, b), math.hypot(a, b))


@settings(max_examples=2000, deadline=None)
@given(a=st.floats(allow_nan=False, allow_infinity=False),
       b=st.one_of(st.just(2.0 * math.pi), st.floats(allow_nan=False, allow_infinity=False).filter(bool)))
def test_remainder_is_cpythons(a: float, b: float) -> None:
    assert same_float(M._remainder(a, b), math.remainder(a, b))
    assert same_float(python_of(M._remainder)(a, b), math.remainder(a, b))


@settings(max_examples=300, deadline=None)
@given(throttle=st.one_of(st.floats(-0.5, 1.5), st.sampled_from(P.engine.throttle_points)),
       rpm=st.one_of(st.floats(-100.0, 8000.0), st.sampled_from(P.engine.rpm_points)),
       pedal=st.one_of(st.floats(-0.5, 1.5), st.sampled_from(P.clutch.pedal_points)))
def test_the_tables_are_their_python(throttle: float, rpm: float, pedal: float) -> None:
    """The engine map and the clutch curve, on and between their points and beyond the edges."""
    k = M._derived(P).k
    assert bits(M._engine_torque(k, M.K_ENGINE_MAP, throttle, rpm)) == bits(
        python_of(M._engine_torque)(k, M.K_ENGINE_MAP, throttle, rpm))
    assert M.engine_torque(P.engine, throttle, rpm) == M._engine_torque(k, M.K_ENGINE_MAP, throttle, rpm)
    at = int(k[M.K_CLUTCH_AT])
    assert bits(M._clutch_capacity(k, at, pedal)) == bits(python_of(M._clutch_capacity)(k, at, pedal))
    assert M.clutch_capacity(P.clutch, pedal) == M._clutch_capacity(k, at, pedal)
    rp = M.K_ENGINE_MAP + 2 + len(P.engine.throttle_points)
    n = len(P.engine.rpm_points)
    assert M._bisect_right(k, rp, n, rpm) == bisect.bisect_right(P.engine.rpm_points, rpm)


@settings(max_examples=300, deadline=None)
@given(st.lists(fl(-2000.0, 2000.0), min_size=8, max_size=8), st.lists(fl(0.01, 1000.0), min_size=3, max_size=3),
       fl(1.0, 500.0), fl(-300.0, 300.0), fl(0.1, 8.0))
def test_the_clutch_solver_is_its_python(q: list[float], m: list[float], cap: float, t0: float, ratio: float
                                         ) -> None:
    qe, fe, q0, c0, q1, c1 = q[0], abs(q[1]), q[2], abs(q[3]), q[4], abs(q[5])
    me, m0, m1 = m
    a, hr = 0.46 * ratio, 0.5 * ratio
    args = (t0, -cap, cap, qe, me, fe, q0, m0, c0, q1, m1, c1, a, hr)
    assert bits(M._lock_torque(*args)) == bits(python_of(M._lock_torque)(*args))
    for tc in (-cap, t0, cap):
        sargs = (tc, qe, me, fe, q0, m0, c0, q1, m1, c1, a, hr)
        assert bits(M._slip(*sargs)) == bits(python_of(M._slip)(*sargs))
        assert bits(M._stick(q[6] + tc, me, c0)) == bits(python_of(M._stick)(q[6] + tc, me, c0))


def flat(s: M.CarState, o: M.Outputs) -> bytes:
    return bits(M._state_vector(s)) + bits(M.outputs_row(o))


@settings(max_examples=60, deadline=None)
@given(sp=states(), u=controls, automatic=st.booleans(), n1=st.integers(1, 6), n2=st.integers(1, 6))
def test_a_batch_is_its_steps_and_may_stop_and_continue(sp: tuple[M.CarState, M.VehicleParams], u: M.Controls,
                                                        automatic: bool, n1: int, n2: int) -> None:
    s0, p = sp
    whole = M.advance(s0, u, p, DT, n1 + n2, automatic=automatic)
    half, _ = M.advance(s0, u, p, DT, n1, automatic=automatic)
    halves = M.advance(half, u, p, DT, n2, automatic=automatic)
    s, o = s0, None
    for _ in range(n1 + n2):
        s, o = M.step(s, u, p, DT, automatic=automatic)
    assert o is not None
    assert flat(*whole) == flat(*halves) == flat(s, o)
    assert whole == halves == (s, o)  # and the same Python values (bools, ints, the clutch's name)
    # the batch kernel and the run kernel against their Python
    k = M._derived(p).k
    a, b = M._state_vector(s0), M._state_vector(s0)
    out_a, out_b = np.zeros(M.N_OUT), np.zeros(M.N_OUT)
    args = (*u[:3], float(u.gear), u.steer, u.start, DT, automatic, n1)
    M._steps(a, k, *args, out_a)
    python_of(M._steps)(b, k, *args, out_b)
    assert bits(a) == bits(b) and bits(out_a) == bits(out_b)
    inputs: NDArray[np.float64] = np.array([[*u[:3], float(u.gear), u.steer, float(u.start)],
                                            [u.brake, u.throttle, 0.0, 1.0, -u.steer, 0.0]] * n2)
    a, b = M._state_vector(s0), M._state_vector(s0)
    out_a, out_b = np.zeros((len(inputs), M.N_OUT)), np.zeros((len(inputs), M.N_OUT))
    M._run(a, k, inputs, DT, automatic, out_a)
    python_of(M._run)(b, k, inputs, DT, automatic, out_b)
    assert bits(a) == bits(b) and bits(out_a) == bits(out_b)


def test_a_batch_needs_a_step() -> None:
    s = M.initial_state(P)
    u = M.Controls(0.0, 0.0, 0.0, 0, 0.0)
    try:
        M.advance(s, u, P, DT, 0)
    except ValueError as e:
        assert "n must be >= 1" in str(e)
    else:
        raise AssertionError("advance(n=0) must refuse")
