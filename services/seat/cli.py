"""``minisim seat replay`` — the seat cueing over a vehicle trace, offline, on the core the node runs."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.common.cli import Parser, UsageError, dispatch, parse, rate_hz, run_cli
from services.cueing import algorithms
from services.cueing.base import MotionLimits, condition
from services.cueing.lti import FloatArray
from services.cueing.traces import read_trace, write_table
from services.seat import cueing as seat
from services.seat.bust import PARTS
from services.seat.cueing import SEAT_COLUMNS, SeatCueingParams

OUTPUT_COLUMNS = ("t", "ax_vehicle", "a_platform", *SEAT_COLUMNS)
"""Columns of the replay CSV: time [s], the vehicle's specific force and the rail's acceleration [m/s²], then
:data:`services.seat.cueing.SEAT_COLUMNS` (angles in rad, backwards positive; linear cues in m/s², forward +)."""


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def _max_abs(x: FloatArray) -> float:
    return float(np.max(np.abs(x))) if x.size else 0.0


def platform_acceleration(ax: FloatArray, dt: float, cond: str | None, algorithm: str) -> FloatArray:
    """The rail's commanded acceleration for ``ax`` in ``cond`` (services.cueing, tilt off): what the seat node
    receives on cueing/platform_setpoint in the live system."""
    limits = condition(cond).limits if cond else MotionLimits()
    alg = algorithms.get(algorithm)
    p = algorithms.make_params(alg, limits=limits, dt=dt, tilt=False)
    cues, _ = alg.run(ax, p)
    out: FloatArray = cues[:, 2]
    return out


def summary(p: SeatCueingParams, ax: FloatArray, a_platform: FloatArray, out: FloatArray, state: seat.SeatState,
            ) -> dict[str, Any]:
    """The SUMMARY.json of a replay; the first three keys are issue 7's."""
    w = seat.washout_params(p)
    b = p.bust
    return {
        "max_abs_angle_deg": math.degrees(_max_abs(out[:, 0])),
        "max_abs_rate_dps": math.degrees(_max_abs(out[:, 1])),
        "rms_bust_accel_error": _rms(out[:, 5] - out[:, 6]),  # [m/s²] combined cue (Fig. 16) vs the car
        "max_abs_accel_dps2": math.degrees(_max_abs(out[:, 2])),
        "rms_bust_angular_error_radps2": _rms(out[:, 2] - out[:, 3]),  # seat θ̈ vs eq. (39)'s target
        "rms_bust_accel_error_seat_still": _rms(a_platform * (1.0 if p.rail_on else 0.0) - out[:, 6]),
        "max_abs_platform_accel_mps2": _max_abs(a_platform) if p.rail_on else 0.0,
        "part": p.part, "seat_on": p.active, "rail_on": p.rail_on,
        "rate_hz": 1.0 / p.dt, "duration_s": ax.size * p.dt,
        "bust": {"J_kgm2": b.J, "m_kg": b.m, "rho_m": b.rho, "phi_deg": math.degrees(b.phi),
                 "head_radius_m": b.head_radius, "gain_radps2_per_mps2": seat.gain(p)},
        "washout": {"K": w.K, "omega_n": w.omega_n, "zeta": w.zeta, "omega_b": w.omega_b},
        "limits": {"angle_deg": math.degrees(p.angle_max), "rate_dps": math.degrees(p.rate_max),
                   "accel_dps2": math.degrees(p.accel_max), "return_rate_dps": math.degrees(p.return_rate)},
        "nonfinite": state.washout.nonfinite, "envelope_limited": state.washout.env.limited,
    }


def replay_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Run the seat cueing over a vehicle trace CSV (columns t, ax [, pitch_rate], "
               "as minisim cueing replay) with the rail's cueing for the combined cue of Fig. 16.")
    p.add_argument("input", metavar="INPUT.csv")
    p.add_argument("--output", required=True, metavar="OUT.csv")
    p.add_argument("--summary", required=True, metavar="SUMMARY.json")
    p.add_argument("--part", choices=PARTS, default="seat", help="whole seat or seat back (the manual switch)")
    p.add_argument("--condition", default=None, help="experimental condition of config/conditions.toml "
                   "(W-Off, L-Off, S-Off, W-On, L-On, S-On, full); default: full (seat and whole rail)")
    p.add_argument("--rate", type=rate_hz, default=100.0, metavar="HZ", help="resample the trace at HZ (100)")
    p.add_argument("--algorithm", choices=algorithms.ALGORITHMS, default="classical",
                   help="the rail's cueing algorithm, for the platform acceleration (classical)")
    p.add_argument("--config", default=None, metavar="FILE.toml", help="seat configuration (default config/seat.toml)")
    args = parse(p, argv)

    def body() -> int:
        for out in (args.output, args.summary):
            if not Path(out).parent.is_dir():
                raise UsageError(f"cannot write {out}: its folder does not exist")
        trace = read_trace(args.input, args.rate)
        sp = seat.params_for(args.part, args.condition, trace.dt, seat_config=args.config)
        a_p = platform_acceleration(trace.ax, trace.dt, args.condition, args.algorithm)
        out, state = seat.run(trace.ax, sp, a_platform=a_p)
        doc = summary(sp, trace.ax, a_p, out, state)
        doc["condition"] = args.condition or "full"
        doc["rail_algorithm"] = args.algorithm
        if trace.dropped_rows:
            doc["input_rows_dropped"] = trace.dropped_rows
        write_table(args.output, OUTPUT_COLUMNS, np.column_stack([trace.t, trace.ax, a_p, out]))
        Path(args.summary).write_text(json.dumps(doc, indent=2))
        print(f"seat ({args.part}, {doc['condition']}): max |angle| {doc['max_abs_angle_deg']:.2f}°, "
              f"max |rate| {doc['max_abs_rate_dps']:.2f} °/s, RMS bust error {doc['rms_bust_accel_error']:.3f} m/s² "
              f"→ {args.output}, {args.summary}")
        return 0

    return run_cli(prog, body)


SUBCOMMANDS = {"replay": replay_main}


def main(argv: Sequence[str] | None = None, prog: str = "minisim seat") -> int:
    return dispatch(prog, SUBCOMMANDS, argv)
