"""Channels for Foxglove / Lichtblick's 3D and log panels, derived from minisim's messages (pure: no bus, no I/O).

The recorder (live) and ``minisim cosim`` feed every message they write to :class:`Derive`, which returns the
derived messages to write beside them, in Foxglove's well-known schemas (JSON encoding):

* ``viz/<cabin>/tf`` — ``foxglove.FrameTransform``: ``world`` → ``<cabin>/ego`` (the car's pose) → ``<cabin>/cabin``
  (the driver's seat point of the car, fixed) → ``<cabin>/rail`` (the rail's position, from ``drives/state``, or
  the cueing setpoint where no gateway runs) → ``<cabin>/seat`` (the seat's tilt about the pitch axis);
* ``viz/world/scene`` — ``foxglove.SceneUpdate``: the road's lanes (once), every vehicle of ``world/traffic``, and
  the cabin's model (platform and seat boxes in the rail and seat frames, once);
* ``viz/log`` — ``foxglove.Log``: the services' log records.

The timestamps are the source message's ``log_time``, so a transform is found at the time the 3D panel plays.
Poses and the scene are decimated (``TF_PERIOD_NS``, ``SCENE_PERIOD_NS``): enough for a viewer, small beside the data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgspec

from services.common import messages
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC, message_type_name

TF_PERIOD_NS = 20_000_000      # 50 Hz of poses: smooth in a 3D panel at a fraction of the 250 Hz streams
SCENE_PERIOD_NS = 100_000_000  # 10 Hz of traffic boxes (world/traffic is 100 Hz)
VEHICLE_LIFETIME_NS = 500_000_000  # a box not renewed for 0.5 s (a vehicle that left the world) disappears

SCENE_TOPIC = "viz/world/scene"
LOG_TOPIC = "viz/log"
WORLD_FRAME = "world"


LOG_LEVELS = ((50, 5), (40, 4), (30, 3), (20, 2), (0, 1))
"""Python logging level → foxglove.Log level (5 FATAL, 4 ERROR, 3 WARNING, 2 INFO, 1 DEBUG)."""


def tf_topic(cabin: str) -> str:
    return f"viz/{cabin}/tf"


def frames(cabin: str) -> tuple[str, str, str, str]:
    """Frame ids of one cabin: ego, cabin, rail, seat."""
    return f"{cabin}/ego", f"{cabin}/cabin", f"{cabin}/rail", f"{cabin}/seat"


# --- the well-known schemas, the fields minisim writes (foxglove-sdk schemas/jsonschema; tests check them) ----

def _obj(props: dict[str, Any], title: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    return out


_NUM = {"type": "number"}
_TIME = _obj({"sec": {"type": "integer", "minimum": 0},
              "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}})
_VEC3 = _obj({"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj({"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj({"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj({"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _arr(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


FRAME_TRANSFORM = _obj({"timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR,
                        "translation": _VEC3, "rotation": _QUAT}, "foxglove.FrameTransform")
_CUBE = _obj({"pose": _POSE, "size": _VEC3, "color": _COLOR})
def _enum(*titles: str) -> dict[str, Any]:
    """An enum as the published schemas write it: ``oneOf`` numeric ``const`` (what the viewers' parsers read)."""
    return {"oneOf": [{"title": t, "const": i} for i, t in enumerate(titles)]}


_LINE = _obj({"type": _enum("LINE_STRIP", "LINE_LOOP", "LINE_LIST"),
              "pose": _POSE, "thickness": _NUM, "scale_invariant": _BOOL, "points": _arr(_VEC3), "color": _COLOR,
              "colors": _arr(_COLOR), "indices": _arr({"type": "integer", "minimum": 0})})
_TEXT = _obj({"pose": _POSE, "billboard": _BOOL, "font_size": _NUM, "scale_invariant": _BOOL, "color": _COLOR,
              "text": _STR})
_KV = _obj({"key": _STR, "value": _STR})
_ENTITY = _obj({"timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _TIME, "frame_locked": _BOOL,
                "metadata": _arr(_KV), "arrows": _arr(_obj({})), "cubes": _arr(_CUBE), "spheres": _arr(_obj({})),
                "cylinders": _arr(_obj({})), "lines": _arr(_LINE), "triangles": _arr(_obj({})),
                "texts": _arr(_TEXT), "models": _arr(_obj({}))})
SCENE_UPDATE = _obj({"deletions": _arr(_obj({"timestamp": _TIME, "type": _enum("MATCHING_ID", "ALL"), "id": _STR})),
                     "entities": _arr(_ENTITY)}, "foxglove.SceneUpdate")
LOG = _obj({"timestamp": _TIME, "level": _enum("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"),
    "message": _STR, "name": _STR, "file": _STR, "line": {"type": "integer", "minimum": 0}}, "foxglove.Log")

SCHEMAS: dict[str, dict[str, Any]] = {s["title"]: s for s in (FRAME_TRANSFORM, SCENE_UPDATE, LOG)}
"""Schema name → JSON Schema, as written into the recording."""


# --- building the messages ----------------------------------------------------------------------------------

def stamp(ns: int) -> dict[str, int]:
    ns = max(int(ns), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quaternion(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> dict[str, float]:
    """Rotation z(yaw)·y(pitch)·x(roll) as a unit quaternion; with ISO 8855 angles (pitch nose down and roll right
    side down positive) these are right-handed rotations about the body's y and x axes."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return {"x": sr * cp * cy - cr * sp * sy, "y": cr * sp * cy + sr * cp * sy,
            "z": cr * cp * sy - sr * sp * cy, "w": cr * cp * cy + sr * sp * sy}


def transform(ns: int, parent: str, child: str, xyz: tuple[float, float, float] = (0.0, 0.0, 0.0),
              rotation: dict[str, float] | None = None) -> dict[str, Any]:
    return {"timestamp": stamp(ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": xyz[0], "y": xyz[1], "z": xyz[2]},
            "rotation": rotation or {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": quaternion(yaw)}


def entity(ns: int, frame_id: str, eid: str, *, lifetime_ns: int = 0, cubes: list[dict[str, Any]] | None = None,
           lines: list[dict[str, Any]] | None = None, texts: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """A SceneEntity with every primitive list present (viewers iterate them without checking); lifetime 0 = until
    replaced."""
    return {"timestamp": stamp(ns), "frame_id": frame_id, "id": eid, "lifetime": stamp(lifetime_ns),
            "frame_locked": lifetime_ns == 0, "metadata": [], "arrows": [], "cubes": cubes or [], "spheres": [],
            "cylinders": [], "lines": lines or [], "triangles": [], "texts": texts or [], "models": []}


def cube(x: float, y: float, z: float, yaw: float, size: tuple[float, float, float],
         color: dict[str, float]) -> dict[str, Any]:
    return {"pose": _pose(x, y, z, yaw), "size": {"x": size[0], "y": size[1], "z": size[2]}, "color": color}


def road_entities(ns: int, road: messages.RoadGeometry) -> list[dict[str, Any]]:
    """Each lane as a grey band its width wide, with a thin white centre line."""
    out = []
    for lane in road.lanes:
        if len(lane.xs) != len(lane.ys) or len(lane.xs) < 2:
            continue            # a malformed lane (its coordinates do not pair up) or a point: nothing to draw
        pts = [{"x": x, "y": y, "z": 0.0} for x, y in zip(lane.xs, lane.ys, strict=True)]
        band = {"type": 0, "pose": _pose(), "thickness": lane.width, "scale_invariant": False, "points": pts,
                "color": _color(0.35, 0.35, 0.38), "colors": [], "indices": []}
        mark = {**band, "thickness": 0.12, "color": _color(0.9, 0.9, 0.9),
                "points": [{**p, "z": 0.01} for p in pts]}
        out.append(entity(ns, WORLD_FRAME, f"lane/{lane.id}", lines=[band, mark]))
    return out


def traffic_entities(ns: int, wt: messages.WorldTraffic) -> list[dict[str, Any]]:
    """Every vehicle as a box of its size on the road (egos blue, brake lights red, others grey), renewed by each
    update and gone ``VEHICLE_LIFETIME_NS`` after the last."""
    egos = {e.vehicle_id for e in wt.egos}
    out = []
    for v in wt.vehicles:
        color = (_color(0.15, 0.4, 0.9) if v.id in egos else
                 _color(0.85, 0.2, 0.15) if v.brake_light else _color(0.7, 0.7, 0.72))
        box = cube(v.x, v.y, v.z + 0.75, v.yaw, (v.length, v.width, 1.5), color)
        label = {"pose": _pose(v.x, v.y, v.z + 2.0), "billboard": True, "font_size": 14.0, "scale_invariant": True,
                 "color": _color(1, 1, 1), "text": f"{v.id} {v.speed * 3.6:.0f} km/h"}
        out.append(entity(ns, WORLD_FRAME, f"vehicle/{v.id}", lifetime_ns=VEHICLE_LIFETIME_NS,
                          cubes=[box], texts=[label]))
    return out


def cabin_entities(ns: int, cabin: str) -> list[dict[str, Any]]:
    """The motion platform as boxes: a carriage in the rail frame, the seat (pan and back) in the seat frame."""
    _, _, rail, seat = frames(cabin)
    carriage = cube(0.0, 0.0, 0.05, 0.0, (1.2, 0.9, 0.1), _color(0.25, 0.25, 0.25))
    pan = cube(0.0, 0.0, 0.35, 0.0, (0.5, 0.5, 0.1), _color(0.9, 0.55, 0.1))
    back = cube(-0.25, 0.0, 0.7, 0.0, (0.08, 0.5, 0.7), _color(0.9, 0.55, 0.1))
    return [entity(ns, rail, f"{cabin}/carriage", cubes=[carriage]),
            entity(ns, seat, f"{cabin}/seat", cubes=[pan, back])]


def log_message(ns: int, rec: messages.LogRecord) -> dict[str, Any]:
    level = next(fl for py, fl in LOG_LEVELS if rec.level >= py)
    return {"timestamp": stamp(ns), "level": level, "message": rec.message, "name": rec.service or rec.name,
            "file": rec.file, "line": rec.line}


# --- the deriver ----------------------------------------------------------------------------------------------

@dataclass
class Derived:
    topic: str
    schema: str
    message: dict[str, Any]
    log_time: int


@dataclass
class _Cabin:
    last_pose_ns: int = -(1 << 62)
    last_ns: dict[str, int] = field(default_factory=dict)
    """log_time of the last pose drawn from each platform message type."""
    drives_seen: bool = False
    rail_x: float = 0.0
    seat_angle: float = 0.0
    announced: bool = False


@dataclass
class Derive:
    """Feed it every (key, payload, log_time) written; it returns the Foxglove messages to write beside them."""

    head: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[m] the driver's head in the car's body frame (the vehicle's parameters, ``VehicleParams.body.head``): the
    cabin frame sits under it at the centre of gravity's height, so the cabin model is drawn where the driver sits."""
    cabins: dict[str, _Cabin] = field(default_factory=dict)
    last_scene_ns: int = -(1 << 62)
    road_written: bool = False
    malformed: int = 0

    def _decode(self, cls: type[messages.M], payload: bytes) -> messages.M | None:
        try:
            return messages.decode(payload, cls)
        except messages.DecodeError:
            self.malformed += 1
            return None

    def feed(self, key: str, payload: bytes, log_ns: int) -> list[Derived]:
        type_name = message_type_name(key)
        if type_name is None:
            return []
        if key == WORLD_TRAFFIC:
            if log_ns - self.last_scene_ns < SCENE_PERIOD_NS:
                return []
            wt = self._decode(messages.WorldTraffic, payload)
            if wt is None:
                return []
            self.last_scene_ns = log_ns
            return [Derived(SCENE_TOPIC, "foxglove.SceneUpdate",
                            {"deletions": [], "entities": traffic_entities(log_ns, wt)}, log_ns)]
        if key == WORLD_ROAD:
            road = None if self.road_written else self._decode(messages.RoadGeometry, payload)
            if road is None:
                return []
            self.road_written = True
            return [Derived(SCENE_TOPIC, "foxglove.SceneUpdate",
                            {"deletions": [], "entities": road_entities(log_ns, road)}, log_ns)]
        cabin = key.split("/")[1]
        if type_name == "LogRecord":
            rec = self._decode(messages.LogRecord, payload)
            return [] if rec is None else [Derived(LOG_TOPIC, "foxglove.Log", log_message(log_ns, rec), log_ns)]
        if type_name == "VehicleState":
            return self._pose(cabin, payload, log_ns)
        if type_name in ("DrivesState", "PlatformSetpoint", "SeatSetpoint"):
            return self._platform(cabin, type_name, payload, log_ns)
        return []

    def _pose(self, cabin: str, payload: bytes, log_ns: int) -> list[Derived]:
        c = self.cabins.setdefault(cabin, _Cabin())
        if log_ns - c.last_pose_ns < TF_PERIOD_NS:
            return []
        vs = self._decode(messages.VehicleState, payload)
        if vs is None:
            return []
        c.last_pose_ns = log_ns
        ego, cab, _, _ = frames(cabin)
        topic = tf_topic(cabin)
        out = [Derived(topic, "foxglove.FrameTransform",
                       transform(log_ns, WORLD_FRAME, ego, (vs.x, vs.y, vs.z),
                                 quaternion(vs.yaw, vs.pitch, vs.roll)), log_ns)]
        if not c.announced:     # the fixed link, the platform at neutral and the cabin's model, once
            c.announced = True
            at = (self.head[0], self.head[1], 0.0)
            out.append(Derived(topic, "foxglove.FrameTransform", transform(log_ns, ego, cab, at), log_ns))
            out.extend(self._platform_tf(cabin, c, log_ns))
            out.append(Derived(SCENE_TOPIC, "foxglove.SceneUpdate",
                               {"deletions": [], "entities": cabin_entities(log_ns, cabin)}, log_ns))
        return out

    def _platform(self, cabin: str, type_name: str, payload: bytes, log_ns: int) -> list[Derived]:
        c = self.cabins.setdefault(cabin, _Cabin())
        if type_name != "DrivesState" and c.drives_seen:
            return []               # the platform's actual motion is known: the setpoints are not drawn
        if log_ns - c.last_ns.get(type_name, -(1 << 62)) < TF_PERIOD_NS:
            return []
        if type_name == "DrivesState":
            ds = self._decode(messages.DrivesState, payload)
            if ds is None:
                return []
            c.drives_seen = True
            for a in ds.axes:
                if a.name == "rail":
                    c.rail_x = a.position
                elif a.name == "seat":
                    c.seat_angle = a.position
        elif type_name == "PlatformSetpoint":
            sp = self._decode(messages.PlatformSetpoint, payload)
            if sp is None:
                return []
            c.rail_x = sp.position
        else:
            ss = self._decode(messages.SeatSetpoint, payload)
            if ss is None:
                return []
            c.seat_angle = ss.angle
        c.last_ns[type_name] = log_ns
        return self._platform_tf(cabin, c, log_ns)

    def _platform_tf(self, cabin: str, c: _Cabin, log_ns: int) -> list[Derived]:
        _, cab, rail, seat = frames(cabin)
        topic = tf_topic(cabin)
        # the seat tilts backwards for a positive angle: nose up, a negative right-handed rotation about y
        return [Derived(topic, "foxglove.FrameTransform", transform(log_ns, cab, rail, (c.rail_x, 0.0, 0.0)), log_ns),
                Derived(topic, "foxglove.FrameTransform",
                        transform(log_ns, rail, seat, rotation=quaternion(pitch=-c.seat_angle)), log_ns)]


def encode(d: Derived) -> bytes:
    return msgspec.json.encode(d.message)


__all__ = ["LOG_TOPIC", "SCENE_TOPIC", "SCHEMAS", "Derive", "Derived", "encode", "frames", "tf_topic"]
