"""Traffic (SUMO via libsumo): step + publish time for 50, 200 and 1,000 vehicles at step 0.01 s (goal: 200
vehicles within the 10 ms budget at p99 — real time at 100 Hz), and offline ``simulate`` speed.

libsumo is one instance per process: every measurement runs in a child process (``python -m
benchmarks.bench_traffic step N STEPS`` / ``simulate S``) that prints one ``result {…}`` line. A step is what
the traffic node does per tick: place the ego from the vehicle (moveToXY), ``simulationStep`` with the lead's
profile, read every vehicle through the context subscription, then build, encode and publish ``world/traffic``
on a Zenoh session (with a subscriber in the same session, so the sample is delivered).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time

import numpy as np

from benchmarks.common import BenchError, Child, Report, Row, emit, free_port, module_argv, no_report

NAME = "traffic"
COUNTS = (50, 200, 1000)


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    rows: list[Row] = []
    steps = 300 if quick else 1000
    for n in COUNTS:
        report(f"SUMO step + publish, {n} vehicles")
        with Child(module_argv("benchmarks.bench_traffic", "step", str(n), str(steps)), f"traffic-{n}") as c:
            r = c.result(timeout=300.0)
        budget = "within" if r["total_p99_us"] <= 10_000 else "over"
        rows.append(Row(NAME, f"step+publish p50, {r['vehicles']} vehicles", round(r["total_p50_us"] / 1000, 2),
                        "ms", f"SUMO step {r['step_p50_us'] / 1000:.2f} ms + publish "
                              f"{r['publish_p50_us'] / 1000:.2f} ms ({r['bytes'] / 1000:.0f} kB per message, "
                              f"{r['road_m'] / 1000:.0f} km road)"))
        rows.append(Row(NAME, f"step+publish p99, {r['vehicles']} vehicles", round(r["total_p99_us"] / 1000, 2),
                        "ms", f"{budget} the 10 ms budget of 100 Hz; max {r['total_max_us'] / 1000:.1f} ms"))
    report("offline simulate speed")
    duration = 20.0 if quick else 60.0
    with Child(module_argv("benchmarks.bench_traffic", "simulate", str(duration)), "traffic-simulate") as c:
        r = c.result(timeout=300.0)
    rows.append(Row(NAME, "simulate speed (platoon)", round(r["speed_x"], 1), "× real time",
                    f"{duration:.0f} s simulated, {r['vehicles']} vehicles, ego driven by SUMO's IDM"))
    return rows


def _step_worker(count: int, steps: int) -> None:
    from services.common import messages
    from services.common.bus import BusOptions, open_session
    from services.common.keys import WORLD_TRAFFIC
    from services.traffic.convert import traffic_message
    from services.traffic.coupling import Pose
    from services.traffic.scenario import load_scenario, network_path
    from services.traffic.world import World

    sc = load_scenario("platoon")
    # the platoon road (3 km, 3 lanes each way) holds ~800 vehicles at a safe spacing; 1,000 need 6 km
    length = max(3000.0, 6.0 * count)
    opts = tuple((k, length if k == "grid.x-length" else v) for k, v in sc.network.options)
    sc = dataclasses.replace(sc, network=dataclasses.replace(sc.network, options=opts))
    net = network_path(sc)
    got = threading.Event()
    received = [0]

    def on_sample(_: object) -> None:
        received[0] += 1
        got.set()

    port = free_port()
    with open_session(BusOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=())) as session, \
            World(sc, net, ego_model="external") as w:
        sub = session.declare_subscriber(WORLD_TRAFFIC, on_sample)
        pub = session.declare_publisher(WORLD_TRAFFIC)
        others = count - sc.platoon.count - 1
        inserted = w.add_background(max(others, 0), speed_mps=15.0)
        pose = w.spawn_pose("cab0")
        warm = 50
        t_step = np.empty(steps)
        t_pub = np.empty(steps)
        size = 0
        vehicles = 0
        for i in range(warm + steps):
            speed = 15.0
            d = speed * w.step_s * (i + 1)
            t0 = time.perf_counter_ns()
            w.set_ego("cab0", Pose(pose.x + d * math.cos(pose.yaw), pose.y + d * math.sin(pose.yaw), pose.yaw),
                      speed)
            snap = w.step()
            t1 = time.perf_counter_ns()
            data = messages.encode(traffic_message(snap))
            pub.put(data)
            t2 = time.perf_counter_ns()
            if i >= warm:
                t_step[i - warm], t_pub[i - warm] = t1 - t0, t2 - t1
                size, vehicles = len(data), len(snap.vehicles)
        if not got.wait(5.0):
            raise BenchError("the subscriber received no world/traffic sample")
        sub.undeclare()
    total = (t_step + t_pub) / 1000
    emit("result", {
        "vehicles": vehicles, "requested": count, "road_m": length, "background_inserted": inserted, "bytes": size,
        "step_p50_us": float(np.percentile(t_step / 1000, 50)),
        "publish_p50_us": float(np.percentile(t_pub / 1000, 50)),
        "total_p50_us": float(np.percentile(total, 50)), "total_p99_us": float(np.percentile(total, 99)),
        "total_max_us": float(total.max()), "received": received[0],
    })


def _simulate_worker(duration: float) -> None:
    from services.traffic.scenario import load_scenario, network_path
    from services.traffic.world import simulate

    sc = load_scenario("platoon")
    net = network_path(sc)
    t0 = time.perf_counter()
    snaps, summary = simulate(sc, net, duration_s=duration, ego_model="idm")
    el = time.perf_counter() - t0
    emit("result", {"speed_x": duration / el, "vehicles": summary["vehicles"], "steps": len(snaps)})


if __name__ == "__main__":
    if sys.argv[1:2] == ["step"]:
        _step_worker(int(sys.argv[2]), int(sys.argv[3]))
    elif sys.argv[1:2] == ["simulate"]:
        _simulate_worker(float(sys.argv[2]))
    else:
        raise SystemExit("usage: python -m benchmarks.bench_traffic step N STEPS | simulate SECONDS")
