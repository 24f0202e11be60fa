"""The recorded schemas open in Foxglove and Lichtblick, and still describe the data exactly.

``viewer_fields`` is a port of the rules of Lichtblick's JSON Schema parser (``parseJsonSchema`` in
lichtblick-suite/lichtblick ``packages/mcap-support/src/parseJsonSchema.ts``, read at 66adecb9; Foxglove's
closed parser descends from the same code): the root and every nested object must be ``type: object``; a field
is ``oneOf`` of numeric ``const`` alternatives, or has exactly one ``type`` of boolean / string / number / integer /
object / array; arrays need ``items`` of one such type (no nested arrays); anything else (``anyOf``, a list of
types, ``null``, a bare ``enum``, ``$ref``) throws and the viewer drops the whole channel. The parser is not
published on npm, so it cannot be run here.
"""

from __future__ import annotations

import json
from typing import Any

import fastjsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common import messages
from services.common.messages import MESSAGE_TYPES, encode, json_schema
from tests.strategies import for_struct

ALL_TYPES = sorted(MESSAGE_TYPES.values(), key=lambda c: c.__name__)


class Unsupported(ValueError):
    """What the viewer's parser throws."""


def viewer_fields(schema: dict[str, Any], path: str = "") -> dict[str, str]:
    """Field path → the viewer's primitive type, as the parser maps them; raise :class:`Unsupported` like it."""
    if schema.get("type") != "object":
        raise Unsupported(f'Expected "type": "object" for schema {path or "<root>"}, got {schema.get("type")!r}')
    out: dict[str, str] = {}
    for name, field in (schema.get("properties") or {}).items():
        where = f"{path}.{name}" if path else name
        if isinstance(field.get("oneOf"), list):
            if not all(isinstance(a.get("const"), int | float) for a in field["oneOf"]):
                raise Unsupported(f"Unsupported type for {where}: oneOf alternatives must have number values")
            out[where] = "uint32"
            continue
        t = field.get("type")
        if t == "array":
            item = field.get("items")
            if not isinstance(item, dict):
                raise Unsupported(f"Unsupported type undefined for array item {where}")
            it = item.get("type")
            if it == "object":
                out.update({f"{k}[]": v for k, v in viewer_fields(item, where).items()})
            elif it == "string" and "contentEncoding" in item:
                raise Unsupported(f"Unsupported contentEncoding for array item {where}")
            elif it in ("boolean", "string", "number", "integer"):
                out[f"{where}[]"] = _primitive(it, item)
            else:
                raise Unsupported(f"Unsupported type {it!r} for array item {where}")
        elif t == "object":        # one without properties (a free-form dict) is a complex type with no fields
            out.update(viewer_fields(field, where) or {where: "{}"})
        elif t == "string" and field.get("contentEncoding") not in (None, "base64"):
            raise Unsupported(f"Unsupported contentEncoding in {where}")
        elif t in ("boolean", "string", "number", "integer"):
            out[where] = _primitive(t, field)
        else:
            raise Unsupported(f"Unsupported type {t!r} for {where}")
    return out


def _primitive(t: str, field: dict[str, Any]) -> str:
    if t == "integer":
        lo = field.get("minimum", field.get("exclusiveMinimum"))
        return "uint32" if isinstance(lo, int | float) and lo >= 0 else "int32"
    return {"boolean": "bool", "string": "string", "number": "float64"}[t]


def _strict(cls: type[messages.Message]) -> Any:
    schema = json_schema(cls)
    assert schema.pop("$schema") == "https://json-schema.org/draft/2020-12/schema"
    return fastjsonschema.compile(schema)  # keywords used are the same in draft 7 and 2020-12


# --- the port can fail: it refuses what the viewers refuse -----------------------------------------------------


@pytest.mark.parametrize("field", [
    {"anyOf": [{"type": "number"}, {"type": "null"}]},      # what msgspec writes for float | None
    {"type": ["number", "null"]},
    {"type": "null"},
    {"enum": ["reset", "hold"]},
    {"$ref": "#/$defs/LoopStats"},
    {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
    {"oneOf": [{"const": "a"}, {"const": "b"}]},
])
def test_the_port_refuses_what_the_viewers_refuse(field: dict[str, Any]) -> None:
    with pytest.raises(Unsupported):
        viewer_fields({"type": "object", "properties": {"f": field}})


def test_the_port_maps_types_like_the_viewers() -> None:
    got = viewer_fields({"type": "object", "properties": {
        "a": {"type": "integer", "minimum": 0}, "b": {"type": "integer"}, "c": {"type": "number"},
        "d": {"type": "array", "items": {"type": "object", "properties": {"e": {"type": "boolean"}}}},
        "k": {"oneOf": [{"title": "A", "const": 1}, {"title": "B", "const": 2}]}}})
    assert got == {"a": "uint32", "b": "int32", "c": "float64", "d.e[]": "bool", "k": "uint32"}


# --- every recorded schema ----------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_every_schema_opens_in_the_viewers(cls: type[messages.Message]) -> None:
    fields = viewer_fields(json_schema(cls))
    assert fields["t"] == "float64" and fields["stamp_ns"] == "int32"
    # every field of the Struct is there (nested parts flattened), none was dropped on the way
    top = {name.split(".")[0].removesuffix("[]") for name in fields}
    assert top == set(cls.__struct_fields__)


def test_optional_and_enum_fields_have_one_type() -> None:
    ego = json_schema(messages.WorldTraffic)["properties"]["egos"]["items"]
    assert {ego["properties"][f]["type"] for f in ("gap", "time_headway", "ttc")} == {"number"}
    assert not {"gap", "time_headway", "ttc"} & set(ego.get("required", []))
    assert json_schema(messages.GatewayCommand)["properties"]["command"]["type"] == "string"
    assert json_schema(messages.Status)["properties"]["loop"]["type"] == "object"


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_what_we_write_validates_against_what_we_record(cls: type[messages.Message], data: st.DataObject) -> None:
    msg = data.draw(for_struct(cls))
    _strict(cls)(json.loads(encode(msg)))


def test_an_undefined_quantity_is_left_out_not_null() -> None:
    check = _strict(messages.WorldTraffic)
    doc = json.loads(encode(messages.WorldTraffic(egos=[messages.EgoHeadway(cabin="cab0", vehicle_id="ego")])))
    assert doc["egos"][0] == {"cabin": "cab0", "vehicle_id": "ego"}
    check(doc)
    with pytest.raises(fastjsonschema.JsonSchemaException):     # a writer that sent null would not validate
        check({"egos": [{"cabin": "cab0", "vehicle_id": "ego", "gap": None}]})
