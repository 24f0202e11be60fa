"""The page's frames and the desk's input, without I/O (services/audio_visual/view.py)."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.audio_visual.view import InputError, ViewState, driver_input, projector_views, state_frame
from services.common.messages import (
    DriverInput,
    EgoHeadway,
    LaneShape,
    RoadGeometry,
    TrafficVehicle,
    VehicleState,
    WorldTraffic,
)


def _traffic(brake: bool = False) -> WorldTraffic:
    return WorldTraffic(t=2.0, vehicles=[
        TrafficVehicle(id="ego_cab0", x=0.0, y=0.0, speed=20.0),
        TrafficVehicle(id="lead", x=25.0, y=0.0, speed=18.0, brake_light=brake),
    ], egos=[EgoHeadway(cabin="cab0", vehicle_id="ego_cab0", leader_id="lead", gap=20.5, time_headway=1.025),
             EgoHeadway(cabin="cab1", vehicle_id="ego_cab1", time_headway=3.0)])


def test_the_state_frame_carries_the_dashboard_in_display_units_and_every_vehicle() -> None:
    v = VehicleState(t=2.004, x=1.0, y=2.0, yaw=0.1, pitch=0.02, roll=-0.01, speed=20.0, engine_rpm=2400.0, gear=3)
    f = state_frame(v, _traffic(brake=True), 0.4, "cab0", "S-On", 7)
    assert f["dash"] == {"speed_kmh": pytest.approx(72.0), "rpm": 2400.0, "gear": 3, "time_headway_s": 1.025,
                         "condition": "S-On"}
    assert f["ego"]["pitch"] == 0.02 and f["ego"]["throttle"] == 0.4 and f["ego_id"] == "ego_cab0"
    assert [(x["id"], x["brake_light"]) for x in f["vehicles"]] == [("ego_cab0", False), ("lead", True)]
    assert f["seq"] == 7 and f["t"] == 2.004
    # the other cabin's ego and headway are its own
    assert state_frame(None, _traffic(), 0.0, "cab1", "", 0)["dash"]["time_headway_s"] == 3.0


def test_frames_are_encoded_once_per_new_sample_and_only_when_there_is_something() -> None:
    view = ViewState(condition="W-On")
    assert view.state() == (0, None) and view.road() == (0, None)
    view.on_vehicle(VehicleState(t=0.1, speed=10.0))
    seq, a = view.state()
    seq2, b = view.state()
    assert seq == seq2 == 1 and a is b                     # one encoding for every browser
    view.on_traffic(_traffic())
    seq3, c = view.state()
    assert seq3 == 2 and c is not None and json.loads(c)["vehicles"]
    view.on_road(RoadGeometry(scenario="platoon", lanes=[LaneShape(id="e_0", xs=[0.0, 100.0], ys=[0.0, 0.0])]))
    rseq, road = view.road()
    assert rseq == 1 and road is not None and json.loads(road)["lanes"][0]["xs"] == [0.0, 100.0]
    hello = json.loads(view.hello())
    assert hello["type"] == "hello" and set(hello["views"]) == {"left", "center", "right"}
    assert hello["views"]["left"]["yaw_deg"] > 0 > hello["views"]["right"]["yaw_deg"]


def test_the_three_screens_turn_by_the_side_yaw_and_share_the_field_of_view() -> None:
    v = projector_views(60.0, 40.0)
    assert [(k, x.yaw_deg, x.fov_deg) for k, x in v.items()] == [("left", 60.0, 40.0), ("center", 0.0, 40.0),
                                                                  ("right", -60.0, 40.0)]
    hello = json.loads(ViewState(views=v).hello())
    assert hello["views"]["right"] == {"yaw_deg": -60.0, "fov_deg": 40.0}
    for bad in ((math.nan, 50.0), (200.0, 50.0), (50.0, 0.0), (50.0, 180.0)):
        with pytest.raises(ValueError):
            projector_views(*bad)


def test_a_desk_input_becomes_a_driver_input_from_the_browser() -> None:
    msg = driver_input(json.dumps({"type": "input", "throttle": 0.5, "brake": 0.0, "clutch": 0.0, "gear": 2,
                                   "steer": -0.3}), 1.5)
    assert msg == DriverInput(t=1.5, throttle=0.5, brake=0.0, clutch=0.0, gear=2, steer=-0.3, source="browser")


@pytest.mark.parametrize(("text", "why"), [
    ("{", "not JSON"), ("[]", "type 'input'"), ('{"type": "hello"}', "type 'input'"),
    ('{"type": "input", "throttle": 1.5}', "throttle"), ('{"type": "input", "brake": -0.1}', "brake"),
    ('{"type": "input", "throttle": true}', "throttle"), ('{"type": "input", "steer": 1e9}', "steer"),
    ('{"type": "input", "gear": 9}', "gear"), ('{"type": "input", "gear": 1.5}', "gear"),
    ('{"type": "input", "throttle": NaN}', "throttle"),
])
def test_a_bad_desk_input_is_refused_with_its_reason(text: str, why: str) -> None:
    with pytest.raises(InputError, match=why):
        driver_input(text, 0.0)


_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
                     max_leaves=8)


@given(st.dictionaries(st.sampled_from(["type", "throttle", "brake", "clutch", "gear", "steer", "x"]),
                       _json | st.just("input"), max_size=7))
def test_any_object_is_a_valid_driver_input_or_a_clear_refusal(d: dict[str, object]) -> None:
    try:
        text = json.dumps(d)
    except ValueError:
        return
    try:
        msg = driver_input(text, 0.0)
    except InputError as exc:
        assert str(exc)
        return
    assert 0 <= msg.throttle <= 1 and 0 <= msg.brake <= 1 and -1 <= msg.gear <= 8 and math.isfinite(msg.steer)
