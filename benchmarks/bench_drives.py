"""Drives: ``minisim-gateway-can`` with ``minisim-drives`` over udp_multicast (separate processes).

Figures: SYNC period jitter p50/p99 and skipped deadlines (the gateway's RateLoop), the gateway's cycle body,
CAN frames per second and bus load at 1 Mbit/s (frames counted by the master × ``canbus.frame_bits``, worst-case
stuffing), setpoint-to-actual latency (a 5 mm step in the rail setpoint → the first drives/state whose raw
encoder position moved, by wall-clock stamps: publish time → the SYNC of that feedback), tracking RMS of a
±0.2 m 0.5 Hz sine, Kalman step µs, and PDO packing/decoding: struct (the master's path) vs canopen's generic
PDO objects.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from benchmarks.common import Child, Report, Row, free_port, module_argv, no_report
from services.common.bus import BusOptions, Node, query_one
from services.common.loop import RateLoop
from services.common.messages import DrivesState, PlatformSetpoint, Status
from services.gateway_can import kalman
from services.gateway_can.master import pdo_costs
from services.platform import plant

NAME = "drives"


def _kalman_us(n: int) -> float:
    from services.gateway_can.gateway import TORQUE_MODEL_SIGMA

    rp, _, _ = plant.load_platform()
    apt = plant.torque_to_accel(rp)
    kf = kalman.AxisKalman(kalman.KalmanParams(accel_per_torque=apt, torque_sigma=TORQUE_MODEL_SIGMA["rail"]))
    rng = np.random.default_rng(1)
    noise = rng.standard_normal((n, 2))
    w = math.pi
    t0 = time.perf_counter()
    for k in range(n):
        t = k * 1e-3
        x = 0.2 * math.sin(w * t)
        torque = -0.2 * w * w * math.sin(w * t) / apt + 0.02 * noise[k, 1]     # J·a + sensor noise
        kf.step(round(x / kalman.RAIL_RESOLUTION) * kalman.RAIL_RESOLUTION,
                0.2 * w * math.cos(w * t) + 0.005 * noise[k, 0], torque)
    return (time.perf_counter() - t0) / n * 1e6


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    rows: list[Row] = []
    report("Kalman step")
    rows.append(Row(NAME, "Kalman step", round(_kalman_us(2000 if quick else 10_000), 1), "µs",
                    "encoder + tachometer + torque: filterpy until converged, then its steady-state gain; ×3 axes"))
    report("PDO packing")
    pc = pdo_costs(2000 if quick else 10_000)
    rows.append(Row(NAME, "RPDO pack+send struct / canopen",
                    f"{pc['struct_rpdo_us']:.1f} / {pc['canopen_rpdo_us']:.1f}", "µs",
                    "virtual bus; the master uses struct"))
    rows.append(Row(NAME, "TPDO decode struct / canopen", f"{pc['struct_tpdo_us']:.2f} / {pc['canopen_tpdo_us']:.1f}",
                    "µs", "canopen: PdoMap.on_message + 3 variable reads"))
    duration = 4.0 if quick else 10.0
    zport, cport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    can = ["--can-port", str(cport)]
    report("starting drives and gateway")
    with Node("bench", BusOptions(listen=(ep,), connect=())) as node, \
            Child(module_argv("services.drives", *can, "--connect", ep), "drives"), \
            Child(module_argv("services.gateway_can", *can, "--connect", ep), "gateway_can"):
        cond = threading.Condition()
        states: list[DrivesState] = []

        def on_state(m: DrivesState) -> None:
            with cond:
                states.append(m)
                cond.notify_all()

        node.subscriber(node.keys.drives_state, DrivesState, on_state)
        pub = node.publisher(node.keys.platform_setpoint, PlatformSetpoint)
        with cond:
            if not cond.wait_for(lambda: bool(states) and states[-1].mode == "running", 60.0):
                return [*rows, Row(NAME, "gateway", "never reached running", "",
                                   states[-1].fault if states else "no drives/state")]
        report(f"sine for {duration:g} s")
        g0 = query_one(node.session, node.keys.status("gateway_can"), Status, 5.0)
        n0 = len(states)
        loop = RateLoop(500.0, spin_us=0.0)
        while True:
            t = loop.wait() / 500.0
            if t > duration:
                break
            pub.put(PlatformSetpoint(t=t, position=0.2 * math.sin(math.pi * t),
                                     velocity=0.2 * math.pi * math.cos(math.pi * t)))
        g1 = query_one(node.session, node.keys.status("gateway_can"), Status, 5.0)
        with cond:
            got = [m for m in states[n0:] if 1.0 <= m.t <= duration and m.mode == "running"]
        if got:
            e = np.array([m.axes[0].position - 0.2 * math.sin(math.pi * m.t) for m in got])
            rows.append(Row(NAME, "tracking RMS (sine ±0.2 m, 0.5 Hz)", round(float(np.sqrt(np.mean(e * e))) * 1e3, 2),
                            "mm", "filtered rail position vs the setpoint at drives/state.t; goal < 5 mm"))
        if g0 is not None and g1 is not None and g1.loop is not None:
            lp = g1.loop
            rows.append(Row(NAME, "SYNC period jitter p50", round(lp.period_jitter_p50_us, 1), "µs", "1 kHz"))
            rows.append(Row(NAME, "SYNC period jitter p99", round(lp.period_jitter_p99_us, 1), "µs",
                            f"max {lp.period_jitter_max_us:.0f} µs"))
            missed = int(g1.extra["missed_syncs"]) - int(g0.extra["missed_syncs"])
            sent = int(g1.extra["sync_count"]) - int(g0.extra["sync_count"])
            rows.append(Row(NAME, "skipped SYNC deadlines", missed, "", f"of {sent + missed} in the sine run"))
            rows.append(Row(NAME, "gateway cycle p50 / p99", f"{g1.extra['cycle_us_p50']} / {g1.extra['cycle_us_p99']}",
                            "µs", "poll + Kalman ×3 + envelope + RPDOs + SYNC"))
            rows.append(Row(NAME, "CAN frames", g1.extra["frames_per_s"], "frames/s", "sent + received by the master"))
            rows.append(Row(NAME, "bus load at 1 Mbit/s", round(float(g1.extra["bus_load"]) * 100, 1), "%",
                            "worst-case bit stuffing (Davis et al. 2007); ~89 % nominal without stuffing"))
        report("setpoint-to-actual latency")
        lat: list[float] = []
        x = 0.0
        t_sp = duration
        for i in range(4 if quick else 12):
            # hold, then step by 5 mm; latency = publish → the SYNC whose TPDO shows the encoder moved (> 3 inc)
            loop = RateLoop(500.0, spin_us=0.0)
            for _ in range(250):                             # 0.5 s at rest at x
                loop.wait()
                t_sp += 0.002
                pub.put(PlatformSetpoint(t=t_sp, position=x))
            with cond:
                base = states[-1].axes[0].raw_position
                n_before = len(states)
            sign = 1.0 if i % 2 == 0 else -1.0
            x += 0.005 * sign
            t_pub = time.time_ns()
            moved: list[DrivesState] = []
            for _ in range(100):                             # 0.2 s at the new setpoint
                loop.wait()
                t_sp += 0.002
                pub.put(PlatformSetpoint(t=t_sp, position=x))
                with cond:
                    # a state published after the step may still report a SYNC from before it: only feedback
                    # of later SYNCs, moved towards the new setpoint, counts
                    moved = [m for m in states[n_before:] if m.stamp_ns > t_pub
                             and (m.axes[0].raw_position - base) * sign > 3 * 6.1e-6]
                if moved:
                    break
            if moved:
                lat.append((moved[0].stamp_ns - t_pub) / 1e6)
        if lat:
            rows.append(Row(NAME, "setpoint-to-actual latency p50", round(float(np.median(lat)), 1), "ms",
                            f"max {max(lat):.1f} ms, {len(lat)} steps of 5 mm; incl. the 5 ms jitter buffer and the "
                            "envelope's jerk-limited start"))
    return rows
