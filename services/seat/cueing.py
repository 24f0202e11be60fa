"""Seat cueing (paper §III.D): the bust's angular acceleration of eq. (39) restituted by tilting the seat.

Input: the vehicle's longitudinal specific force at the driver's head ``ax`` [m/s²] (as for the rail) and,
for the combined cue only, the platform's commanded acceleration ``a_platform`` [m/s²]. Output: the seat (or
seat-back) tilt setpoint — angle, rate, angular acceleration, backwards positive (messages.SeatSetpoint) — and
the bust figures of Fig. 16.

Stages:

1. **Target** — the bust's angular acceleration in the car, eq. (39) at θ = 0 (a car seat does not rotate):
   θ̈_v = c·ax with c = m ρ cos φ / (J + m ρ²) (bust.gain; 0.935 rad/s² per m/s² for the whole seat with the
   appendix's values, 1.80 for the seat back alone, config/seat.toml [back]). A forward acceleration rocks the
   bust backwards (θ̈_v > 0 in the backwards-positive convention): the opposite direction (§III.D).
2. **Classical washout, reused** — "with the use of a classical motion cueing algorithm, we can restitute this
   acceleration by tilting the cabin's seat": services.cueing.classical (tilt coordination off) runs on ax in
   *equivalent* units, x_eq = θ/c, with its limits divided by c (|θ| ≤ θ_max ⇔ |x_eq| ≤ θ_max/c, the same for
   rate and acceleration; the envelope's stopping bound v² ≤ 2a(x_max − |x|) is homogeneous, so it scales
   too). The seat then follows θ = c·x_eq, θ̇ = c·v_eq, θ̈ = c·a_eq = K·HP(s)·θ̈_v — exactly the washout of
   the target, with the classical core's guarantees (the envelope holds every limit for any input) and its
   step == run == run over halves. Nothing of the core is copied; only its parameters are chosen here:

   * ωb = return_rate / θ_max (0.27 rad/s): the third-order washout returns the seat from the largest angle
     θ_max along e^(−ωb t), i.e. at most at ωb·θ_max = 2.7 °/s, below the 3 °/s rotation threshold
     (vestibular.TILT_RATE_THRESHOLD, Groen & Bles 2004) — the return to neutral is not perceived;
   * K = the largest gain ≤ k_max for which the rail's design pulse (classical.DESIGN_PULSE_MPS2 = 0.3 g for
     DESIGN_PULSE_S = 3 s, then released) keeps the reference within TRAVEL_MARGIN = 90 % of the angle, rate
     and acceleration limits and of the stopping bound (closed form: the response is linear in K). At the axis's
     own 20 °/s the acceleration governs (the onset K·c·0.3 g = 90 % of 1.311 rad/s²; the pulse then peaks at
     7.6°): K = 0.44 for the whole seat, 0.23 for the back (dt = 0.01 s), the paper's seat cueing. In the
     conditions the rate is held below the 3 °/s canal threshold (stage 3) and governs: K = 0.115 and 0.060.
     Both parts command the same motion per m/s² (the limits set c·K); they differ in the bust being cued, the
     share of it restituted (K) and the head radius of the combined cue;
   * input clipped at ±INPUT_LIMIT_MPS2 (2 g, beyond any car manoeuvre) so the figures stay finite on any input.
3. **Limits** — θ_max = ±10° (§II.B.2), rate ≤ the condition's tilt rate, 3 °/s (the canal threshold, Groen &
   Bles 2004: bust and tilt together must not be felt as rotation, issue 14; the axis itself allows 20 °/s,
   SeatCueingParams' default), acceleration ≤ 0.127 g at
   the vestibule 0.95 m = 1.311 rad/s² (§II.B.2, the RX320's continuous figure; the plant needs 6.9 A for it,
   services/platform/plant.py). The condition's ``seat`` flag: off → every limit 0, the seat stays still.
4. **Combined cue** (Fig. 16) — the bust is subjected at the same time to the platform's acceleration and to
   the seat's linear acceleration at the vestibule, −r·θ̈, in the opposite direction: bust_cue = a_p − r·θ̈
   (bust.combined_cue). The same combination in the car is bust_ref = ax − r·c·ax (bust.car_reference): the
   vehicle's acceleration minus the bust's rocking of eq. (39). ``a_platform`` counts only where the rail
   moves (condition ``rail``); otherwise 0.
5. **Sustained cues** (issue 14) — the rail renders only transients; a sustained specific force needs rotation,
   and the seat is the cabin's only one. The cueing algorithm's tilt-coordination channel (``tilt_ref``,
   ``tilt_rate_ref``: PlatformSetpoint.tilt, low-frequency specific force rendered as g·sin θ and rate-limited
   below the canal threshold by the cueing's own envelope) is added to the bust restitution, and the sum goes
   through the seat's envelope (services.cueing.base.envelope_step in radians: angle, rate and acceleration
   limits and the stopping bound hold for any sum). Both signs agree: a forward acceleration leans the driver
   back (tilt nose-up, θ backwards positive) and rocks the bust backwards. Near the angle limit the envelope
   takes the bust's share first (the tilt is slow, the bust's transients are not). The cueing's tilt is a
   backward-Euler path (θ_k = θ_k−1 + θ̇_k·dt, its envelope's tilt channel) while the seat's envelope integrates
   with constant acceleration: the reference angle is θ_k − θ̇_k·dt/2, on which both agree exactly (a lag of at
   most 0.015° at 3 °/s). With θ_k itself the envelope left its exact path on every ramp and its correction
   overshot the tilt's rate by ~10 %.

Output arrays of :func:`run` have the columns of :data:`SEAT_COLUMNS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from services.common.params import ConfigError, load_toml
from services.common.physics import G
from services.cueing import classical
from services.cueing.base import (
    Cue,
    EnvelopeParams,
    EnvelopeState,
    MotionLimits,
    envelope_run,
    envelope_step,
    guard_array,
)
from services.cueing.lti import FloatArray
from services.cueing.vestibular import TILT_RATE_THRESHOLD
from services.platform.limits import SEAT_LIMITS, load_limits
from services.seat import bust
from services.seat.bust import BustParams

__all__ = [
    "INPUT_LIMIT_MPS2",
    "SEAT_COLUMNS",
    "SeatCue",
    "SeatCueingParams",
    "SeatState",
    "initial_state",
    "load_cueing",
    "params_for",
    "run",
    "step",
    "washout_params",
]

SEAT_COLUMNS = ("angle", "rate", "acceleration", "bust_target", "seat_linear", "bust_cue", "bust_ref")
"""Columns of :func:`run`: seat angle [rad], rate [rad/s], angular acceleration [rad/s²] (backwards +); the
bust's target angular acceleration of eq. (39) [rad/s², backwards +]; the seat's linear acceleration at the
vestibule, the combined cue of Fig. 16 and its value in the car [m/s², forward +]."""

INPUT_LIMIT_MPS2 = 2.0 * G  # [m/s²] |ax| and |a_platform| are clipped here (no car exceeds ≈ 1.2 g)
K_LARGE_LIMIT = 1e9  # [equivalent units] limits for the unconstrained design run of K


class SeatCue(NamedTuple):
    """One seat sample (see :data:`SEAT_COLUMNS`)."""

    angle: float
    rate: float
    acceleration: float
    bust_target: float
    seat_linear: float
    bust_cue: float
    bust_ref: float


@dataclass(frozen=True, slots=True)
class SeatCueingParams:
    """Seat cueing parameters (SI). Defaults: config/seat.toml [cueing], the whole seat of config/platform.toml."""

    dt: float = 0.01  # [s] sample period
    part: str = "seat"  # 'seat' (whole seat) or 'back' (seat back only): the paper's manual switch
    bust: BustParams = field(default_factory=BustParams)  # the hinged body of eq. (38) for this part
    seat_on: bool = True  # the condition's seat flag (config/conditions.toml); False → still
    rail_on: bool = True  # the condition's rail flag: the platform's acceleration enters the combined cue
    angle_max: float = SEAT_LIMITS.soft_max  # [rad] ±10°, §II.B.2: the cabin's seat soft limit
    rate_max: float = SEAT_LIMITS.velocity  # [rad/s] the cabin's seat velocity limit (20 °/s)
    accel_max: float = SEAT_LIMITS.acceleration  # [rad/s²] 0.127 g / 0.95 m = 1.311 rad/s² (§II.B.2, RX320)
    return_rate: float = 0.9 * TILT_RATE_THRESHOLD  # [rad/s] bound of the washout's return (2.7 °/s)
    omega_n: float = 2.5  # [rad/s] eq. (23)
    zeta: float = 1.1  # [-] eq. (23), over-damped
    k_max: float = 1.0  # [-] largest washout gain (1: the whole bust acceleration)

    def __post_init__(self) -> None:
        if self.part not in bust.PARTS:
            raise ValueError(f"part must be one of {', '.join(bust.PARTS)}, got {self.part!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {self.dt!r}")
        for name in ("angle_max", "rate_max", "accel_max", "return_rate", "omega_n", "zeta", "k_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("omega_n", "zeta"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def active(self) -> bool:
        """Does the seat move at all (seat on, limits > 0, a bust that feels the acceleration)?"""
        return (self.seat_on and self.angle_max > 0 and self.rate_max > 0 and self.accel_max > 0
                and self.k_max > 0 and bust.gain(self.bust) != 0.0)


class SeatState(NamedTuple):
    washout: classical.ClassicalState  # the classical core's state, in equivalent units x_eq = θ/c
    last_platform: float  # [m/s²] last valid platform acceleration (held on non-finite samples)
    nonfinite_platform: int  # count of non-finite platform samples held
    env: EnvelopeState = EnvelopeState()  # the seat's envelope over bust + tilt [rad, rad/s]
    last_tilt: tuple[float, float] = (0.0, 0.0)  # last valid (tilt, tilt rate) of the cueing [rad, rad/s]


@dataclass(frozen=True, slots=True)
class _Derived:
    c: float  # [rad/s² per m/s²] bust.gain: θ = c·x_eq
    washout: classical.ClassicalParams
    r: float  # [m] head radius
    rail: float  # 1.0 if the platform's acceleration counts, else 0.0
    env: EnvelopeParams  # the seat's own limits, in radians, over bust + tilt


def _equivalent_limits(p: SeatCueingParams, c: float) -> MotionLimits:
    a = abs(c)
    return MotionLimits(position_m=p.angle_max / a, velocity_mps=p.rate_max / a, acceleration_mps2=p.accel_max / a,
                        tilt_rad=0.0, tilt_rate_radps=0.0)


def _design_gain(base: classical.ClassicalParams, k_max: float) -> float:
    """Largest K ≤ k_max whose design-pulse reference stays within TRAVEL_MARGIN of every limit of ``base``."""
    lim = base.limits
    wide = MotionLimits(K_LARGE_LIMIT, K_LARGE_LIMIT, K_LARGE_LIMIT, 0.0, 0.0)
    probe = replace(base, K=1.0, limits=wide)
    n_on = round(classical.DESIGN_PULSE_S / base.dt)
    n_off = round((5.0 / max(base.omega_b, 0.05) + 10.0) / base.dt)
    u = np.concatenate((np.zeros(1), np.full(n_on, classical.DESIGN_PULSE_MPS2), np.zeros(n_off)))
    cues, _ = classical.run(u, probe)  # no limit touched: the envelope passes the reference through
    x, v, a = np.abs(cues[:, 0]), np.abs(cues[:, 1]), np.abs(cues[:, 2])
    m = classical.TRAVEL_MARGIN
    k = k_max
    for peak, limit in ((x.max(), lim.position_m), (v.max(), lim.velocity_mps), (a.max(), lim.acceleration_mps2)):
        if peak > 0:
            k = min(k, m * limit / peak)
    # stopping bound with the same margin: K² v² ≤ 2 a_b (m x_max − K |x|) at every sample → K ≤ its positive root
    a_b = EnvelopeParams().brake_fraction * lim.acceleration_mps2
    moving = v > 0
    if moving.any():
        vv, xx = v[moving] ** 2, x[moving]
        roots = (-2 * a_b * xx + np.sqrt((2 * a_b * xx) ** 2 + 8 * a_b * m * lim.position_m * vv)) / (2 * vv)
        k = min(k, float(roots.min()))
    return float(max(k, 0.0))


@lru_cache(maxsize=64)
def _derived(p: SeatCueingParams) -> _Derived:
    c = bust.gain(p.bust) if p.active else 0.0
    base = classical.ClassicalParams(dt=p.dt, tilt=False, omega_n=p.omega_n, zeta=p.zeta,
                                     input_limit_mps2=INPUT_LIMIT_MPS2, soft_limit=False)
    rail = 1.0 if p.rail_on else 0.0
    if c == 0.0:  # the seat is still: zero limits, zero gain (the envelope then holds it at neutral)
        off = MotionLimits(0.0, 0.0, 0.0, 0.0, 0.0)
        return _Derived(0.0, replace(base, K=0.0, limits=off), p.bust.head_radius, rail,
                        EnvelopeParams(limits=off, dt=p.dt))
    omega_b = p.return_rate / p.angle_max
    shaped = replace(base, omega_b=omega_b, limits=_equivalent_limits(p, c))
    k = _design_gain(shaped, p.k_max)
    seat_limits = MotionLimits(position_m=p.angle_max, velocity_mps=p.rate_max, acceleration_mps2=p.accel_max,
                               tilt_rad=0.0, tilt_rate_radps=0.0)
    return _Derived(c, replace(shaped, K=k), p.bust.head_radius, rail, EnvelopeParams(limits=seat_limits, dt=p.dt))


def washout_params(p: SeatCueingParams) -> classical.ClassicalParams:
    """The classical core's parameters the seat runs (equivalent units x_eq = θ/c): K, ωb and limits derived."""
    return _derived(p).washout


def gain(p: SeatCueingParams) -> float:
    """[rad/s² per m/s²] c of the part's bust (0 when the seat is still)."""
    return _derived(p).c


def initial_state(p: SeatCueingParams) -> SeatState:
    """At rest at neutral."""
    return SeatState(classical.initial_state(washout_params(p)), 0.0, 0)


def _clip(u: float) -> float:
    return min(max(u, -INPUT_LIMIT_MPS2), INPUT_LIMIT_MPS2)


def _tilt_input(last: tuple[float, float], tilt: float, rate: float) -> tuple[tuple[float, float], int]:
    """(the cueing's (tilt, rate) to use, 1 if one of them was not finite and the last valid pair was held)."""
    if math.isfinite(tilt) and math.isfinite(rate):
        return (float(tilt), float(rate)), 0
    return last, 1


def step(s: SeatState, ax: float, p: SeatCueingParams, a_platform: float = 0.0, tilt_ref: float = 0.0,
         tilt_rate_ref: float = 0.0) -> tuple[SeatState, SeatCue]:
    """One sample: vehicle specific force ``ax``, platform acceleration ``a_platform`` [m/s²] and the cueing's
    tilt coordination ``tilt_ref`` [rad], ``tilt_rate_ref`` [rad/s] → seat cue.

    Non-finite inputs are held at their last valid value and counted (ax by the classical core).
    """
    d = _derived(p)
    u = _clip(float(ax) if math.isfinite(ax) else s.washout.last_input)
    if math.isfinite(a_platform):
        ap, held, n_bad = float(a_platform), float(a_platform), s.nonfinite_platform
    else:
        ap, held, n_bad = s.last_platform, s.last_platform, s.nonfinite_platform + 1
    (th, th_rate), bad_tilt = _tilt_input(s.last_tilt, tilt_ref, tilt_rate_ref)
    w, cue = classical.step(s.washout, ax, d.washout)
    c, r = d.c, d.r
    on = 1.0 if c != 0.0 else 0.0
    ref = Cue(c * cue.x + on * (th - 0.5 * th_rate * p.dt), c * cue.v + on * th_rate,
              c * cue.a + on * (th_rate - s.last_tilt[1]) / p.dt)
    env, out_cue = envelope_step(s.env, ref, d.env)
    target = bust.gain(p.bust) * u
    acc = out_cue.a
    lin = -r * acc
    out = SeatCue(float(out_cue.x), float(out_cue.v), float(acc), float(target), float(lin),
                  float(d.rail * _clip(ap) + lin), float(u - r * target))
    return SeatState(w, held, n_bad + bad_tilt, env, (th, th_rate)), out


def run(ax: FloatArray, p: SeatCueingParams, s: SeatState | None = None, a_platform: FloatArray | None = None,
        tilt: FloatArray | None = None) -> tuple[FloatArray, SeatState]:
    """ax, a_platform: (N,) [m/s²] (a_platform None: the rail still); tilt: (N, 2) the cueing's tilt [rad] and
    tilt rate [rad/s] (None: no tilt coordination); returns (N, 7) with columns :data:`SEAT_COLUMNS` and the
    final state. Equals a loop of :func:`step` and a run over two halves."""
    s = s if s is not None else initial_state(p)
    d = _derived(p)
    u_raw = np.asarray(ax, dtype=np.float64).reshape(-1)
    n = u_raw.size
    if n == 0:
        return np.empty((0, len(SEAT_COLUMNS))), s
    ap_raw = np.zeros(n) if a_platform is None else np.asarray(a_platform, dtype=np.float64).reshape(-1)
    if ap_raw.size != n:
        raise ValueError(f"a_platform has {ap_raw.size} samples, ax {n}")
    tl_raw = np.zeros((n, 2)) if tilt is None else np.asarray(tilt, dtype=np.float64).reshape(-1, 2)
    if tl_raw.shape[0] != n:
        raise ValueError(f"tilt has {tl_raw.shape[0]} samples, ax {n}")
    u, _, _ = guard_array(u_raw, s.washout.last_input)
    ap, last_ap, n_bad = guard_array(ap_raw, s.last_platform)
    # a pair with a non-finite member is held whole, as step does
    ok = np.isfinite(tl_raw).all(axis=1)
    tl = tl_raw.copy()
    last = s.last_tilt
    if not ok.all():
        idx = np.where(ok, np.arange(n), -1)
        np.maximum.accumulate(idx, out=idx)
        tl = np.where((idx >= 0)[:, None], tl_raw[np.maximum(idx, 0)], np.asarray(last)[None, :])
    n_bad += int(np.count_nonzero(~ok))
    u = np.clip(u, -INPUT_LIMIT_MPS2, INPUT_LIMIT_MPS2)
    cues, w = classical.run(u_raw, d.washout, s.washout)
    c, r = d.c, d.r
    on = 1.0 if c != 0.0 else 0.0
    prev_rate = np.concatenate(([last[1]], tl[:-1, 1]))
    ref = np.zeros((n, 5))
    ref[:, 0] = c * cues[:, 0] + on * (tl[:, 0] - 0.5 * tl[:, 1] * p.dt)
    ref[:, 1] = c * cues[:, 1] + on * tl[:, 1]
    ref[:, 2] = c * cues[:, 2] + on * (tl[:, 1] - prev_rate) / p.dt
    seat_cues, env = envelope_run(ref, s.env, d.env)
    out = np.empty((n, len(SEAT_COLUMNS)))
    out[:, 0] = seat_cues[:, 0]
    out[:, 1] = seat_cues[:, 1]
    out[:, 2] = seat_cues[:, 2]
    out[:, 3] = bust.gain(p.bust) * u
    out[:, 4] = -r * out[:, 2]
    out[:, 5] = d.rail * np.clip(ap, -INPUT_LIMIT_MPS2, INPUT_LIMIT_MPS2) + out[:, 4]
    out[:, 6] = u - r * out[:, 3]
    return out, SeatState(w, last_ap, s.nonfinite_platform + n_bad, env, (float(tl[-1, 0]), float(tl[-1, 1])))


# --- parameters from the configuration ------------------------------------------------------------------

_CUEING_KEYS = {  # key in seat.toml [cueing] → (field, factor to SI)
    "angle_max_deg": ("angle_max", math.pi / 180),
    "rate_max_dps": ("rate_max", math.pi / 180),
    "accel_max_dps2": ("accel_max", math.pi / 180),
    "return_rate_dps": ("return_rate", math.pi / 180),
    "omega_n": ("omega_n", 1.0),
    "zeta": ("zeta", 1.0),
    "k_max": ("k_max", 1.0),
}


def load_cueing(path: str | Path | None = None) -> dict[str, float]:
    """SeatCueingParams fields (SI) of ``config/seat.toml`` [cueing] (or ``path``); errors name the field."""
    f = bust.SEAT_CONFIG if path is None else Path(path)
    doc = load_toml(f)
    table = doc.get("cueing", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{f}: [cueing] must be a table")
    out: dict[str, float] = {}
    for key, v in table.items():
        if key not in _CUEING_KEYS:
            raise ConfigError(f"{f}:cueing.{key}: unknown key (known: {', '.join(sorted(_CUEING_KEYS))})")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"{f}:cueing.{key}: expected a finite number >= 0, got {v!r}")
        name, factor = _CUEING_KEYS[key]
        out[name] = float(v) * factor
    for name in ("omega_n", "zeta"):
        if out.get(name, 1.0) <= 0:
            raise ConfigError(f"{f}:cueing.{name}: must be > 0")
    return out


def params_for(part: str = "seat", condition: str | None = None, dt: float = 0.01, *,
               seat_config: str | Path | None = None, platform: str | Path | None = None,
               conditions: str | Path | None = None) -> SeatCueingParams:
    """The seat cueing of ``part`` in ``condition`` of config/conditions.toml (None: full, seat and rail on)."""
    from services.cueing.base import condition as find_condition

    cond = find_condition("full" if condition is None else condition, conditions)
    b = bust.bust_for(part, seat_config=seat_config, platform=platform)
    cabin = load_limits()[1]            # the cabin's seat limits (config/gateway.toml), unless seat.toml narrows them
    # the rate is the condition's tilt rate (the canal threshold, 3 °/s: issue 14), not the axis's 20 °/s: bust and
    # tilt together must rotate the driver below what he can perceive as rotation
    limits = {"angle_max": min(cabin.soft_max - cabin.neutral, cabin.neutral - cabin.soft_min),
              "rate_max": min(cabin.velocity, cond.limits.tilt_rate_radps) if cond.seat else cabin.velocity,
              "accel_max": cabin.acceleration}
    seat_on, rail_on = cond.seat, cond.rail
    try:
        return SeatCueingParams(dt=dt, part=part, bust=b, seat_on=seat_on, rail_on=rail_on,
                                **(limits | load_cueing(seat_config)))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
