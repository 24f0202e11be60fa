"""The message-path parser reads what Lichtblick's grammar reads (cases after its parseMessagePath.test.ts), and the
resolver walks minisim's Structs."""

from __future__ import annotations

import pytest

from services.common.messages import DrivesState, GatewayCommand, VehicleState, WorldTraffic
from tests.foxglove.message_path import (
    Filter,
    Leaf,
    MessagePath,
    MessagePathError,
    Name,
    Slice,
    parse,
    resolve,
    struct_shape,
)


@pytest.mark.parametrize(("text", "expected"), [
    ("minisim/cab0/vehicle/state", MessagePath("minisim/cab0/vehicle/state", ())),
    ("/some0/nice_topic.with[99].stuff[0]",
     MessagePath("/some0/nice_topic", (Name("with"), Slice(99, 99), Name("stuff"), Slice(0, 0)))),
    ("some0/nice_topic.with[99]", MessagePath("some0/nice_topic", (Name("with"), Slice(99, 99)))),
    ('"/foo/bar".baz', MessagePath("/foo/bar", (Name("baz"),))),
    ('"\\"/foo/bar\\"".baz', MessagePath('"/foo/bar"', (Name("baz"),))),
    ('"with.dot and space".x', MessagePath("with.dot and space", (Name("x"),))),
    ('/foo."/foo/bar".baz', MessagePath("/foo", (Name("/foo/bar"), Name("baz")))),
    ("/t.foo[1:3].bar[:10].baz[-1]",
     MessagePath("/t", (Name("foo"), Slice(1, 3), Name("bar"), Slice(0, 10), Name("baz"), Slice(-1, -1)))),
    ("/t.a[:]{name=='rail'}.b", MessagePath("/t", (Name("a"), Slice(0, None), Filter(("name",), "==", "rail"),
                                                   Name("b")))),
    ('/t.a[:]{name=="rail"}.b', MessagePath("/t", (Name("a"), Slice(0, None), Filter(("name",), "==", "rail"),
                                                   Name("b")))),
    ("/t{foo.bar!=-1}{baz==true}.x{y>=3}",
     MessagePath("/t", (Filter(("foo", "bar"), "!=", -1), Filter(("baz",), "==", True), Name("x"),
                        Filter(("y",), ">=", 3)))),
])
def test_parse(text: str, expected: MessagePath) -> None:
    assert parse(text) == expected


@pytest.mark.parametrize("text", [
    "", ".field", "a.", "a..b", "a.b[", "a.b[]", "a.b[1", "a{b}", "a{b==}", "a{b=='x}", '"a.b', '"\\a".b', "a b",
    "a.b.@derivative", "a.b[$i]", "a{b==1.5}", "a.b[1][2]",    # one slice per name
])
def test_parse_rejects(text: str) -> None:
    with pytest.raises(MessagePathError):
        parse(text)


def test_resolve_walks_the_structs() -> None:
    r = resolve(parse("minisim/cab0/vehicle/state.head_specific_force[0]"), struct_shape(VehicleState))
    assert r.shape == Leaf("float") and not r.many
    r = resolve(parse("minisim/cab0/drives/state.axes[:]{name=='rail'}.raw_position"), struct_shape(DrivesState))
    assert r.kind == "float" and r.many
    assert resolve(parse("t.egos[:]{cabin=='cab0'}.gap"), struct_shape(WorldTraffic)).kind == "float"
    assert resolve(parse("t.egos[0].leader_id"), struct_shape(WorldTraffic)).kind == "string"
    assert resolve(parse("t.estop"), struct_shape(DrivesState)).kind == "bool"
    assert resolve(parse("t.sync_count"), struct_shape(DrivesState)).kind == "integer"
    assert resolve(parse("t.axes"), struct_shape(DrivesState)).kind == "list"
    assert resolve(parse("t.axes[1]"), struct_shape(DrivesState)).kind == "record"
    assert resolve(parse("t{command=='hold'}.seq"), struct_shape(GatewayCommand)).kind == "integer"


@pytest.mark.parametrize(("text", "error"), [
    ("t.head_specific_forces[0]", "VehicleState has no field 'head_specific_forces'"),
    ("t.speed[0]", "is a float, not a list"),
    ("t.head_specific_force.x", "index or slice it first"),
    ("t{gear=='1'}", "compares the integer 'gear' with the string '1'"),
    ("t{lane>3}", "compares the string 'lane'"),
    ("t{lane>'a'}", "> on the string 'lane'"),
])
def test_resolve_rejects_on_vehicle_state(text: str, error: str) -> None:
    with pytest.raises(MessagePathError, match=error):
        resolve(parse(text), struct_shape(VehicleState))


def test_a_literal_field_only_matches_its_values() -> None:
    with pytest.raises(MessagePathError, match="command is never 'halt'"):
        resolve(parse("t{command=='halt'}.seq"), struct_shape(GatewayCommand))
