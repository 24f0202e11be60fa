"""The whole cabin in lock-step on simulation time: driver, vehicle, libsumo traffic, cueing, seat, haptics, the
gateway core and the drive emulator — every one through its real core and the messages it would publish, no
Zenoh, no wall clock.

One loop at the vehicle's rate (the master clock, 1 kHz); every other service runs on the ticks its live rate
gives (services.common.rates: driver 125 Hz, traffic 100 Hz, ``vehicle/state`` every 4th step, cueing and seat at
its rate, the SYNC at the gateway's rate with ``drives/state`` and ``haptics/torque`` every ``state_every``-th
cycle; the haptic wheel loop in the SYNC loop, as the live gateway's ``--haptics``). Within a tick the order is
the data flow of DESIGN.md:

    traffic (the ego from the newest vehicle state) → driver → vehicle → cueing → seat → haptics + gateway + drives

each taking the newest message of the others, as a mailbox would (a message made later in the same tick is seen
at the next one, as over a bus). Every message is written to the MCAP recording with the channels and schemas of
a live run (:class:`~services.common.record.McapSink`), ``log_time`` = ``publish_time`` = ``stamp_ns`` = the
simulated time, so ``minisim report``, ``minisim traffic metrics`` and Foxglove read it as they read a live one.

Deterministic: the same options give the same messages and the same summary, byte for byte (libsumo is seeded;
the drives' sensor noise is seeded; no wall time enters any computation).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from services.common import foxglove, messages, rates
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC, CabinKeys
from services.common.messages import (
    DriverInput,
    PlatformSetpoint,
    SeatSetpoint,
    VehicleState,
    WorldTraffic,
)
from services.common.record import McapSink
from services.cosim.drive_chain import DriveChain
from services.cueing.base import cabin_limits, condition
from services.cueing.cabin import seat_model
from services.cueing.runner import CueingRunner
from services.driver import models as driver_models
from services.driver.runner import DriverRunner, lane_of, read_replay
from services.gateway_can.gateway import GatewayOptions
from services.haptics.controller import load_haptics_params
from services.haptics.runner import HapticsRunner
from services.haptics.wheel_loop import WheelLoop
from services.seat import cueing as seat_cueing
from services.seat.runner import SeatRunner
from services.traffic.convert import road_message, traffic_message
from services.traffic.coupling import Pose
from services.vehicle.model import load_vehicle_params
from services.vehicle.runner import VehicleRunner

"""Haptics: wheel feedback older than this is stale (the haptics node's --stale default)."""
VEHICLE_STALE_S = 0.1
"""Haptics: a vehicle state older than this is stale (the haptics node's --vehicle-stale default)."""


@dataclass(frozen=True, slots=True)
class CosimOptions:
    """What a cosim run does (the ``minisim cosim`` options); rates in Hz, as the live services' options."""

    scenario: str = "platoon"
    condition: str = "full"
    algorithm: str = "classical"
    driver: str = "auto"
    """'auto' (the driver model) or 'replay:FILE' (CSV: t, throttle, brake, clutch, gear, steer)."""
    profile: str = "normal"
    driver_params: driver_models.DriverParams | None = None
    """The automatic driver's parameters (a virtual participant); None: the profile's."""
    cue_combination: bool = False
    """The automatic driver feels the cabin's actual motion (rail and seat: services.driver.perception)."""
    duration: float = 70.0
    seed: int = 0
    cabin: str = "cab0"
    vehicle_hz: float = rates.VEHICLE_HZ
    vehicle_publish_hz: float = rates.VEHICLE_PUBLISH_HZ
    driver_hz: float = rates.DRIVER_HZ
    traffic_hz: float = rates.TRAFFIC_HZ
    cueing_hz: float | None = None
    """None: the cueing node's default (services.common.rates.cueing_hz)."""
    seat_hz: float = rates.SEAT_HZ
    gateway: GatewayOptions = field(default_factory=GatewayOptions)

    def every(self, rate: float, what: str) -> int:
        """Vehicle ticks per period of ``rate`` (it must divide the vehicle's rate)."""
        n = self.vehicle_hz / rate
        if n < 1 or abs(n - round(n)) > 1e-9:
            raise ValueError(f"{what} rate {rate:g} Hz must divide the vehicle rate {self.vehicle_hz:g} Hz")
        return round(n)


class _Box:
    """The newest message of one stream, with a count that changes with every new one (a mailbox)."""

    __slots__ = ("count", "msg", "t_arrived")

    def __init__(self) -> None:
        self.count = 0
        self.msg: Any = None
        self.t_arrived = -math.inf

    def put(self, msg: Any, now: float) -> None:
        self.msg = msg
        self.count += 1
        self.t_arrived = now


@dataclass
class Figures:
    """What the summary reports, accumulated over the run (simulated time only)."""

    ticks: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    mode_s: dict[str, float] = field(default_factory=dict)
    faults: list[str] = field(default_factory=list)
    collisions: int = 0
    min_gap: float = math.inf
    max_rail_abs: float = 0.0
    max_rail_speed: float = 0.0
    max_rail_accel: float = 0.0
    max_seat_abs: float = 0.0
    track_sq: float = 0.0
    track_n: int = 0
    first_running: float | None = None
    latency_ns: dict[str, list[int]] = field(default_factory=dict)
    """Per axis: simulated driver → CAN latency of each driver input (the design's, without transport)."""


class Cabin:
    """One cabin in lock-step (see the module docstring). :meth:`run` writes the recording; :meth:`summary`."""

    def __init__(self, o: CosimOptions, sink: McapSink | None = None) -> None:
        from services.traffic.scenario import check_network, load_scenario, network_path
        from services.traffic.world import World

        self.o = o
        self.sink = sink
        self.keys = CabinKeys(o.cabin)
        self.dt = 1.0 / o.vehicle_hz
        self.e_driver = o.every(o.driver_hz, "driver")
        self.e_traffic = o.every(o.traffic_hz, "traffic")
        self.e_vehicle = o.every(o.vehicle_publish_hz, "vehicle/state")
        cue_hz = o.cueing_hz or rates.cueing_hz(o.algorithm)
        self.e_cueing = o.every(cue_hz, "cueing")
        self.e_seat = o.every(o.seat_hz, "seat")
        self.e_sync = o.every(o.gateway.sync_hz, "SYNC")
        hp = load_haptics_params()
        cond = condition(o.condition) if o.condition else None
        limits = cond.limits if cond is not None else cabin_limits()
        self.rail_on = cond.rail if cond is not None else True
        sc = load_scenario(o.scenario)
        net = network_path(sc)
        check_network(sc, net)
        self.world = World(sc, net, seed=o.seed, step_s=1.0 / o.traffic_hz, cabins=(o.cabin,), lead_start="ego")
        try:
            road = self.road = road_message(self.world.road(), o.scenario)
            params = o.driver_params or driver_models.load_profile(o.profile)
            if o.cue_combination:
                params = dataclasses.replace(params, cue_combination=True)
            replay = read_replay(o.driver.removeprefix("replay:")) if o.driver.startswith("replay:") else None
            if replay is None and o.driver != "auto":
                raise ValueError(f"--driver must be auto or replay:FILE, got {o.driver!r}")
            self.driver = DriverRunner(params, 1.0 / o.driver_hz, seed=o.seed, replay=replay, cabin=o.cabin)
            if replay is None:
                self.driver.lane = lane_of(road)
            self.vehicle = VehicleRunner(load_vehicle_params(), dt=self.dt, automatic=True)
            self.vehicle.reset(road.spawn_x, road.spawn_y, road.spawn_yaw)
            # the seat renders the cueing's tilt where the condition moves it (issue 14)
            tilt = cond.seat if cond is not None else True
            arts = cond.artifacts if cond is not None else ()   # the paper's artifacts where the condition runs them
            self.cueing = CueingRunner(o.algorithm, limits, 1.0 / cue_hz, tilt=tilt,
                                       seat=seat_model(o.condition, "seat", 1.0 / cue_hz, tilt),
                                       anti_backlash="anti_backlash" in arts, pedal_onset="pedal_onset" in arts)
            self.seat = SeatRunner(seat_cueing.params_for("seat", o.condition, 1.0 / o.seat_hz),
                                   o.condition or "full")
            self.wheel = WheelLoop(HapticsRunner(hp), o.gateway.sync_hz)   # in the SYNC loop, as live
            self.chain = DriveChain(o.gateway, seed=o.seed, bus="lockstep")
        except BaseException:
            self.world.close()
            raise
        k = self.keys
        self.boxes = {key: _Box() for key in (k.driver_input, k.vehicle_state, k.platform_setpoint,
                                              k.seat_setpoint, k.haptics_torque, k.drives_state, WORLD_TRAFFIC)}
        self.f = Figures()
        self.t = 0.0
        self.wall_ns: dict[str, int] = dict.fromkeys(
            ("traffic", "driver", "vehicle", "cueing", "seat", "haptics", "gateway+drives", "record"), 0)
        """Wall time spent per part (``make bench``'s breakdown; never in the summary)."""

    # --- one tick ---

    def _emit(self, key: str, msg: Any) -> None:
        msg.stamp_ns = round(self.t * 1e9)
        self.boxes[key].put(msg, self.t)
        f = self.f
        f.counts[key] = f.counts.get(key, 0) + 1
        if self.sink is not None:
            t0 = time.perf_counter_ns()
            self.sink.write(key, messages.encode(msg), "application/json", msg.stamp_ns, msg.stamp_ns)
            self.wall_ns["record"] += time.perf_counter_ns() - t0   # counted in its part too

    def step(self, k: int) -> None:
        """Tick ``k`` ≥ 1 (simulated time k·dt)."""
        self.t = k * self.dt
        b, keys, f, w = self.boxes, self.keys, self.f, self.wall_ns
        clock = time.perf_counter_ns
        vs: VehicleState | None = b[keys.vehicle_state].msg
        t0 = clock()
        if k % self.e_traffic == 0:
            if vs is not None:
                self.world.set_ego(self.o.cabin, Pose(vs.x, vs.y, vs.yaw), vs.speed)
            snap = self.world.step()
            f.collisions += snap.collisions
            for e in snap.egos:
                if e.gap is not None and math.isfinite(e.gap):
                    f.min_gap = min(f.min_gap, e.gap)
            self._emit(WORLD_TRAFFIC, traffic_message(snap))
        t1 = clock()
        w["traffic"] += t1 - t0
        if k % self.e_driver == 0 and vs is not None:
            if self.driver.params.perception_coupling:
                self.driver.feel(b[keys.platform_setpoint].msg)
            if self.driver.params.cue_combination:     # the emulated platform's true motion: what the body feels
                rail, seat = self.chain.axes["rail"].state, self.chain.axes["seat"].state
                self.driver.feel_cabin(rail.acceleration, seat.position, seat.velocity, seat.acceleration)
            traffic: WorldTraffic | None = b[WORLD_TRAFFIC].msg
            self._emit(keys.driver_input, self.driver.command(vs, traffic))
        t0 = clock()
        w["driver"] += t0 - t1
        if k % self.e_vehicle == 0:
            # as the live node: a wake-up integrates e_vehicle 1 ms steps with the newest input, then publishes
            u: DriverInput | None = b[keys.driver_input].msg
            vs = self.vehicle.advance(u, self.e_vehicle)
            self._emit(keys.vehicle_state, vs)
        t1 = clock()
        w["vehicle"] += t1 - t0
        ax = vs.head_specific_force[0] if vs is not None else 0.0
        if k % self.e_cueing == 0 and vs is not None:
            if (di := b[keys.driver_input].msg) is not None:
                self.cueing.pedals(di.throttle, di.brake)     # the pedal onset's input, the newest driver/input
            sp = self.cueing.feed(vs.t, ax)
            if sp is not None:
                sp.input_stamp_ns = vs.input_stamp_ns
                self._emit(keys.platform_setpoint, sp)
        t0 = clock()
        w["cueing"] += t0 - t1
        if k % self.e_seat == 0 and vs is not None:
            psp: PlatformSetpoint | None = b[keys.platform_setpoint].msg
            a_rail = psp.acceleration if psp is not None and self.rail_on else 0.0
            tilt, tilt_rate = (psp.tilt, psp.tilt_rate) if psp is not None else (0.0, 0.0)
            ssp = self.seat.feed(vs.t, ax, a_rail, tilt, tilt_rate)     # the cueing's tilt, rendered by the seat
            if ssp is not None:
                ssp.input_stamp_ns = vs.input_stamp_ns
                self._emit(keys.seat_setpoint, ssp)
        t1 = clock()
        w["seat"] += t1 - t0
        t0 = clock()
        if k % self.e_sync == 0:
            self._gateway(k // self.e_sync)
        w["gateway+drives"] += clock() - t0

    def _gateway(self, cycle: int) -> None:
        b, keys, f, c = self.boxes, self.keys, self.f, self.chain
        sp: PlatformSetpoint | None = b[keys.platform_setpoint].msg
        ss: SeatSetpoint | None = b[keys.seat_setpoint].msg
        g = c.gateway
        vs: VehicleState | None = b[keys.vehicle_state].msg
        t0 = time.perf_counter_ns()
        wheel = self.wheel.cycle(g, vs, vs is not None, g.state_time())
        self.wall_ns["haptics"] += time.perf_counter_ns() - t0
        c.step({
            "rail": (b[keys.platform_setpoint].count, sp.t, sp.position, sp.velocity) if sp else (0, 0.0, None, 0.0),
            "seat": (b[keys.seat_setpoint].count, ss.t, ss.angle, ss.rate) if ss else (0, 0.0, None, 0.0),
            "wheel": wheel,
        }, {"rail": sp.input_stamp_ns if sp else 0, "seat": ss.input_stamp_ns if ss else 0,
            "wheel": self.wheel.last.input_stamp_ns if self.wheel.last is not None else 0})
        now_ns = round(self.t * 1e9)
        for axis, stamp in g.effects:
            f.latency_ns.setdefault(axis, []).append(now_ns - stamp)
        period = 1.0 / self.o.gateway.sync_hz
        f.mode_s[g.mode] = f.mode_s.get(g.mode, 0.0) + period
        if g.fault and (not f.faults or f.faults[-1] != g.fault):
            f.faults.append(g.fault)
        if g.mode == "running" and f.first_running is None:
            f.first_running = self.t
        rail = g.axes.get("rail")
        if rail is not None and rail.lim is not None:
            env = rail.env
            f.max_rail_abs = max(f.max_rail_abs, abs(env.position))
            f.max_rail_speed = max(f.max_rail_speed, abs(env.velocity))
            f.max_rail_accel = max(f.max_rail_accel, abs(env.acceleration))
            if g.mode == "running" and rail.est is not None and sp is not None and rail.inp.tau is not None:
                # the Kalman-filtered platform against the cueing's setpoint at the same simulation time
                ref = rail.inp.value_at(rail.inp.tau)
                f.track_sq += (rail.est.position - ref) ** 2
                f.track_n += 1
        seat = g.axes.get("seat")
        if seat is not None:
            f.max_seat_abs = max(f.max_seat_abs, abs(seat.env.position))
        if cycle % self.o.gateway.state_every == 0:
            self._emit(keys.drives_state, g.drives_state(g.state_time(), 0, 0))
            if self.wheel.last is not None:
                self._emit(keys.haptics_torque, self.wheel.last)

    # --- the run ---

    def viz(self) -> foxglove.Derive:
        """The Foxglove channels of this cabin's recording, the cabin model under its car's driver's head."""
        x, y, z = self.vehicle.params.body.head
        return foxglove.Derive(head=(float(x), float(y), float(z)))

    def log_handler(self) -> logging.Handler:
        """Writes the run's log records (INFO and above) into the recording as the live services publish theirs:
        on ``<service>/log`` (the service from the logger's name ``minisim.<service>``, else ``cosim``), stamped
        with simulated time."""
        cabin = self

        class _ToSink(logging.Handler):
            def emit(self, record: logging.LogRecord) -> None:
                if cabin.sink is None:
                    return
                svc = record.name.split(".")[1] if record.name.startswith("minisim.") else "cosim"
                try:
                    key = cabin.keys.log(svc)
                except ValueError:
                    key = cabin.keys.log("cosim")
                ns = round(cabin.t * 1e9)
                rec = messages.LogRecord(t=cabin.t, stamp_ns=ns, service=key.split("/")[2], level=record.levelno,
                                         name=record.name[:256], message=record.getMessage()[:4096],
                                         file=record.pathname[-256:], line=max(record.lineno, 0))
                cabin.sink.write(key, messages.encode(rec), "application/json", ns, ns)

        return _ToSink(logging.INFO)

    def run(self, progress: Callable[[float], None] | None = None) -> None:
        """Boot the drives, then tick until ``duration`` (``progress(t)`` every simulated second)."""
        logging.getLogger("canopen").setLevel(logging.WARNING)     # it logs every SDO transfer at INFO
        if self.sink is not None:       # the road, as the live recorder writes the traffic's answer
            self.sink.write(WORLD_ROAD, messages.encode(self.road), "application/json", 0, 0)
        self.chain.boot()
        n = round(self.o.duration / self.dt)
        every = round(1.0 / self.dt)
        for k in range(1, n + 1):
            self.step(k)
            self.f.ticks = k
            if progress is not None and k % every == 0:
                progress(self.t)

    def close(self) -> None:
        try:
            self.chain.close()
        finally:
            self.world.close()

    def summary(self) -> dict[str, Any]:
        """The run's figures (simulated time only: byte-identical for the same options)."""
        f, o = self.f, self.o
        dur = f.ticks * self.dt
        nominal = self.nominal_rates()
        channels = {}
        for key, n in sorted(f.counts.items()):
            rate = n / dur if dur > 0 else 0.0
            nom = nominal.get(key)
            channels[key] = {"messages": n, "rate_hz": round(rate, 3),
                             "nominal_hz": nom, "within_10pct": nom is not None and abs(rate - nom) <= 0.1 * nom}
        g = self.chain.gateway
        running_s = f.mode_s.get("running", 0.0)
        stayed = (f.first_running is not None and not f.faults
                  and running_s >= dur - f.first_running - 1.5 / o.gateway.sync_hz)
        lim = g.axes["rail"].lim if "rail" in g.axes else None
        hits = sum(a.end_stop_hits for a in self.chain.axes.values())
        inside = lim is None or (f.max_rail_abs <= max(lim.soft_max, -lim.soft_min) + 1e-9
                                 and f.max_rail_speed <= lim.velocity + 1e-6)
        reasons = ([] if stayed else [f"the gateway did not reach running and stay there (mode {g.mode})"]) + \
            [f"fault: {x}" for x in f.faults] + \
            ([f"{f.collisions} collision(s)"] if f.collisions else []) + \
            ([f"{hits} end-stop hit(s)"] if hits else []) + \
            ([] if inside else ["the rail left the envelope's limits"]) + \
            [f"{key}: {c['rate_hz']:g} Hz of {c['nominal_hz']:g} nominal" for key, c in channels.items()
             if c["nominal_hz"] and not c["within_10pct"]]
        ok = not reasons
        return {
            "ok": ok,
            "reasons": reasons,
            "options": {"scenario": o.scenario, "condition": o.condition, "algorithm": o.algorithm,
                        "driver": o.driver, "profile": o.profile, "cue_combination": o.cue_combination,
                        "duration_s": o.duration, "seed": o.seed,
                        "sync_hz": o.gateway.sync_hz, "cueing_hz": o.vehicle_hz / self.e_cueing,
                        "seat_hz": o.vehicle_hz / self.e_seat},
            "simulated_s": round(dur, 6),
            "gateway": {
                "mode": g.mode, "running_from_s": f.first_running, "stayed_running": stayed,
                "seconds_in_mode": {m: round(s, 6) for m, s in sorted(f.mode_s.items())},
                "faults": f.faults, "watchdog_trips": sum(int(a.env.watchdog_trips) for a in g.axes.values()),
                "sync_count": self.chain.master.sync_count, "syncs_lost": self.chain.drives.counters.syncs_lost,
                "end_stop_hits": hits,
            },
            "platform": {
                "rail_max_abs_m": round(f.max_rail_abs, 9), "rail_max_speed_mps": round(f.max_rail_speed, 9),
                "rail_max_accel_mps2": round(f.max_rail_accel, 9),
                "rail_soft_max_m": lim.soft_max if lim is not None else None, "inside_envelope": inside,
                "seat_max_abs_deg": round(math.degrees(f.max_seat_abs), 9),
                "rail_tracking_rms_m": round(math.sqrt(f.track_sq / f.track_n), 9) if f.track_n else None,
            },
            "driver_to_can_ms": {
                axis: {"p50": round(float(np.percentile(v, 50)) / 1e6, 6),
                       "p99": round(float(np.percentile(v, 99)) / 1e6, 6),
                       "max": round(max(v) / 1e6, 6), "samples": len(v)}
                for axis, v in sorted(f.latency_ns.items())},
            "traffic": {"collisions": f.collisions,
                        "min_gap_m": round(f.min_gap, 6) if math.isfinite(f.min_gap) else None},
            "channels": channels,
        }

    def nominal_rates(self) -> dict[str, float]:
        """Each channel's rate in a live run [Hz] (what the verdict compares with)."""
        o, k = self.o, self.keys
        cue_hz = o.vehicle_hz / self.e_cueing
        return {k.vehicle_state: o.vehicle_publish_hz, k.driver_input: o.driver_hz, WORLD_TRAFFIC: o.traffic_hz,
                k.platform_setpoint: cue_hz, k.seat_setpoint: o.vehicle_hz / self.e_seat,
                k.haptics_torque: o.gateway.sync_hz / o.gateway.state_every,
                k.drives_state: o.gateway.sync_hz / o.gateway.state_every}


def report_verdict(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary in the shape of ``up.json``'s verdict, for ``minisim report`` (services.launcher.report)."""
    g = summary["gateway"]
    return {"ok": summary["ok"], "reasons": summary["reasons"], "drive_chain": {
        "answered": True, "mode": g["mode"], "running_after_s": g["running_from_s"],
        "seconds_in_mode": g["seconds_in_mode"], "faults": g["faults"], "watchdog_trips": g["watchdog_trips"],
        "missed_syncs": g["syncs_lost"], "late_syncs": 0,
        "driver_to_can_ms": {f"{axis}_ms_{q}": v[q] for axis, v in summary["driver_to_can_ms"].items()
                             for q in ("p50", "p99")}}}


def write_summary(summary: dict[str, Any], path: str | Path) -> None:
    Path(path).write_bytes(msgspec.json.format(msgspec.json.encode(summary), indent=2) + b"\n")
