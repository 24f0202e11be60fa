"""Vehicle and driver: step µs (goals: vehicle ≤ 100 µs so 1 kHz uses ≤ 10 % of a core; driver step), the
vehicle service's batch (VehicleRunner.advance of 4 steps, per simulated ms, goal ≤ 10 µs) and ``simulate`` speed
as a multiple of real time."""

from __future__ import annotations

import time

import numpy as np

from benchmarks.common import Report, Row, no_report
from services.common.messages import DriverInput
from services.driver import models
from services.vehicle import model as car
from services.vehicle.runner import VehicleRunner

NAME = "vehicle"


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    rows: list[Row] = []
    vp = car.load_vehicle_params()
    n = 5_000 if quick else 20_000
    report("vehicle step")
    s = car.initial_state(vp, speed=15.0, automatic=True)
    u = car.Controls(0.4, 0.0, 0.0, 1, 0.05)
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        s, _ = car.step(s, u, vp, 0.001, automatic=True)
        times[i] = time.perf_counter() - t0
    p50, p99 = np.percentile(times * 1e6, [50, 99])
    rows.append(Row(NAME, "vehicle step p50", round(float(p50), 1), "µs", "1 kHz, automatic, in a turn; goal ≤ 100 µs"))
    rows.append(Row(NAME, "vehicle step p99", round(float(p99), 1), "µs",
                    f"share of a core at 1 kHz: {p50 / 10:.1f} %"))
    report("vehicle service batch")
    runner = VehicleRunner(vp, automatic=True)
    runner.reset(0.0, 0.0, 0.0, 15.0)
    d = DriverInput(throttle=0.4, brake=0.0, clutch=0.0, gear=1, steer=0.05, buttons=0, stamp_ns=0)
    batches = n // 4
    t0 = time.perf_counter()
    for _ in range(batches):
        runner.advance(d, 4)
    per_ms = (time.perf_counter() - t0) / (4 * batches) * 1e6
    rows.append(Row(NAME, "vehicle advance(4) per ms", round(per_ms, 2), "µs",
                    "VehicleRunner.advance: 4 steps of 1 ms and one message, per simulated ms; goal ≤ 10 µs"))
    report("simulate speed")
    inputs = np.tile([0.6, 0.0, 0.0, 1.0, 0.0], (n, 1))
    t0 = time.perf_counter()
    car.run(inputs, vp, 0.001, car.initial_state(vp, automatic=True), automatic=True)
    el = time.perf_counter() - t0
    rows.append(Row(NAME, "simulate speed", round(n * 0.001 / el, 1), "× real time", f"{n} steps of 1 ms"))
    report("driver step")
    dp = models.load_profile("normal")
    ds = models.initial_state(dp, seed=1)
    times = np.empty(n // 10)
    for i in range(n // 10):
        obs = models.Observation(t=i * 0.01, speed=20.0, accel=0.0, gap=30.0, lead_speed=20.0, x=20.0 * i * 0.01,
                                 y=0.0, yaw=0.0, engine_rpm=2500.0, gear=4)
        t0 = time.perf_counter()
        ds, _ = models.step(ds, obs, dp, 0.01)
        times[i] = time.perf_counter() - t0
    p50, p99 = np.percentile(times * 1e6, [50, 99])
    rows.append(Row(NAME, "driver step p50", round(float(p50), 1), "µs", "100 Hz, following a leader"))
    rows.append(Row(NAME, "driver step p99", round(float(p99), 1), "µs", ""))
    return rows
