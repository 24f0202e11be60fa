"""Haptics: bilateral controller step µs (goal ≤ 50 µs so the 1 kHz loop has room), and the wheel-return figures
(60 km/h, released from 30°: successive peaks, decay ratio, lowest passivity-observer energy)."""

from __future__ import annotations

import time

import numpy as np

from benchmarks.common import Report, Row, no_report
from services.haptics import controller as ctl
from services.haptics.plots import simulate_wheel_return, wheel_return_figures

NAME = "haptics"


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    rows: list[Row] = []
    p = ctl.load_haptics_params()
    n = 5_000 if quick else 50_000
    report("haptics controller step")
    s = ctl.initial_state(p, 0.3)
    t = np.arange(n) * 0.001
    q = 0.5 * np.sin(2 * np.pi * 0.5 * t)
    w = 0.5 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    times = np.empty(n)
    for i in range(n):
        qi, wi = float(q[i]), float(w[i])
        t0 = time.perf_counter()
        s, _ = ctl.step(s, ctl.HapticsInput(qi, wi, -60.0, 16.7), p)
        times[i] = time.perf_counter() - t0
    p50, p99 = np.percentile(times * 1e6, [50, 99])
    rows.append(Row(NAME, "controller step p50", round(float(p50), 2), "µs",
                    f"{p.controller.substeps} substeps; goal ≤ 50 µs"))
    rows.append(Row(NAME, "controller step p99", round(float(p99), 2), "µs",
                    f"share of a core at 1 kHz: {p50 / 10:.2f} %"))
    report("wheel return")
    f = wheel_return_figures(simulate_wheel_return(p))
    peaks = f["peaks_deg"]
    ratios = f["decay_ratios"]
    assert isinstance(peaks, list) and isinstance(ratios, list)
    rows.append(Row(NAME, "wheel return peaks", ", ".join(f"{x:.1f}" for x in peaks), "°",
                    "60 km/h, released from 30° (first = release)"))
    rows.append(Row(NAME, "wheel return decay ratio", round(ratios[0], 3) if ratios else "–", "",
                    "|peak 2| / |peak 1|"))
    rows.append(Row(NAME, "passivity energy min", f"{f['min_energy_j']:.3g}", "J", "observer, whole run"))
    return rows
