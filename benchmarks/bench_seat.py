"""Seat cueing: step µs at the node's 1 kHz (whole seat and seat back), ``run`` speed as a multiple of real time."""

from __future__ import annotations

import time

import numpy as np

from benchmarks.common import Report, Row, no_report
from services.seat import cueing as seat

NAME = "seat"


def _trace(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Platoon-like input: plateaus of ±3 m/s² with noise; the rail's acceleration half of it."""
    rng = np.random.default_rng(7)
    ax = np.repeat(rng.uniform(-3.0, 3.0, n // 500 + 1), 500)[:n] + rng.normal(0.0, 0.1, n)
    return ax, 0.5 * ax


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    rows: list[Row] = []
    n = 5_000 if quick else 20_000
    dt = 0.001
    ax, ap = _trace(n, dt)
    for part in ("seat", "back"):
        report(f"seat step ({part})")
        p = seat.params_for(part, "S-On", dt)
        s = seat.initial_state(p)
        times = np.empty(n)
        for i in range(n):
            u, a = float(ax[i]), float(ap[i])
            t0 = time.perf_counter()
            s, _ = seat.step(s, u, p, a)
            times[i] = time.perf_counter() - t0
        p50, p99 = np.percentile(times * 1e6, [50, 99])
        rows.append(Row(NAME, f"seat step p50 ({part})", round(float(p50), 1), "µs",
                        f"1 kHz, S-On; share of a core {p50 / 10:.1f} %"))
        rows.append(Row(NAME, f"seat step p99 ({part})", round(float(p99), 1), "µs", ""))
    report("seat run speed")
    p = seat.params_for("seat", "S-On", dt)
    t0 = time.perf_counter()
    seat.run(ax, p, a_platform=ap)
    el = time.perf_counter() - t0
    rows.append(Row(NAME, "seat run speed", round(n * dt / el, 1), "× real time", f"{n} samples of 1 ms"))
    return rows
