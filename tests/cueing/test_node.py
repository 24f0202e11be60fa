"""The cueing node: runner logic without Zenoh, then the real process over Zenoh on 127.0.0.1."""

from __future__ import annotations

import sys

import pytest

from services.common.bus import BusOptions, Node
from services.common.loop import RateLoop
from services.common.messages import PlatformSetpoint, VehicleState
from services.cueing.base import MotionLimits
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
    assert all(m.algorithm == "classical" for m in got)
