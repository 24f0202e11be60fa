"""The cueing node: runner logic without Zenoh, then the real process over Zenoh on 127.0.0.1."""

from __future__ import annotations

import sys

import pytest

from services.common.bus import BusOptions, Node
from services.common.loop import RateLoop
from services.common.messages import PlatformSetpoint, VehicleState
from services.cueing.__main__ import tilt_default
from services.cueing.base import MotionLimits, condition
from services.cueing.cabin import seat_model
from services.cueing.node import CueingRunner
from tests.conftest import Proc, collect, free_port

WAIT = 20.0


def test_runner_steps_once_per_dt_and_decimates_faster_input() -> None:
    r = CueingRunner("classical", MotionLimits(), dt=0.01)
    out = [r.feed(k * 0.001, 1.0) for k in range(1000)]     # 1 kHz vehicle into a 100 Hz algorithm
    published = [o for o in out if o is not None]
    assert len(published) == pytest.approx(100, abs=1) and r.steps == len(published)
    # a gap of 5 dt is caught up with 5 steps, on the vehicle's clock
    before = r.steps
    assert r.feed(1.049, 1.0) is not None
    assert r.steps - before == 5


def test_tilt_is_on_where_the_condition_moves_the_seat_unless_told() -> None:
    assert tilt_default(None, None) and tilt_default("S-On", None) and tilt_default("W-On", None)
    assert not tilt_default("L-Off", None) and not tilt_default("W-Off", None)
    assert not tilt_default("S-On", False) and tilt_default("L-Off", True)


def test_node_turns_vehicle_states_into_setpoints(procs: list[Proc]) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = Proc([sys.executable, "-m", "services.cueing", "--listen", ep, "--connect", "tcp/127.0.0.1:1",
              "--condition", "L-Off", "--rate", "100"])
    procs.append(p)
    with Node("test", BusOptions(connect=(ep,))) as node:
        got, done = collect(node, node.keys.platform_setpoint, PlatformSetpoint, 150)
        pub = node.publisher(node.keys.vehicle_state, VehicleState, block=True)
        assert pub.wait_for_subscribers(WAIT), p.p.stderr.read().decode() if p.p.poll() is not None else ""
        loop = RateLoop(200.0)   # pacing only: simulated time runs at 0.01 s per sample, twice real time
        k = 0
        t0 = None
        while not done.is_set() and k < 20_000:
            loop.wait()
            if t0 is None and got:   # the pipeline is up (first setpoint back): the scenario starts now
                t0 = k
                got.clear()
            kk = k - t0 if t0 is not None else -1
            ax = -3.0 if 50 <= kk < 150 else 0.0           # a braking pulse
            pub.put(VehicleState(t=k * 0.01, head_specific_force=[ax, 0.0, 9.81]))
            k += 1
        print("pipeline up after", t0)
        assert done.is_set(), f"{len(got)} setpoints"
    assert t0 is not None
    brake = [m for m in got if 0.6 <= m.t - t0 * 0.01 <= 1.4]
    assert brake and min(m.acceleration for m in brake) < -0.5          # the onset is cued, with its sign
    assert all(abs(m.position) <= 0.30 + 1e-9 for m in got)             # L-Off limits in force
    assert all(m.tilt == 0.0 for m in got)                              # no seat in L-Off: no tilt
    assert all(m.algorithm == "classical" for m in got)


@pytest.mark.parametrize("service,out_key", [("cueing", "platform_setpoint"), ("seat", "seat_setpoint")])
def test_hostile_vehicle_states_are_dropped_and_counted_and_the_node_keeps_working(
        procs: list[Proc], service: str, out_key: str) -> None:
    """Issue 13, hole 3: ``{"t": 1e308}`` on vehicle/state once killed cueing and seat (OverflowError). Now it is
    refused at decode (every float of a message is bounded), counted, and the next valid sample is stepped."""
    from services.common.bus import query_status
    from services.common.messages import SeatSetpoint

    ep = f"tcp/127.0.0.1:{free_port()}"
    p = Proc([sys.executable, "-m", f"services.{service}", "--listen", ep, "--connect", "tcp/127.0.0.1:1"])
    procs.append(p)
    cls = PlatformSetpoint if service == "cueing" else SeatSetpoint
    with Node("test", BusOptions(connect=(ep,))) as node:
        got, _ = collect(node, getattr(node.keys, out_key), cls, 1)
        pub = node.publisher(node.keys.vehicle_state, VehicleState, block=True)
        assert pub.wait_for_subscribers(WAIT)
        key = node.keys.vehicle_state
        hostile = [b'{"t": 1e308}', b'{"t": 1.0, "head_specific_force": [1e300, 0, 9.8]}', b'{"t": "x"}',
                   b"\xff\xfe", b'{"t": -1e308, "speed": 1e308}']
        loop = RateLoop(250.0)      # pacing only
        k = 0
        sent_bad = 0
        while k < 2000 and (len(got) < 200 or sent_bad < 50):
            loop.wait()
            if k % 5 == 4:
                node.session.put(key, hostile[(k // 5) % len(hostile)])
                sent_bad += 1
            else:
                pub.put(VehicleState(t=k * 0.004, head_specific_force=[0.5, 0.0, 9.81]))
            k += 1
        assert p.p.poll() is None, p.p.stderr.read().decode()      # alive
        assert len(got) >= 200 and sent_bad >= 50
        status = next(s for s in query_status(node.session, node.keys.status(service), 5.0)
                      if not isinstance(s, str))
        vs = next(ks for ks in status.keys if ks.key == key and ks.direction == "sub")
        assert vs.dropped >= 1 and vs.count >= 200


def test_the_node_gives_mpc_the_seat_part_that_renders_its_tilt() -> None:
    """``--part`` names the seat part (as minisim-seat --part): its bust and limits are MPC's seat model."""
    back = seat_model("S-On", "back", 0.01, True)
    seat = seat_model(None, "seat", 0.01, True)
    assert back is not None and seat is not None
    assert back.part == "back" and seat.part == "seat" and back.bust != seat.bust
    assert seat_model("S-On", "back", 0.01, False) is None
    runner = CueingRunner("mpc", condition("S-On").limits, 0.01, tilt=True, seat=back)
    assert runner._p.seat == back
