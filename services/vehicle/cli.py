"""``minisim vehicle simulate``: the vehicle model offline, on driver inputs from a CSV."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from services.common.cli import Parser, UsageError, dispatch, non_negative_float, parse, rate_hz, read_csv, run_cli
from services.common.files import number
from services.vehicle import model

INPUT_COLUMNS = ("t", "throttle", "brake", "clutch", "gear", "steer")


def read_inputs(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(t, (N, 5) throttle, brake, clutch, gear, steer) from a CSV with a header; errors name line and column."""
    p = Path(path)
    cols, data = read_csv(p)
    missing = [c for c in INPUT_COLUMNS if c not in cols]
    if missing:
        raise UsageError(f"{p}: missing column(s) {', '.join(missing)} (needs {', '.join(INPUT_COLUMNS)})")
    ts: list[float] = []
    rows: list[list[float]] = []
    for i, row in enumerate(data, start=2):
        vals: list[float] = []
        for c in INPUT_COLUMNS:
            vals.append(number(row.get(c), f"{p}: line {i}: {c}"))
        t, thr, brk, clu, gear, steer = vals
        if ts and t <= ts[-1]:
            raise UsageError(f"{p}: line {i}: t must increase (t={t} after {ts[-1]})")
        for name, v in (("throttle", thr), ("brake", brk), ("clutch", clu)):
            if not 0.0 <= v <= 1.0:
                raise UsageError(f"{p}: line {i}: {name} must be in [0, 1], got {v}")
        if gear != int(gear) or not -1 <= gear <= 5:
            raise UsageError(f"{p}: line {i}: gear must be an integer from -1 to 5, got {gear}")
        ts.append(t)
        rows.append([thr, brk, clu, gear, steer])
    if not ts:
        raise UsageError(f"{p}: no input rows")
    return np.asarray(ts), np.asarray(rows)


def summarise(t: np.ndarray, out: np.ndarray, cols: tuple[str, ...], stalled: bool) -> dict[str, Any]:
    c = {name: i for i, name in enumerate(cols)}
    speed, ax, ay = out[:, c["speed"]], out[:, c["ax"]], out[:, c["ay"]]
    reached = np.nonzero(speed >= 100 / 3.6)[0]
    start = np.nonzero(speed < 0.5)[0]
    t0 = float(t[start[0]]) if start.size else float(t[0])
    return {
        "max_speed_mps": float(speed.max()),
        "time_0_100_s": float(t[reached[0]] - t0) if reached.size else None,
        "max_decel_mps2": float(max(0.0, -ax.min())),
        "max_lateral_accel_mps2": float(np.abs(ay).max()),
        "final_gear": int(out[-1, c["gear"]]),
        "stalled": bool(stalled),
    }


def simulate_main(argv: Sequence[str] | None, prog: str) -> int:
    p = Parser(prog=prog, description="Simulate the vehicle on driver inputs (t, throttle, brake, clutch, gear, steer; "
               "held between rows) at 1 kHz.")
    p.add_argument("--inputs", required=True, metavar="INPUTS.csv")
    p.add_argument("--params", default=None, metavar="FILE.toml")
    p.add_argument("--transmission", choices=("manual", "automatic"), default="manual")
    p.add_argument("--initial-speed", type=non_negative_float, default=0.0, metavar="MPS")
    p.add_argument("--rate", type=rate_hz, default=1000.0, metavar="HZ", help="integration rate (1000)")
    p.add_argument("--output-rate", type=rate_hz, default=100.0, metavar="HZ", help="rows per second in OUT.csv (100)")
    p.add_argument("--output", required=True, metavar="OUT.csv")
    p.add_argument("--summary", required=True, metavar="SUMMARY.json")
    args = parse(p, argv)

    def body() -> int:
        if not (args.rate > 0 and args.output_rate > 0 and args.initial_speed >= 0):
            raise UsageError("--rate and --output-rate must be positive, --initial-speed >= 0")
        for f in (args.output, args.summary):
            if not Path(f).parent.is_dir():
                raise UsageError(f"cannot write {f}: its folder does not exist")
        params = model.load_vehicle_params(args.params)
        t_in, u_in = read_inputs(args.inputs)
        dt = 1.0 / args.rate
        n = round((t_in[-1] - t_in[0]) / dt) + 1
        t = t_in[0] + np.arange(n) * dt
        idx = np.searchsorted(t_in, t + 1e-12, side="right") - 1   # zero-order hold between rows
        u = u_in[np.clip(idx, 0, len(t_in) - 1)]
        automatic = args.transmission == "automatic"
        state = model.initial_state(params, speed=args.initial_speed, automatic=automatic)
        chunks: list[np.ndarray] = []
        chunk = max(1, int(args.rate * 10))
        with Progress(disable=not sys.stdout.isatty(), transient=True) as progress:
            task = progress.add_task("simulating", total=n)
            for i in range(0, n, chunk):
                out, state = model.run(u[i:i + chunk], params, dt, state, automatic=automatic)
                chunks.append(out)
                progress.update(task, completed=min(n, i + chunk))
        out = np.concatenate(chunks)
        cols = model.OUTPUT_COLUMNS
        every = max(1, round(args.rate / args.output_rate))
        sel = np.arange(0, n, every)
        table = np.column_stack([t[sel], out[sel]])
        np.savetxt(args.output, table, delimiter=",", header=",".join(("t", *cols)), comments="", fmt="%.9g")
        summary = summarise(t, out, cols, bool(getattr(state, "stalled", False)))
        Path(args.summary).write_text(json.dumps(summary, indent=2))
        t100 = summary["time_0_100_s"]
        print(f"simulated {t[-1] - t[0]:.1f} s: top {summary['max_speed_mps'] * 3.6:.1f} km/h, "
              f"0-100 {f'{t100:.1f} s' if t100 is not None else 'not reached'}, "
              f"max decel {summary['max_decel_mps2']:.2f} m/s² → {args.output}")
        return 0

    return run_cli(prog, body)


SUBCOMMANDS = {"simulate": simulate_main}


def main(argv: Sequence[str] | None = None, prog: str = "minisim vehicle") -> int:
    return dispatch(prog, SUBCOMMANDS, argv)
