"""Foxglove channels derived from minisim's messages: frames, scene, log (pure, deterministic)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import fastjsonschema
import numpy as np
import pytest

from services.common import foxglove, messages
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC, CabinKeys
from services.common.messages import encode
from services.common.record import McapSink, read_messages
from tests.common.test_viewer_schemas import viewer_fields

K = CabinKeys("cab0")
MS = 1_000_000


def _rotate(q: dict[str, float], v: tuple[float, float, float]) -> np.ndarray:
    """v rotated by the unit quaternion q (q v q*)."""
    w, u = q["w"], np.array([q["x"], q["y"], q["z"]])
    vv = np.asarray(v, dtype=float)
    return np.asarray(vv + 2 * w * np.cross(u, vv) + 2 * np.cross(u, np.cross(u, vv)))


def test_quaternion_turns_the_body_axes_as_iso_8855_says() -> None:
    assert np.allclose(_rotate(foxglove.quaternion(yaw=math.pi / 2), (1, 0, 0)), (0, 1, 0))    # heading north
    assert np.allclose(_rotate(foxglove.quaternion(pitch=0.1), (1, 0, 0)), (math.cos(0.1), 0, -math.sin(0.1)))
    assert np.allclose(_rotate(foxglove.quaternion(roll=0.1), (0, -1, 0)), (0, -math.cos(0.1), -math.sin(0.1)))
    q = foxglove.quaternion(0.7, -0.2, 0.3)
    assert math.isclose(sum(c * c for c in q.values()), 1.0)


def _drive(d: foxglove.Derive, seconds: float = 1.0, drives: bool = True) -> list[foxglove.Derived]:
    out: list[foxglove.Derived] = []
    for i in range(round(seconds * 250)):
        ns = 1_000 * MS + i * 4 * MS
        t = i / 250
        vs = messages.VehicleState(t=t, x=10.0 + 5 * t, y=2.0, yaw=0.5, speed=5.0)
        out += d.feed(K.vehicle_state, encode(vs), ns)
        out += d.feed(K.platform_setpoint, encode(messages.PlatformSetpoint(t=t, position=0.05)), ns)
        out += d.feed(K.seat_setpoint, encode(messages.SeatSetpoint(t=t, angle=0.02)), ns)
        if drives:
            ds = messages.DrivesState(t=t, mode="running", axes=[messages.AxisState(name="rail", position=0.04),
                                                                 messages.AxisState(name="seat", position=0.03)])
            out += d.feed(K.drives_state, encode(ds), ns + MS)
    return out


def test_the_cabin_chain_of_frames_at_50_hz() -> None:
    out = _drive(foxglove.Derive(head=(-0.25, 0.37, 0.62)))
    tf = [m.message for m in out if m.topic == "viz/cab0/tf"]
    by_child: dict[str, list[dict[str, Any]]] = {}
    for m in tf:
        by_child.setdefault(m["child_frame_id"], []).append(m)
    assert {c: by_child[c][0]["parent_frame_id"] for c in by_child} == {
        "cab0/ego": "world", "cab0/cabin": "cab0/ego", "cab0/rail": "cab0/cabin", "cab0/seat": "cab0/rail"}
    assert len(by_child["cab0/ego"]) == 50                       # 1 s of 250 Hz decimated to 50 Hz
    assert len(by_child["cab0/cabin"]) == 1                      # the fixed link, once: under the driver's head
    assert by_child["cab0/cabin"][0]["translation"] == {"x": -0.25, "y": 0.37, "z": 0.0}
    last = by_child["cab0/ego"][-1]
    assert last["translation"]["x"] == pytest.approx(10 + 5 * 0.98, abs=1e-9)
    assert _rotate(last["rotation"], (1, 0, 0)) == pytest.approx((math.cos(0.5), math.sin(0.5), 0))
    # the platform follows drives/state (the actual motion), not the setpoints
    rail = by_child["cab0/rail"][-1]
    assert rail["translation"]["x"] == 0.04
    seat = by_child["cab0/seat"][-1]["rotation"]
    assert _rotate(seat, (1, 0, 0))[2] == pytest.approx(math.sin(0.03))      # tilted back: the nose comes up
    stamps = [m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] for m in by_child["cab0/ego"]]
    assert np.all(np.diff(stamps) >= foxglove.TF_PERIOD_NS)


def test_without_a_gateway_the_platform_shows_the_setpoints() -> None:
    out = _drive(foxglove.Derive(), drives=False)
    rails = [m.message for m in out if m.message.get("child_frame_id") == "cab0/rail"]
    seats = [m.message for m in out if m.message.get("child_frame_id") == "cab0/seat"]
    assert rails[-1]["translation"]["x"] == 0.05
    assert _rotate(seats[-1]["rotation"], (1, 0, 0))[2] == pytest.approx(math.sin(0.02))
    assert len(rails) > 40 and len(seats) > 40                 # both setpoints drawn, neither starves the other


def _traffic(ns: int, brake: bool = False) -> bytes:
    return encode(messages.WorldTraffic(
        vehicles=[messages.TrafficVehicle(id="ego0", x=1.0, y=2.0, yaw=0.1, length=4.5, width=1.8),
                  messages.TrafficVehicle(id="lead", x=30.0, y=2.0, brake_light=brake, speed=10.0)],
        egos=[messages.EgoHeadway(cabin="cab0", vehicle_id="ego0", leader_id="lead", gap=24.0)]))


def test_traffic_and_road_become_scene_entities() -> None:
    d = foxglove.Derive()
    road = messages.RoadGeometry(lanes=[messages.LaneShape(id="A_0", width=3.2, xs=[0.0, 100.0], ys=[0.0, 0.0]),
                                        messages.LaneShape(id="A_1", width=3.5, xs=[0.0], ys=[3.2]),
                                        messages.LaneShape(id="A_2", xs=[0.0, 1.0, 2.0], ys=[3.2, 3.2])])
    (r,) = d.feed(WORLD_ROAD, encode(road), 0)
    assert d.feed(WORLD_ROAD, encode(road), 1) == []              # written once
    (lane,) = r.message["entities"]                # a lane of one point, or with unpaired coordinates, has no line
    assert lane["id"] == "lane/A_0" and lane["lines"][0]["thickness"] == 3.2 and lane["lifetime"] == {"sec": 0,
                                                                                                    "nsec": 0}
    scenes = [m for i in range(100) for m in d.feed(WORLD_TRAFFIC, _traffic(i * 10 * MS, brake=i > 50), i * 10 * MS)]
    assert len(scenes) == 10                                      # 100 Hz → 10 Hz
    ents = {e["id"]: e for e in scenes[-1].message["entities"]}
    assert set(ents) == {"vehicle/ego0", "vehicle/lead"}
    ego, lead = ents["vehicle/ego0"]["cubes"][0], ents["vehicle/lead"]["cubes"][0]
    assert ego["color"]["b"] > ego["color"]["r"] and lead["color"]["r"] > lead["color"]["g"]   # blue ego, braking red
    assert ego["size"] == {"x": 4.5, "y": 1.8, "z": 1.5} and ego["pose"]["position"]["x"] == 1.0
    assert ents["vehicle/lead"]["lifetime"] == foxglove.stamp(foxglove.VEHICLE_LIFETIME_NS)
    assert "36 km/h" in ents["vehicle/lead"]["texts"][0]["text"]


def test_log_records_keep_their_level_and_service() -> None:
    d = foxglove.Derive()
    rec = messages.LogRecord(service="gateway_can", level=30, name="minisim.gateway_can", message="late SYNC",
                             file="node.py", line=12)
    (m,) = d.feed(K.log("gateway_can"), encode(rec), 5 * MS)
    assert m.topic == "viz/log" and m.message["level"] == 3 and m.message["name"] == "gateway_can"
    assert [foxglove.log_message(0, messages.LogRecord(level=lv))["level"] for lv in (10, 20, 40, 50)] == [1, 2, 4, 5]


def test_malformed_payloads_are_counted_not_raised() -> None:
    d = foxglove.Derive()
    assert d.feed(K.vehicle_state, b"{not json", 0) == [] and d.feed(WORLD_TRAFFIC, b"[]", 0) == []
    assert d.malformed == 2


def _all_derived() -> list[foxglove.Derived]:
    d = foxglove.Derive()
    road = messages.RoadGeometry(lanes=[messages.LaneShape(id="A_0", xs=[0.0, 50.0], ys=[0.0, 1.0])])
    out = d.feed(WORLD_ROAD, encode(road), 0) + _drive(d, 0.2)
    out += d.feed(WORLD_TRAFFIC, _traffic(0), 0)
    out += d.feed(K.log("vehicle"), encode(messages.LogRecord(service="vehicle", message="hi")), 0)
    return out


@pytest.mark.parametrize("name", sorted(foxglove.SCHEMAS))
def test_our_foxglove_schemas_open_in_the_viewers_and_describe_what_we_write(name: str) -> None:
    viewer_fields(foxglove.SCHEMAS[name])
    check = fastjsonschema.compile(foxglove.SCHEMAS[name])
    written = [m for m in _all_derived() if m.schema == name]
    assert written
    for m in written:
        check(json.loads(foxglove.encode(m)))


def test_the_recording_carries_the_derived_channels(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    sink = McapSink(path, derive=foxglove.Derive())
    for i in range(50):
        sink.write(K.vehicle_state, encode(messages.VehicleState(t=i / 250, stamp_ns=i * 4 * MS)), "application/json",
                   i * 4 * MS)
    sink.finish()
    got: dict[tuple[str, str], int] = {}
    for r in read_messages(path):
        got[(r.topic, r.schema_name)] = got.get((r.topic, r.schema_name), 0) + 1
    assert got[(K.vehicle_state, "minisim.VehicleState")] == 50
    assert got[("viz/cab0/tf", "foxglove.FrameTransform")] == 10 + 3     # a pose per 20 ms; cabin, rail, seat
    assert got[("viz/world/scene", "foxglove.SceneUpdate")] == 1          # the cabin model
    assert sink.counts["viz/cab0/tf"].messages == 13
