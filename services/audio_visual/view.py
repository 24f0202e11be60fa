"""What the page shows, from the newest bus messages (no I/O): the JSON frames ``minisim-av`` pushes to each browser
and the driver input a desk's browser sends back.

The page's protocol (JSON text frames on the WebSocket ``/ws``; the page is services/audio_visual/web/):

* ``hello`` once per connection: cabin, desk mode on or off, engine cylinders, the three projector views
  (yaw offset and vertical field of view, degrees at this edge only) and the eye point in the car;
* ``road`` on connection and whenever it changes: every lane's centre line and width (world frame, m);
* ``state`` at the display rate: the ego (pose, speed, rpm, gear, throttle), the dashboard (speed in km/h, rpm,
  gear, time headway to the leader, the condition) and every vehicle of ``world/traffic`` with its brake light.
  ``seq`` grows by one per new bus sample folded in, so a sender pushes a state only when something changed.

Page → server, only in desk mode (``--driver-input``): ``input`` with the pedals, gear and steering angle;
:func:`driver_input` checks it into a DriverInput (source ``browser``) or says in one line why not.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from typing import Any

from services.common.messages import DriverInput, RoadGeometry, VehicleState, WorldTraffic

KMH_PER_MPS = 3.6
CYLINDERS = 4  # the engine sound's firing frequency is rpm/60 × cylinders/2 (four-stroke)
STEER_MAX_RAD = 8.0  # [rad] a desk wheel beyond ±460° is an input error, not a steering angle


@dataclass(frozen=True, slots=True)
class ProjectorView:
    """One screen of the three-projector set-up: the camera's yaw from the car's heading (left positive) and its
    vertical field of view."""

    yaw_deg: float
    fov_deg: float


SIDE_YAW_DEG = 50.0  # the side screens look 50° to each side ...
FOV_DEG = 50.0  # ... with a 50° vertical field of view each (about 80° across at 16:9: the screens about meet)


def projector_views(side_yaw_deg: float = SIDE_YAW_DEG, fov_deg: float = FOV_DEG) -> dict[str, ProjectorView]:
    """The three-projector set-up (the paper's three screens): centre ahead, left and right turned by
    ``side_yaw_deg``, every one ``fov_deg`` high."""
    if not (math.isfinite(side_yaw_deg) and 0 <= side_yaw_deg <= 180):
        raise ValueError(f"the side screens' yaw must be 0..180°, got {side_yaw_deg!r}")
    if not (math.isfinite(fov_deg) and 1 <= fov_deg <= 170):
        raise ValueError(f"the field of view must be 1..170°, got {fov_deg!r}")
    return {"left": ProjectorView(side_yaw_deg, fov_deg), "center": ProjectorView(0.0, fov_deg),
            "right": ProjectorView(-side_yaw_deg, fov_deg)}


DEFAULT_VIEWS = projector_views()


@dataclass(frozen=True, slots=True)
class Eye:
    """The driver's eye point from the car's centre of gravity, in the car's frame [m] (the vehicle's ``head``,
    config/vehicle.toml: :meth:`of_vehicle`); the page adds it to the CG's pose (whose z is the CG's height)."""

    forward_m: float
    left_m: float
    height_m: float

    @classmethod
    def of_vehicle(cls, head: tuple[float, float, float]) -> Eye:
        return cls(forward_m=head[0], left_m=head[1], height_m=head[2])


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


@dataclass
class ViewState:
    """The newest vehicle state, traffic and road of one cabin, folded into page frames. Thread-safe: the bus's
    callbacks fold, the server's tasks read."""

    cabin: str = "cab0"
    condition: str = ""
    driver_input: bool = False
    views: dict[str, ProjectorView] = field(default_factory=lambda: dict(DEFAULT_VIEWS))
    eye: Eye = field(default_factory=lambda: Eye(0.0, 0.0, 1.2))  # minisim-av passes the vehicle's head
    seq: int = 0
    road_seq: int = 0
    _vehicle: VehicleState | None = None
    _traffic: WorldTraffic | None = None
    _road: RoadGeometry | None = None
    _throttle: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _cache: tuple[int, str] = (-1, "")

    def on_vehicle(self, msg: VehicleState) -> None:
        with self._lock:
            self._vehicle = msg
            self.seq += 1

    def on_traffic(self, msg: WorldTraffic) -> None:
        with self._lock:
            self._traffic = msg
            self.seq += 1

    def on_input(self, msg: DriverInput) -> None:
        """The pedal the engine sound's load follows (whoever drives: the model, the cabin or a desk)."""
        with self._lock:
            self._throttle = float(msg.throttle)

    def on_road(self, msg: RoadGeometry) -> None:
        with self._lock:
            self._road = msg
            self.road_seq += 1

    def hello(self) -> str:
        return json.dumps({
            "type": "hello", "cabin": self.cabin, "driver_input": self.driver_input, "cylinders": CYLINDERS,
            "views": {k: {"yaw_deg": v.yaw_deg, "fov_deg": v.fov_deg} for k, v in self.views.items()},
            "eye": {"forward_m": self.eye.forward_m, "left_m": self.eye.left_m, "height_m": self.eye.height_m},
        })

    def road(self) -> tuple[int, str | None]:
        """(road_seq, the ``road`` frame or None before the traffic answered)."""
        with self._lock:
            r, seq = self._road, self.road_seq
        if r is None:
            return seq, None
        lanes = [{"id": ln.id, "width": ln.width, "xs": list(ln.xs), "ys": list(ln.ys)} for ln in r.lanes]
        return seq, json.dumps({"type": "road", "scenario": r.scenario, "lanes": lanes})

    def state(self) -> tuple[int, str | None]:
        """(seq, the ``state`` frame or None before any vehicle state or traffic); encoded once per seq, so any
        number of browsers share one encoding."""
        with self._lock:
            seq, v, tr, thr = self.seq, self._vehicle, self._traffic, self._throttle
            if self._cache[0] == seq:
                return seq, self._cache[1]
        if v is None and tr is None:
            return seq, None
        frame = state_frame(v, tr, thr, self.cabin, self.condition, seq)
        text = json.dumps(frame, allow_nan=False)
        with self._lock:
            if seq >= self._cache[0]:
                self._cache = (seq, text)
        return seq, text


def ego_id(cabin: str, traffic: WorldTraffic | None) -> str:
    if traffic is None:
        return ""
    return next((e.vehicle_id for e in traffic.egos if e.cabin == cabin), "")


def state_frame(v: VehicleState | None, tr: WorldTraffic | None, throttle: float, cabin: str, condition: str,
                seq: int) -> dict[str, Any]:
    """The ``state`` frame (module docstring): non-finite numbers become null, never NaN in the JSON."""
    ego: dict[str, Any] = {}
    dash: dict[str, Any] = {"speed_kmh": None, "rpm": None, "gear": None, "time_headway_s": None,
                            "condition": condition}
    t = 0.0
    if v is not None:
        t = v.t
        ego = {"stamp_ns": v.stamp_ns, "x": _finite(v.x), "y": _finite(v.y), "z": _finite(v.z),
               "yaw": _finite(v.yaw),
               "pitch": _finite(v.pitch), "roll": _finite(v.roll), "speed": _finite(v.speed),
               "rpm": _finite(v.engine_rpm), "gear": v.gear, "throttle": _finite(throttle)}
        dash.update(speed_kmh=_finite(v.speed * KMH_PER_MPS), rpm=_finite(v.engine_rpm), gear=v.gear)
    vehicles: list[dict[str, Any]] = []
    me = ego_id(cabin, tr)
    if tr is not None:
        t = max(t, tr.t)
        head = next((e for e in tr.egos if e.cabin == cabin), None)
        if head is not None and head.time_headway is not None:
            dash["time_headway_s"] = _finite(head.time_headway)
        vehicles = [{"id": tv.id, "x": _finite(tv.x), "y": _finite(tv.y), "z": _finite(tv.z),
                     "yaw": _finite(tv.yaw), "length": tv.length, "width": tv.width, "speed": _finite(tv.speed),
                     "brake_light": tv.brake_light} for tv in tr.vehicles]
    return {"type": "state", "seq": seq, "t": t, "ego": ego, "dash": dash, "ego_id": me, "vehicles": vehicles}


class InputError(ValueError):
    """A desk's input message that is not one: the reason in one line."""


def _unit(d: dict[str, Any], key: str) -> float:
    v = d.get(key, 0.0)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not 0.0 <= v <= 1.0:
        raise InputError(f"{key} must be a number in [0, 1], got {v!r}")
    return float(v)


def driver_input(text: str | bytes, t: float) -> DriverInput:
    """The DriverInput of a desk's ``input`` frame at time ``t`` [s]; InputError says why it is not one."""
    try:
        d = json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"not JSON: {exc}") from None
    if not isinstance(d, dict) or d.get("type") != "input":
        raise InputError("expected an object with type 'input'")
    steer = d.get("steer", 0.0)
    if isinstance(steer, bool) or not isinstance(steer, int | float) or not math.isfinite(steer) \
            or abs(steer) > STEER_MAX_RAD:
        raise InputError(f"steer must be a finite angle within ±{STEER_MAX_RAD:g} rad, got {steer!r}")
    gear = d.get("gear", 1)
    if isinstance(gear, bool) or not isinstance(gear, int) or not -1 <= gear <= 8:
        raise InputError(f"gear must be an integer in [-1, 8], got {gear!r}")
    return DriverInput(t=t, throttle=_unit(d, "throttle"), brake=_unit(d, "brake"), clutch=_unit(d, "clutch"),
                       gear=gear, steer=float(steer), source="browser")
