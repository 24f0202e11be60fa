"""Every service as its own process, each input key fuzzed over real Zenoh on 127.0.0.1 (random bytes and JSON,
valid and structurally near-valid messages, sane samples interleaved), then fed sane input again.

Asserted, per service: the process never dies; every sample it received on a fuzzed key is in its status as taken
or dropped (counted per sample received: count + dropped = sent), every payload the decoder refuses among the
dropped; what it publishes meanwhile stays within the cabin's limits; and after the fuzz it works again (its output
keeps coming while sane input arrives). Each service is an island of its own (it listens on a port of its own and
connects to nothing else), so the services do not feed each other.
"""

from __future__ import annotations

import math
import random
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common import messages
from services.common.bus import BusOptions, Node, query_one
from services.common.keys import WORLD_TRAFFIC
from services.common.loop import RateLoop
from services.common.messages import (
    AxisState,
    DriverInput,
    DrivesState,
    EStop,
    GatewayCommand,
    Message,
    PlatformSetpoint,
    SeatSetpoint,
    Status,
    VehicleState,
    WorldTraffic,
)
from tests.conftest import ROOT, child_env, free_port
from tests.fuzz.payloads import SUBSCRIBED, K, Putter, mutations, payload, valid

WAIT = 40.0
EXAMPLES = 6
RANDOM_PER_EXAMPLE = 20
MUTATIONS_PER_EXAMPLE = 150
SANE_EVERY = 10
FUTURE_S = 0.05          # services.gateway_can.gateway.GatewayOptions.future_tolerance


def _vehicle(k: int) -> VehicleState:
    return VehicleState(t=k * 0.004, x=10.0 + 0.05 * k, vx=12.0, head_specific_force=[0.5, 0.0, 9.81])


def _drives(k: int) -> DrivesState:
    axes = [AxisState(name=a, node_id=n, state="operation_enabled")
            for n, a in ((1, "rail"), (2, "seat"), (3, "wheel"))]
    return DrivesState(t=k * 0.004, mode="running", axes=axes)


@dataclass
class Case:
    service: str
    argv: list[str]
    inputs: dict[str, str]
    """Fuzzed key → the service whose source the samples carry (what a gateway's source lock expects)."""
    output: str
    sane: dict[str, Callable[[int], Message]]
    bounded: Callable[[Any], bool]
    """Whether one output message is within the cabin's limits."""
    future_checked: tuple[str, ...] = ()
    """Keys whose receiver drops samples stamped ahead of its clock (the gateway's setpoints)."""
    boot_s: float = 30.0
    violations: list[Any] = field(default_factory=list)


def _rail_seat_within(m: DrivesState) -> bool:
    rail = next((a for a in m.axes if a.name == "rail"), None)
    seat = next((a for a in m.axes if a.name == "seat"), None)
    return (rail is None or abs(rail.position) <= 0.55 + 0.005) and \
        (seat is None or abs(seat.position) <= math.radians(10.0) + 0.005)


CASES = [
    Case("vehicle", ["-m", "services.vehicle", "--road-timeout", "0.1"], {K.driver_input: "driver"},
         K.vehicle_state, {K.driver_input: lambda k: DriverInput(t=k * 0.01, throttle=0.1)},
         lambda m: abs(m.vx) < 100.0),
    Case("cueing", ["-m", "services.cueing", "--condition", "L-Off"], {K.vehicle_state: "vehicle"},
         K.platform_setpoint, {K.vehicle_state: _vehicle}, lambda m: abs(m.position) <= 0.6),
    Case("seat", ["-m", "services.seat", "--condition", "S-On"],
         {K.vehicle_state: "vehicle", K.platform_setpoint: "cueing"}, K.seat_setpoint,
         {K.vehicle_state: _vehicle, K.platform_setpoint: lambda k: PlatformSetpoint(t=k * 0.004)},
         lambda m: abs(m.angle) <= math.radians(12.0)),
    Case("haptics", ["-m", "services.haptics"], {K.vehicle_state: "vehicle", K.drives_state: "gateway_can"},
         K.haptics_torque, {K.vehicle_state: _vehicle, K.drives_state: _drives}, lambda m: abs(m.torque) <= 10.0),
    Case("driver", ["-m", "services.driver", "--road-timeout", "0.1"],
         {K.vehicle_state: "vehicle", WORLD_TRAFFIC: "traffic"}, K.driver_input,
         {K.vehicle_state: _vehicle, WORLD_TRAFFIC: lambda k: WorldTraffic(t=k * 0.01)},
         lambda m: abs(m.steer) <= 20.0),
    Case("traffic", ["-m", "services.traffic"], {K.vehicle_state: "vehicle"}, WORLD_TRAFFIC,
         {K.vehicle_state: _vehicle}, lambda m: len(m.vehicles) < 10_000, boot_s=60.0),
    Case("gateway_can", ["-m", "services.gateway_can", "--emulate-drives", "--haptics"],
         {K.platform_setpoint: "cueing", K.seat_setpoint: "seat", K.vehicle_state: "vehicle", K.estop: "operator",
          K.gateway_command: "operator"}, K.drives_state,
         {K.platform_setpoint: lambda k: PlatformSetpoint(t=k * 0.004, position=0.01),
          K.seat_setpoint: lambda k: SeatSetpoint(t=k * 0.004), K.vehicle_state: _vehicle,
          K.estop: lambda k: EStop(active=False, sender="operator"),
          K.gateway_command: lambda k: GatewayCommand(command="hold", seq=1 + k, sender="operator")},
         _rail_seat_within, future_checked=(K.platform_setpoint, K.seat_setpoint, K.vehicle_state)),
]


def _key_stats(st_: Status, key: str) -> tuple[int, int]:
    """(valid samples received, malformed samples received) of the service's subscriptions on ``key``."""
    ks = [k for k in st_.keys if k.key == key and k.direction == "sub"]
    return sum(k.count for k in ks), sum(k.dropped - k.rejected for k in ks)


def _rejected(st_: Status, key: str) -> int:
    return sum(k.rejected for k in st_.keys if k.key == key and k.direction == "sub")


def _ok(payload_: bytes, cls: type[Message], future: bool) -> bool:
    try:
        m = messages.decode(payload_, cls)
    except messages.DecodeError:
        return False
    return not future or m.stamp_ns <= time.time_ns() + int(FUTURE_S * 1e9)


@pytest.mark.parametrize("case", CASES, ids=[c.service for c in CASES])
def test_a_service_fuzzed_on_every_input_never_dies_counts_every_sample_and_works_again(
        case: Case, tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / f"{case.service}.log"
    with log.open("wb") as err:     # a file, not a pipe: a service that logs much must never block on it
        proc = subprocess.Popen([sys.executable, *case.argv, "--listen", ep, "--connect", "tcp/127.0.0.1:1"],
                                env=child_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    putters: dict[str, Putter] = {}
    try:
        with Node("fuzz_probe", BusOptions(connect=(ep,), listen=("tcp/127.0.0.1:0",))) as probe:
            out_cls = SUBSCRIBED[case.output]
            outputs = [0]
            got_output = threading.Event()

            def on_output(m: Any) -> None:
                outputs[0] += 1
                got_output.set()
                if not case.bounded(m) and len(case.violations) < 20:
                    case.violations.append(m)

            probe.subscriber(case.output, out_cls, on_output)
            st0 = query_one(probe.session, probe.keys.status(case.service), Status, case.boot_s)
            assert st0 is not None, f"{case.service} did not come up: {_stderr(proc, log)}"
            for key, src in case.inputs.items():
                putters[key] = Putter(key, ep, f"{src}/fuzz")
            sane_k = [0]

            def sane(key: str) -> bytes:
                sane_k[0] += 1
                return msgspec.json.encode(case.sane[key](sane_k[0]))

            # routes first: one sane sample per input at a time, until the service has counted it (a sample put
            # before Zenoh knows the route is dropped at once, never delivered later: the counts below stay exact)
            base: dict[str, int] = {}
            deadline = time.monotonic() + WAIT
            for key, pt in putters.items():
                while key not in base:
                    assert time.monotonic() < deadline, f"no route to {case.service} for {key}"
                    pt.put(sane(key))
                    pt.flush()
                    end = time.monotonic() + 3.0
                    while time.monotonic() < end:
                        st_ = query_one(probe.session, probe.keys.status(case.service), Status, 2.0)
                        if st_ is not None and sum(_key_stats(st_, key)) > 0:
                            base[key] = sum(_key_stats(st_, key))
                            break
            sent = {k: 0 for k in putters}
            bad = {k: 0 for k in putters}

            def fuzzer(key: str, pt: Putter) -> Callable[[], None]:
                cls = SUBSCRIBED[key]
                future = key in case.future_checked

                @settings(max_examples=EXAMPLES, deadline=None, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                 HealthCheck.large_base_example])
                @given(st.lists(payload(cls), min_size=RANDOM_PER_EXAMPLE, max_size=RANDOM_PER_EXAMPLE),
                       valid(cls), st.randoms(use_true_random=False))
                def fuzz(batch: list[bytes], msg: Message, rnd: random.Random) -> None:
                    near = mutations(msg)
                    rnd.shuffle(near)
                    mixed = batch + near[:MUTATIONS_PER_EXAMPLE]
                    rnd.shuffle(mixed)
                    for i, p in enumerate(mixed):
                        if i % SANE_EVERY == 0:
                            p = sane(key)
                        pt.put(p)
                        sent[key] += 1
                        bad[key] += not _ok(p, cls, future)
                    pt.flush()

                return fuzz

            for key, pt in putters.items():
                fuzzer(key, pt)()

            # every sample received is counted, as taken or dropped, and every refused one among the dropped
            deadline = time.monotonic() + WAIT
            while True:
                st_ = query_one(probe.session, probe.keys.status(case.service), Status, 2.0)
                counted = {k: sum(_key_stats(st_, k)) - base[k] for k in putters} if st_ is not None else {}
                if counted == sent or time.monotonic() > deadline:
                    break
            assert st_ is not None and proc.poll() is None, _stderr(proc, log)
            assert counted == sent, (counted, sent)
            rejected = {}
            for k in putters:
                malformed = _key_stats(st_, k)[1] - _key_stats(st0, k)[1]
                assert malformed == bad[k], (k, bad[k], malformed)     # every refused one counted, none else
                rejected[k] = _rejected(st_, k) - _rejected(st0, k)
                assert bad[k] > 0.4 * sent[k], (k, bad[k], sent[k])

            # and it works again: sane input, and its output keeps coming
            n0 = outputs[0]
            loop = RateLoop(250.0, spin_us=0.0)
            deadline = time.monotonic() + WAIT
            while outputs[0] - n0 < 50 and time.monotonic() < deadline:
                loop.wait()
                for key, pt in putters.items():
                    if key != K.gateway_command:
                        pt.put(sane(key))
                        pt.flush()
            assert outputs[0] - n0 >= 50, f"{case.service} stopped publishing after the fuzz: {_stderr(proc, log)}"
            assert proc.poll() is None, _stderr(proc, log)
            assert not case.violations, case.violations[:3]
            print(f"{case.service}: {sum(sent.values())} payloads ({sum(bad.values())} refused at decode, "
                  f"{sum(rejected.values())} valid ones refused by its core) on {len(sent)} keys; alive, output "
                  "within limits")
    finally:
        for pt in putters.values():
            pt.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _stderr(proc: subprocess.Popen[bytes], log: Path) -> str:
    state = "still running" if proc.poll() is None else f"exit {proc.returncode}"
    return f"({state}) " + log.read_text(errors="replace")[-3000:]
