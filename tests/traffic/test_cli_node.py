"""``minisim traffic road | simulate`` and the traffic node with the vehicle node over Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from services.common.bus import BusOptions, Node, open_router
from services.common.keys import WORLD_TRAFFIC
from services.common.messages import VehicleState, WorldTraffic
from tests.conftest import ROOT, Proc, child_env, free_port, minisim_cmd

WAIT = 40.0
SUMMARY_KEYS = {"vehicles", "duration_s", "mean_headway_time_s", "sd_headway_time_s", "var_deceleration",
                "min_ttc_s", "collisions", "lead_min_speed_mps", "lead_max_decel_mps2"}


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    """As a user runs it: one process per command (libsumo holds one SUMO per process)."""
    return subprocess.run(minisim_cmd("traffic", *args), capture_output=True, text=True, timeout=300,
                          env=child_env(), cwd=ROOT)


def test_road_json_and_simulate(tmp_path: Path) -> None:
    res = cli("road", "--scenario", "platoon", "--json", "--cache", str(tmp_path))
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    spawn = next(ln for ln in doc["lanes"] if ln["id"] == doc["spawn_lane"])
    assert len(spawn["xs"]) >= 2 and spawn["width"] > 2.5
    assert min(spawn["xs"]) <= doc["spawn_x"] <= max(spawn["xs"])       # the spawn pose is on its lane
    out, summ, png = tmp_path / "o.csv", tmp_path / "s.json", tmp_path / "s.png"
    res = cli("simulate", "--scenario", "platoon", "--duration", "30", "--cache", str(tmp_path),
              "--output", str(out), "--summary", str(summ), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    s = json.loads(summ.read_text())
    assert set(s) == SUMMARY_KEYS and s["collisions"] == 0 and 0.5 < s["mean_headway_time_s"] < 5
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "ego_x", "ego_y"] and len(out.read_text().splitlines()) > 2000  # 100 Hz
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_bad_scenario_exits_2(tmp_path: Path) -> None:
    res = cli("road", "--scenario", "no_such_scenario")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "config/scenarios/platoon.toml").read_text().replace('lane = "A0B0_1"',
                                                                               'lane = "nowhere_7"'))
    res = cli("road", "--scenario", str(bad), "--cache", str(tmp_path))
    assert res.returncode == 2 and "ego.lane" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_traffic_and_vehicle_nodes_share_the_world(procs: list[Proc], tmp_path: Path) -> None:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router((router_ep,))
    try:
        bus = ["--connect", router_ep]
        procs.append(Proc([sys.executable, "-m", "services.traffic", "--cache", str(tmp_path), *bus]))
        with Node("test", BusOptions(connect=(router_ep,))) as node:
            world: list[WorldTraffic] = []
            got = threading.Event()

            def on_world(m: WorldTraffic) -> None:
                world.append(m)
                got.set()

            node.subscriber(WORLD_TRAFFIC, WorldTraffic, on_world)
            assert got.wait(WAIT), "no world/traffic"
            # the vehicle spawns where the scenario says (it asks the traffic node's road)
            procs.append(Proc([sys.executable, "-m", "services.vehicle", "--initial-speed", "10", *bus]))
            states: list[VehicleState] = []
            node.subscriber(node.keys.vehicle_state, VehicleState, states.append)
            moved = threading.Event()

            def check(m: WorldTraffic) -> None:
                if states and m.t > 3.0:
                    moved.set()

            node.subscriber(WORLD_TRAFFIC, WorldTraffic, check)
            assert moved.wait(WAIT)
        vs = states[-1]
        ego = next(v for v in world[-1].vehicles if v.id == "ego_cab0")
        # SUMO sees the ego where the vehicle is: within what 10 m/s covers in a few steps of latency
        assert math.hypot(ego.x - vs.x, ego.y - vs.y) < 1.5
        assert states[0].x == pytest.approx(98.2, abs=1.0)            # spawned at the scenario's spawn
        assert world[-1].egos[0].leader_id.startswith("lead")
    finally:
        router.close()


def test_undefined_headways_are_published_as_null() -> None:
    """At standstill SUMO's gap/speed would be infinite: the message carries null (a run of `make run` once
    stopped the traffic node with 'time_headway must be finite' when the ego had stopped behind the lead)."""
    from services.traffic.convert import traffic_message
    from services.traffic.world import EgoInfo, Snapshot

    snap = Snapshot(t=1.0, vehicles=(), collisions=0,
                    egos=(EgoInfo(cabin="cab0", vehicle_id="ego_cab0", leader_id="lead_2", gap=2.5,
                                  time_headway=math.inf, ttc=math.nan),))
    msg = traffic_message(snap)
    assert msg.egos[0].gap == 2.5 and msg.egos[0].time_headway is None and msg.egos[0].ttc is None


def test_the_node_survives_a_failing_step(listen_opts: BusOptions) -> None:
    """A step that raises is counted and the world goes on publishing (a fake world, no SUMO)."""
    from services.traffic.coupling import Pose
    from services.traffic.node import run_node
    from services.traffic.world import Road, Snapshot

    class FlakyWorld:
        errors = 0

        def __init__(self, node: Node) -> None:
            self.n = 0
            self.node = node

        def road(self) -> Road:
            return Road(lanes=(), spawn=Pose(0.0, 0.0, 0.0), spawn_lane="")

        def set_ego(self, cabin: str, pose: Pose, speed: float) -> None:
            pass

        def step(self) -> Snapshot:
            self.n += 1
            if self.n == 3:
                raise RuntimeError("SUMO hiccup")
            if self.n == 8:
                self.node.stop_event.set()
            return Snapshot(t=self.n * 0.01, vehicles=(), egos=(), collisions=0)

    with Node("traffic", listen_opts) as node:
        world = FlakyWorld(node)
        assert run_node(node, world, ["cab0"], "fake", 1000.0, 0.5) == 0
        assert world.n == 8
        assert "SUMO hiccup" in node.last_error
        assert node.status().extra["step_errors"] == 1
