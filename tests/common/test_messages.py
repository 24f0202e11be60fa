"""Codec of every bus message: round trip, validation, schemas."""

from __future__ import annotations

import json
import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common import keys, messages
from services.common.messages import MESSAGE_TYPES, DecodeError, decode, encode, json_schema
from tests.strategies import for_struct

ALL_TYPES = sorted(MESSAGE_TYPES.values(), key=lambda c: c.__name__)


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_round_trip(cls: type[messages.Message], data: st.DataObject) -> None:
    msg = data.draw(for_struct(cls))
    assert decode(encode(msg), cls) == msg


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_every_type_is_documented_with_t_and_stamp(cls: type[messages.Message]) -> None:
    schema = json_schema(cls)
    props = schema["properties"]
    assert "t" in props and "stamp_ns" in props
    assert "$ref" not in json.dumps(schema), "references must be inlined for viewers"
    undocumented = [k for k, v in props.items() if "description" not in v]
    assert undocumented == []


def test_schema_has_units_and_constraints() -> None:
    props = json_schema(messages.DriverInput)["properties"]
    assert props["throttle"]["minimum"] == 0 and props["throttle"]["maximum"] == 1
    assert "[rad]" in props["steer"]["description"]
    nested = json_schema(messages.DrivesState)["properties"]["axes"]["items"]["properties"]
    assert "position" in nested and nested["position"]["type"] == "number"


@pytest.mark.parametrize(
    ("cls", "payload", "where"),
    [
        (messages.VehicleState, b'{"x": "ten"}', "$.x"),
        (messages.VehicleState, b'{"speed": -1.0}', "$.speed"),
        (messages.VehicleState, b'{"x": 1e999}', "$.x"),            # overflows to inf
        (messages.VehicleState, b'{"x": null}', "$.x"),             # how JSON encoders write NaN
        (messages.VehicleState, b'{"head_specific_force": [0, 0, "g"]}', "$.head_specific_force[2]"),
        (messages.DriverInput, b'{"throttle": 1.5}', "$.throttle"),
        (messages.DriverInput, b'{"gear": 2.5}', "$.gear"),
        (messages.DrivesState, b'{"axes": [{"name": "rail", "velocity": 1e400}]}', "$.axes[0].velocity"),
        (messages.DrivesState, b'{"axes": [{"velocity": 0}]}', "name"),
        (messages.PlatformSetpoint, b'[1, 2, 3]', "object"),
        (messages.PlatformSetpoint, b'{"position": 0.1', "truncated"),
        (messages.PlatformSetpoint, b'\xff\xfe', "malformed"),
    ],
)
def test_decode_rejects_with_a_clear_reason(cls: type[messages.Message], payload: bytes, where: str) -> None:
    with pytest.raises(DecodeError) as info:
        decode(payload, cls)
    text = str(info.value)
    assert text.startswith(f"invalid {cls.__name__}: ")
    assert where in text


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused_at_construction(bad: float) -> None:
    with pytest.raises(ValueError, match=r"PlatformSetpoint\.position must be finite"):
        messages.PlatformSetpoint(position=bad)
    with pytest.raises(ValueError, match=r"VehicleState.head_specific_force\[1\] must be finite"):
        messages.VehicleState(head_specific_force=[0.0, bad, 9.81])
    with pytest.raises(ValueError, match=r"EgoHeadway\.ttc must be finite or null"):
        messages.EgoHeadway(cabin="cab0", vehicle_id="ego", ttc=bad)


def test_optional_quantities_may_be_null() -> None:
    ego = messages.EgoHeadway(cabin="cab0", vehicle_id="ego", gap=None, ttc=None)
    assert decode(encode(ego), messages.EgoHeadway) == ego
    assert b"ttc" not in encode(ego)    # left out, not null: see test_viewer_schemas


def test_unknown_fields_are_ignored_for_forward_compatibility() -> None:
    msg = decode(b'{"t": 1.5, "position": 0.2, "added_in_a_later_version": [1, 2]}', messages.PlatformSetpoint)
    assert msg.t == 1.5 and msg.position == 0.2


def test_stamp_reads_any_message() -> None:
    raw = encode(messages.HapticsTorque(t=2.0, stamp_ns=123, torque=1.0))
    stamp = msgspec.json.decode(raw, type=messages.Stamp)
    assert (stamp.t, stamp.stamp_ns) == (2.0, 123)


def test_every_cabin_topic_maps_to_a_message_type() -> None:
    k = keys.CabinKeys("cab3")
    concrete = [k.driver_input, k.vehicle_state, k.platform_setpoint, k.seat_setpoint, k.haptics_torque,
                k.drives_state, k.estop, keys.WORLD_TRAFFIC]
    names = [keys.message_type_name(key) for key in concrete]
    assert all(n in MESSAGE_TYPES for n in names), names
    assert keys.message_type_name("minisim/cab3/vehicle/unknown") is None
    assert keys.message_type_name("other/cab3/vehicle/state") is None
