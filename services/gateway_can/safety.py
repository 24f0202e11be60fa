"""The gateway's safety envelope: the last line of defence between cueing and a drive that carries a person.

Pure, per axis, one :func:`step` per gateway cycle (1 kHz). Whatever the setpoints (NaN, ±inf, jumps of
metres, missing cycles) and commands, the commanded CSP position ``x_k`` satisfies, at every cycle:

* ``soft_min ≤ x_k ≤ soft_max``;
* ``|v| ≤ velocity``, ``|a| ≤ acceleration``, ``|jerk| ≤ jerk`` — where v, a and jerk are the *backward
  differences* of the commanded positions (``v_k = (x_k − x_{k−1})/dt`` …): the envelope's state is exactly
  these differences (``a' = a + j·dt, v' = v + a'·dt, x' = x + v'·dt``), so what the drive receives is what is
  bounded, not an internal model of it;
* the stopping-distance bound of DESIGN.md toward the limit in the direction of motion,
  ``v² ≤ 2·a_brake·(x_max − x)`` (mirrored toward ``x_min``), ``a_brake = brake_fraction·acceleration``.

Why the bound alone is not enough with a jerk limit, and what is enforced instead
---------------------------------------------------------------------------------
With |jerk| ≤ J the deceleration cannot be applied at once: a state on the curve ``v² = 2·a_b·d`` that is
still accelerating toward the end (``a > −a_b``) leaves it in the next instant. Let ``g = v² − 2·a_b·d``
(``d`` = distance to the upper limit, ``v > 0`` toward it); ``dg/dt = 2·v·(a + a_b)``. The envelope plans
a jerk-limited stop (the plan P): jerk ∓J until ``a = −a_b`` (or the triangular peak
``a_p = −√(a²/2 + J·v)`` if that is smaller), cruise at ``−a_b``, jerk +J so that a and v reach 0 together
(the ramp-out starts at ``v = a_p²/(2J)``). Along P, g grows in the first and last phase (``a > −a_b``) and is
constant in the cruise, so its maximum is its final value ``−2·a_b·d_end``: **if the plan stops before the
limit (d_end ≥ 0), the DESIGN bound holds at every instant of it**. (When already braking harder than a_b,
g first falls, so the bound is checked at the start as well.) The ramp-out alone raises g by
``∫2v(a + a_b)dt = a_b⁴/(12·J²)`` — this is the braking margin a plain ``v² ≤ 2·a_b·d`` rule would have to
reserve at the end of the stop (2.5 mm for the rail), and the ramp-in from ``a = +A`` costs far more
(``(A + a_b)/J`` = 0.2 s at up to 2 m/s), which is why the plan's distance, not a fixed margin, is used.
The plan is *consistent* (following it, the plan from any later state is its remainder), so the set

    S = { |a| ≤ A,  v + max(a, 0)²/(2J) ≤ V,  x + D_P(v, a) ≤ x_max − δ,  v ≤ 0 or v² ≤ 2·a_b·(x_max − δ − x) }

(and its mirror image toward ``x_min``; ``D_P`` = forward excursion of P) is invariant: from a state in S,
jerk −J (the plan's first action, or braking harder than it) keeps the next state in S. Each cycle the
envelope takes the jerk its mode asks for and clips it to the interval of jerks whose next state lies in S
(both sides are monotone in the jerk; found by bisection, only when a side is active). ``δ = V·dt + A·dt²``
absorbs the difference between the continuous plan and the discrete backward-difference integration.
The velocity term ``max(a,0)²/(2J)`` is the velocity still gained while a jerk-limited acceleration ramps to 0.
The margin ``A − a_b`` (brake_fraction 0.9, as the cueing's envelope) leaves room for tracking
decelerations beyond the plan's.

Modes
-----
* ``track``: follow the setpoint. A setpoint whose backward differences are within the limits and whose
  state lies in S is passed *exactly* (good cueing is not degraded) — once the command is on the previous
  setpoint with its velocity and acceleration (to 1e-9 m, 1e-6 m/s, 1e-3 m/s²); otherwise a jerk-limited cascade
  (position → velocity → acceleration, with the setpoint's own differences as feed-forward, and a
  velocity profile that can stop within ``a_b/2`` and J) moves toward it, and the cycle counts as clamped.
* ``neutral`` (watchdog: the last valid setpoint is older than ``watchdog_s``, or a non-finite setpoint;
  or on command): first stop, with the least constant deceleration that still stops before the soft
  limit (``v²/(2·d)``, never below ``neutral_acceleration`` nor above ``acceleration``); then return to
  ``neutral`` with |a| ≤ ``neutral_acceleration`` and |v| ≤ ``neutral_velocity``; then ``hold``.
* ``hold``: stop (as above) and stay where the stop ended (at ``neutral`` after a return).
* ``quick_stop``: decelerate at ``quick_stop_deceleration`` (jerk-limited) to standstill, and stay.

A valid setpoint after neutral/hold/quick stop does not resume: only ``command='track'`` does (the gateway
decides), after which the cascade rejoins the setpoint within the limits. Setpoints are expected once per
cycle (the gateway interpolates a slower stream); ``None`` means none this cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from services.common.physics import G
from services.platform.limits import (  # the limits are the cabin's (services/platform/limits.py)
    LIMITS_FILE,
    RAIL_LIMITS,
    SEAT_LIMITS,
    AxisLimits,
    TorqueLimits,
    load_limits,
)

MODES = ("track", "neutral", "hold", "quick_stop")
COMMANDS = (None, "track", "neutral", "hold", "quick_stop")
GATEWAY_FILE = LIMITS_FILE

__all__ = ["COMMANDS", "GATEWAY_FILE", "MODES", "RAIL_LIMITS", "SEAT_LIMITS", "AxisLimits", "EnvelopeState",
           "G", "TorqueLimits", "TorqueState", "initial_state", "load_limits", "run", "step", "torque_step"]

_BISECT = 22
"""Bisection steps for the admissible jerk (resolution 2J/2²² ≈ 3e-5 m/s³ for the rail)."""


class EnvelopeState(NamedTuple):
    """State of one axis's envelope; position/velocity/acceleration are the commanded position and its
    backward differences."""

    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0
    mode: str = "hold"
    age: float = math.inf
    """[s] since the last valid setpoint (inf: none yet)."""
    clamped: int = 0
    """Track cycles in which the command differed from the setpoint."""
    nonfinite: int = 0
    """Non-finite setpoints received."""
    watchdog_trips: int = 0
    """Track → neutral by the watchdog (stale or non-finite setpoint)."""
    setpoint: float = math.nan
    """Last valid setpoint (NaN: none yet)."""
    setpoint_velocity: float = 0.0
    """Backward differences of the valid setpoints (feed-forward, clipped to the limits)."""
    setpoint_acceleration: float = 0.0
    stopped: bool = False
    """neutral/hold/quick_stop: the stop phase is over (neutral: returning; others: holding)."""
    target: float = math.nan
    """neutral/hold/quick_stop: where the axis goes or stays once stopped."""


def initial_state(position: float = 0.0, velocity: float = 0.0, mode: str = "hold") -> EnvelopeState:
    """At ``position`` (within the soft limits) moving at ``velocity``, in ``mode`` (default hold: resume by
    ``command='track'``)."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    if not (math.isfinite(position) and math.isfinite(velocity)):
        raise ValueError("initial position and velocity must be finite")
    return EnvelopeState(position=float(position), velocity=float(velocity), mode=mode)


# --- the safe set ------------------------------------------------------------------------------------


def _excursion(v: float, a: float, jm: float, ab: float) -> float:
    """Forward excursion (≥ 0) of the jerk-limited stop plan P from velocity v, acceleration a (+ toward the
    limit), jerk limit jm, plan deceleration ab. See the module docstring."""
    if a <= 0.0:
        if v <= 0.0:
            return 0.0
        if v <= a * a / (2 * jm):  # braking already: ramping a up to 0 at +J stops it (then it reverses)
            t = (-a - math.sqrt(max(a * a - 2 * jm * v, 0.0))) / jm
            return max(v * t + a * t * t / 2 + jm * t ** 3 / 6, 0.0)
    elif v + a * a / (2 * jm) <= 0.0:  # moving away; ramping a down to 0 never brings it forward
        return 0.0
    x = 0.0
    if a < -ab:  # braking harder than the plan: ramp up (+J) to −ab
        t1 = (-ab - a) / jm
        x = v * t1 + a * t1 * t1 / 2 + jm * t1 ** 3 / 6
        v = v + a * t1 + jm * t1 * t1 / 2
        ap = -ab
    else:
        ap = max(-math.sqrt(a * a / 2 + jm * v), -ab)
        t1 = (a - ap) / jm
        x = v * t1 + a * t1 * t1 / 2 - jm * t1 ** 3 / 6
        v = v + a * t1 - jm * t1 * t1 / 2
    vr = ap * ap / (2 * jm)  # ramp-out starts here
    if v > vr:  # cruise at −ab
        t2 = (v - vr) / ab
        x += v * t2 - ab * t2 * t2 / 2
        v = vr
    t3 = -ap / jm
    x += v * t3 + ap * t3 * t3 / 2 + jm * t3 ** 3 / 6
    return max(x, 0.0)


def _ok_upper(x: float, v: float, a: float, lim: AxisLimits, hi: float) -> bool:
    """Next state within the upper side of S (limit ``hi`` = soft_max − δ)."""
    jm, ab = lim.jerk, lim.a_brake
    if a > lim.acceleration * (1 + 1e-12):
        return False
    if v + (a * a / (2 * jm) if a > 0 else 0.0) > lim.velocity * (1 + 1e-12):
        return False
    if v > 0 and v * v > 2 * ab * (hi - x) + 1e-15:
        return False
    return x + _excursion(v, a, jm, ab) <= hi + 1e-15


def _ok_lower(x: float, v: float, a: float, lim: AxisLimits, lo: float) -> bool:
    return _ok_upper(-x, -v, -a, lim, -lo)


def _next(x: float, v: float, a: float, j: float, dt: float) -> tuple[float, float, float]:
    a_n = a + j * dt
    v_n = v + a_n * dt
    return x + v_n * dt, v_n, a_n


def _margin(lim: AxisLimits, dt: float) -> float:
    return lim.velocity * dt + lim.acceleration * dt * dt


def _limit_jerk(ok: Callable[[float], bool], good: float, bad: float) -> float:
    """The jerk nearest ``bad`` on the ``good`` side for which ``ok`` holds (``good`` if even it fails:
    the hardest braking allowed); ``ok`` is monotone (true toward ``good``)."""
    if ok(good):
        for _ in range(_BISECT):
            mid = 0.5 * (good + bad)
            if ok(mid):
                good = mid
            else:
                bad = mid
    return good


def _admissible_jerk(x: float, v: float, a: float, j_des: float, dt: float, lim: AxisLimits) -> float:
    """``j_des`` clipped to the jerks whose next state lies in S (bisection on each monotone side)."""
    jm = lim.jerk
    d = _margin(lim, dt)
    hi, lo = lim.soft_max - d, lim.soft_min + d

    def up(j: float) -> bool:
        return _ok_upper(*_next(x, v, a, j, dt), lim, hi)

    def down(j: float) -> bool:
        return _ok_lower(*_next(x, v, a, j, dt), lim, lo)

    j = min(max(j_des, -jm), jm)
    if not up(j):  # largest admissible jerk below j
        j = _limit_jerk(up, -jm, j)
        if v >= 0 or down(j):
            return j
        # both sides bind (cannot happen from S): moving down, the lower side's answer wins
    if not down(j):
        j = _limit_jerk(down, jm, j)
    return j


# --- mode controllers (desired jerk) ---------------------------------------------------------------

K_POS = 5.0  # [1/s] tracking position loop
K_VEL = 20.0  # [1/s] velocity loop (4 × position: real poles)
K_ACC = 80.0  # [1/s] acceleration loop (4 × velocity; K_ACC·dt < 1 at 1 kHz)
K_POS_NEUTRAL = 1.0  # [1/s] return to neutral / hold
SNAP_X = 1e-9  # [SI] the setpoint is passed exactly only when the command is already on the previous one,
SNAP_V = 1e-6  # [SI/s] with its velocity and acceleration (otherwise the cascade converges first: snapping
SNAP_A = 1e-3  # [SI/s²] from off the reference would leave a velocity/acceleration kick behind)
STOP_V = 1e-4  # [SI/s] below this (and |a| below half the neutral acceleration) an axis counts as stopped


def _stop_profile(e: float, a_c: float, jm: float) -> float:
    """Speed from which a jerk-limited stop at deceleration a_c covers |e|: v²/(2a_c) + v·a_c/(2J) = |e|."""
    r = a_c * a_c / (2 * jm)
    return -r + math.sqrt(r * r + 2 * a_c * abs(e))


def _cascade(x: float, v: float, a: float, r: float, rv: float, ra: float, k_p: float, v_max: float,
             a_max: float, a_c: float, lim: AxisLimits) -> float:
    """Desired jerk toward r (feed-forward rv, ra): position → velocity → acceleration, saturating."""
    e = r - x
    v_fb = math.copysign(min(k_p * abs(e), _stop_profile(e, a_c, lim.jerk)), e)
    v_des = min(max(rv + v_fb, -v_max), v_max)
    a_des = min(max(ra + K_VEL * (v_des - v), -a_max), a_max)
    return K_ACC * (a_des - a)


def _stop_jerk(x: float, v: float, a: float, a_stop: float, lim: AxisLimits) -> float:
    """Desired jerk for a stop at deceleration a_stop (velocity loop, jerk-feasible ramp-out)."""
    # the ramp-out of a jerk-limited stop ends on v = a²/(2J): a_des = −√(J·|v|) (half the jerk, for the lag)
    a_des = -math.copysign(min(a_stop, math.sqrt(lim.jerk * abs(v)), K_VEL * abs(v)), v)
    return K_ACC * (a_des - a)


def _least_deceleration(x: float, v: float, lim: AxisLimits, dt: float) -> float:
    """Least constant deceleration that stops before the soft limit ahead, within [neutral_acc, acc]."""
    if v == 0.0:
        return lim.neutral_acceleration
    d = (lim.soft_max - x if v > 0 else x - lim.soft_min) - _margin(lim, dt)
    d -= abs(v) * 2 * lim.acceleration / lim.jerk  # the jerk-limited ramps in and out
    if d <= 0:
        return lim.acceleration
    return min(max(v * v / (2 * d), lim.neutral_acceleration), lim.acceleration)


def step(s: EnvelopeState, setpoint: float | None, dt: float, lim: AxisLimits,
         command: str | None = None) -> tuple[EnvelopeState, float]:
    """One cycle: returns the new state and the commanded CSP position (= ``state.position``).

    ``setpoint`` None = none this cycle (ages the watchdog); non-finite = counted and, in track, trips the
    watchdog. ``command``: None (keep the mode), 'track' (resume), 'neutral', 'hold', 'quick_stop'.
    """
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r}")
    x, v, a = s.position, s.velocity, s.acceleration
    mode, stopped, target = s.mode, s.stopped, s.target
    age = s.age + dt
    nonfinite, trips, clamped = s.nonfinite, s.watchdog_trips, s.clamped
    r, rv, ra = s.setpoint, s.setpoint_velocity, s.setpoint_acceleration
    on_ref = (abs(x - r) <= SNAP_X * max(1.0, abs(r)) and abs(v - rv) <= SNAP_V and abs(a - ra) <= SNAP_A)
    bad = False
    fresh = False
    if setpoint is not None:
        sp = float(setpoint)
        if math.isfinite(sp):
            if math.isfinite(r):
                h = max(min(s.age + dt, 1.0), dt)  # time since the previous valid setpoint
                rv_n = min(max((sp - r) / h, -lim.velocity), lim.velocity)
                ra = min(max((rv_n - rv) / h, -lim.acceleration), lim.acceleration)
                rv = rv_n
            r, age, fresh = sp, 0.0, True
        else:
            nonfinite += 1
            bad = True
    if not fresh and age > dt * 1.5:  # no setpoint this cycle: no feed-forward either
        rv = ra = 0.0
    if command is not None and command != mode:
        mode, stopped, target = command, False, math.nan
    if mode == "track" and (bad or age > lim.watchdog_s + 1e-12 or not math.isfinite(r)):
        mode, stopped, target = "neutral", False, math.nan
        trips += 1

    if mode == "track":
        v_s = (r - x) / dt
        a_s = (v_s - v) / dt
        j_s = (a_s - a) / dt
        d = _margin(lim, dt)
        if (fresh and on_ref and abs(j_s) <= lim.jerk * (1 + 1e-9) and _ok_upper(r, v_s, a_s, lim, lim.soft_max - d)
                and _ok_lower(r, v_s, a_s, lim, lim.soft_min + d)):
            return s._replace(position=r, velocity=v_s, acceleration=a_s, mode=mode, age=age, nonfinite=nonfinite,
                              watchdog_trips=trips, setpoint=r, setpoint_velocity=rv, setpoint_acceleration=ra,
                              stopped=False, target=math.nan), r
        clamped += 1
        j_des = _cascade(x, v, a, r, rv, ra, K_POS, lim.velocity, lim.acceleration, 0.5 * lim.a_brake, lim)
    else:
        if not stopped and abs(v) < STOP_V and abs(a) < 0.5 * lim.neutral_acceleration:
            stopped = True
            target = lim.neutral if mode == "neutral" else x
        if not stopped:
            a_stop = (min(max(lim.quick_stop_deceleration, _least_deceleration(x, v, lim, dt)), lim.acceleration)
                      if mode == "quick_stop" else _least_deceleration(x, v, lim, dt))
            j_des = _stop_jerk(x, v, a, a_stop, lim)
        else:
            a_n = lim.neutral_acceleration
            j_des = _cascade(x, v, a, target, 0.0, 0.0, K_POS_NEUTRAL, lim.neutral_velocity, a_n, 0.5 * a_n, lim)
            if mode == "neutral" and abs(target - x) < 1e-6 and abs(v) < 1e-6:
                mode = "hold"
    j = _admissible_jerk(x, v, a, j_des, dt, lim)
    x, v, a = _next(x, v, a, j, dt)
    return EnvelopeState(x, v, a, mode, age, clamped, nonfinite, trips, r, rv, ra, stopped, target), x


def run(setpoints: Sequence[float | None] | npt.ArrayLike, dt: float, lim: AxisLimits,
        s: EnvelopeState | None = None, commands: Sequence[str | None] | None = None
        ) -> tuple[npt.NDArray[np.float64], EnvelopeState]:
    """:func:`step` over a sequence of setpoints (None = none that cycle), optionally with per-cycle commands;
    returns the commanded positions and the final state (so two halves chain to the whole)."""
    state = s if s is not None else initial_state()
    sps: list[Any] = list(setpoints)  # type: ignore[arg-type]
    out = np.empty(len(sps))
    for k, sp in enumerate(sps):
        state, out[k] = step(state, None if sp is None else float(sp), dt, lim,
                             commands[k] if commands is not None else None)
    return out, state


# --- the wheel (CST) -------------------------------------------------------------------------------


class TorqueState(NamedTuple):
    torque: float = 0.0
    """[N·m] commanded torque (rate-limited)."""
    target: float = 0.0
    """[N·m] last valid torque demand, clamped (0 when stale)."""
    age: float = math.inf
    clamped: int = 0
    nonfinite: int = 0
    watchdog_trips: int = 0


def torque_step(s: TorqueState, torque: float | None, dt: float, lim: TorqueLimits) -> tuple[TorqueState, float]:
    """One cycle of the wheel's torque command: clamp to ±max_torque, slew-limit; a demand older than
    watchdog_s or non-finite ramps the command to 0 at max_rate."""
    target, age, clamped, nonfinite, trips = s.target, s.age + dt, s.clamped, s.nonfinite, s.watchdog_trips
    fresh = False
    if torque is not None:
        t = float(torque)
        if math.isfinite(t):
            target = min(max(t, -lim.max_torque), lim.max_torque)
            clamped += target != t
            age, fresh = 0.0, True
        else:
            nonfinite += 1
            age = math.inf
    if not fresh and age > lim.watchdog_s + 1e-12:
        if s.age <= lim.watchdog_s + 1e-12:
            trips += 1
        target = 0.0
    step_max = lim.max_rate * dt
    out = s.torque + min(max(target - s.torque, -step_max), step_max)
    return TorqueState(out, target, age, clamped, nonfinite, trips), out
