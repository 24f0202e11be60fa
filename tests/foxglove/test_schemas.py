"""The Foxglove schemas from npm load, and :func:`validate` accepts the messages of the derived channels and rejects
broken ones (needs node and ``npm ci`` in services/audio_visual/web: skipped with the reason without them, a
failure in CI)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from services.common import foxglove as fx
from tests.foxglove import schemas
from tests.foxglove.schemas import (
    FoxgloveSchemasUnavailable,
    FoxgloveValidationError,
    foxglove_schema,
    require_foxglove_schemas,
    validate,
)


@pytest.fixture
def available() -> None:
    require_foxglove_schemas()


STAMP = {"sec": 12, "nsec": 500_000_000}
IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": IDENTITY}
COLOR = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}


def frame_transform(parent: str, child: str, x: float = 0.0, yaw: float = 0.0) -> dict[str, Any]:
    return {
        "timestamp": STAMP, "parent_frame_id": parent, "child_frame_id": child,
        "translation": {"x": x, "y": 0.0, "z": 0.0},
        "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
    }


def scene_update() -> dict[str, Any]:
    lane = {
        "pose": POSE, "type": 0, "thickness": 3.2, "scale_invariant": False,
        "points": [{"x": 0.0, "y": 0.0, "z": 0.0}, {"x": 100.0, "y": 0.0, "z": 0.0}],
        "color": COLOR, "colors": [], "indices": [],
    }
    car = {"pose": POSE, "size": {"x": 4.5, "y": 1.8, "z": 1.5}, "color": COLOR}
    entity = {
        "timestamp": STAMP, "frame_id": "world", "id": "traffic", "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False, "metadata": [], "arrows": [], "cubes": [car], "spheres": [], "cylinders": [],
        "lines": [lane], "triangles": [], "texts": [], "models": [],
    }
    return {"deletions": [], "entities": [entity]}


def log(level: Any = 2) -> dict[str, Any]:
    return {"timestamp": STAMP, "level": level, "message": "running", "name": "minisim-gateway-can",
            "file": "gateway.py", "line": 42}


def test_the_package_exports_the_three_schemas(available: None) -> None:
    for name in ("FrameTransform", "SceneUpdate", "Log"):
        schema = foxglove_schema(name)
        assert schema["title"] == f"foxglove.{name}" and schema["type"] == "object"
    assert foxglove_schema("foxglove.Log") == foxglove_schema("Log")
    foxglove_schema("Log")["title"] = "changed"          # a copy: the cache is not touched
    assert foxglove_schema("Log")["title"] == "foxglove.Log"
    with pytest.raises(KeyError, match=r"has no schema 'FrameTransfrom'.*FrameTransform"):
        foxglove_schema("FrameTransfrom")


def test_the_samples_validate(available: None) -> None:
    for parent, child in zip(("world", "cab0/ego", "cab0/cabin", "cab0/rail"),
                             ("cab0/ego", "cab0/cabin", "cab0/rail", "cab0/seat"), strict=True):
        validate("FrameTransform", frame_transform(parent, child, x=1.5, yaw=0.3))
    validate("SceneUpdate", scene_update())
    for level in range(6):
        validate("Log", log(level))


def test_what_the_recorder_derives_validates_against_the_published_schemas(available: None) -> None:
    """Every message services.common.foxglove.Derive writes (tf, road, traffic, cabin model, log) is a valid
    foxglove.<name> by the schemas of @foxglove/schemas."""
    from tests.common.test_foxglove import _all_derived

    written = _all_derived()
    assert {d.schema for d in written} == set(fx.SCHEMAS)
    for d in written:
        validate(d.schema, json.loads(fx.encode(d)))


def _types(schema: dict[str, Any], path: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for name, sub in (schema.get("properties") or {}).items():
        where = f"{path}.{name}" if path else name
        out[where] = str(sub.get("type"))
        if sub.get("type") == "object":
            out.update(_types(sub, where))
        elif sub.get("type") == "array" and isinstance(sub.get("items"), dict):
            out.update(_types(sub["items"], where + "[]"))
    return out


@pytest.mark.parametrize("name", sorted(fx.SCHEMAS))
def test_the_schemas_we_record_are_the_published_ones_fields(available: None, name: str) -> None:
    """The schema written into the recording names fields of the published schema with their types (a viewer that
    reads the recorded schema and one that knows foxglove.<name> see the same message)."""
    ours, published = _types(fx.SCHEMAS[name]), _types(foxglove_schema(name))
    assert ours and {k: v for k, v in ours.items() if published.get(k) != v} == {}
    # every top-level field of the published schema is written (a missing list would break a viewer's loop)
    assert set(foxglove_schema(name)["properties"]) == set(fx.SCHEMAS[name]["properties"])


@pytest.mark.parametrize(("name", "message", "error"), [
    ("Log", log(7), "level"),                                       # not one of the consts (needs const)
    ("Log", log(True), "level"),                                    # a bool is not the integer 1
    ("Log", log("INFO"), "level"),
    ("Log", {k: v for k, v in log().items() if k != "name"}, "'name' is a required property"),
    ("Log", {**log(), "timestamp": {"sec": 1, "nsec": 1_000_000_000}}, "timestamp.nsec"),
    ("Log", {**log(), "timestamp": {"sec": -1, "nsec": 0}}, "timestamp.sec"),
    ("FrameTransform", {**frame_transform("world", "cab0/ego"), "child_frame_id": 3}, "child_frame_id"),
    ("FrameTransform", frame_transform("world", "cab0/ego", x=math.nan), "not a JSON number"),
    ("FrameTransform", {**frame_transform("world", "cab0/ego"), "rotation": {"x": 0, "y": 0, "z": 0}}, "'w'"),
    ("SceneUpdate", {**scene_update(), "entities": [{"frame_id": "world"}]}, "required property"),
])
def test_a_broken_message_is_rejected(available: None, name: str, message: dict[str, Any], error: str) -> None:
    with pytest.raises(FoxgloveValidationError, match=error):
        validate(name, message)


def test_without_node_modules_it_says_what_to_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(schemas, "PACKAGE_DIR", tmp_path / "node_modules" / "@foxglove" / "schemas")
    monkeypatch.setattr(schemas, "WEB_DIR", tmp_path)
    monkeypatch.setattr(schemas, "ROOT", tmp_path.parent)
    schemas._all_schemas.cache_clear()
    try:
        assert "npm ci" in schemas.unavailable_reason()
        with pytest.raises(FoxgloveSchemasUnavailable, match="is not installed"):
            foxglove_schema("Log")
        monkeypatch.setenv("CI", "true")
        with pytest.raises(RuntimeError, match="cannot run in CI"):
            require_foxglove_schemas()
        monkeypatch.delenv("CI")
        with pytest.raises(pytest.skip.Exception, match="npm ci"):
            require_foxglove_schemas()
    finally:
        schemas._all_schemas.cache_clear()
