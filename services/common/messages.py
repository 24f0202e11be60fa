"""Every message minisim puts on the bus, as msgspec Structs.

Units are SI (m, s, rad, N, N·m, m/s², kg); angles in radians, rates in rad/s. Frames:

* world frame — the traffic network's coordinates (SUMO's x east, y north, z up), yaw counter-clockwise
  from +x;
* vehicle (body) frame — x forward, y left, z up (ISO 8855), origin at the centre of gravity;
* platform frame — x along the rail, forward positive, origin at the rail's neutral (centre) point.

Every message carries ``t`` (simulation time of the sample, s) and ``stamp_ns`` (publisher wall clock,
``time.time_ns()``, when it was published), so latency can be measured hop by hop.

The wire encoding is JSON via msgspec (:func:`encode` / :func:`decode`). Decoding validates: types,
ranges (e.g. pedals in [0, 1]) and finiteness — every ``float`` field must be finite; a quantity that may
legitimately be undefined (time to collision without a leader) is ``float | None``. Construction validates
finiteness too, so a publisher that computed a NaN gets a ``ValueError`` naming the field instead of
sending it. Unknown fields are ignored, so a newer publisher can add fields without breaking older
subscribers.
"""

from __future__ import annotations

import copy
import itertools
import math
import operator
import types
import typing
from collections.abc import Iterator
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from services.common.physics import G

Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
"""A normalised quantity in [0, 1] (pedal travel)."""

PHYS_LIMIT = 1e7
"""Bound of every float of a message at decode: generous for any SI quantity of a cabin (10 000 km, 116 days of
simulation, 10⁷ m/s²), small enough that no arithmetic on it overflows (``{"t": 1e308}`` once passed decoding and
killed cueing and seat with an OverflowError)."""

Phys = Annotated[float, msgspec.Meta(ge=-PHYS_LIMIT, le=PHYS_LIMIT)]
"""A finite physical quantity, |x| ≤ PHYS_LIMIT."""

NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=PHYS_LIMIT)]

Text = Annotated[str, msgspec.Meta(max_length=256)]
"""A short free text (a reason, an identity): logged and carried in ``drives/state``, so bounded."""


def _float_fields(cls: type) -> tuple[tuple[str, str], ...]:
    """(name, kind) of the fields that hold floats: 'f' float, 'o' optional float, 'l' list, 'd' dict values."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out: list[tuple[str, str]] = []
    for name in getattr(cls, "__struct_fields__", ()):
        tp = hints[name]
        if typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
        origin = typing.get_origin(tp)
        args = tuple(typing.get_args(a)[0] if typing.get_origin(a) is Annotated else a for a in typing.get_args(tp))
        if tp is float:
            out.append((name, "f"))
        elif origin in (typing.Union, types.UnionType) and float in args:
            out.append((name, "o"))
        elif origin in (list, tuple) and args and args[0] is float:
            out.append((name, "l"))
        elif origin is dict and len(args) == 2 and (args[1] is float or float in typing.get_args(args[1])):
            out.append((name, "d"))
    return tuple(out)


class _Checker:
    """Finiteness check of one Struct class: a C-speed fast path, a named error on the slow path.

    The fast path adds up every float of the object (``attrgetter`` + ``sum``): a NaN or an infinity makes
    the sum non-finite. A non-finite sum can also come from finite values that overflow, so only then are
    the fields checked one by one, which names the culprit (or finds none).
    """

    __slots__ = ("dicts", "fields", "getter", "lists", "optionals")

    def __init__(self, cls: type) -> None:
        self.fields = list(_float_fields(cls))
        plain = [n for n, k in self.fields if k == "f"]
        self.getter = operator.attrgetter(*plain, plain[0]) if plain else None  # two names: always a tuple
        self.lists = [n for n, k in self.fields if k == "l"]
        self.optionals = [n for n, k in self.fields if k == "o"]
        self.dicts = [n for n, k in self.fields if k == "d"]

    def check(self, obj: object) -> None:
        total = sum(self.getter(obj)) if self.getter is not None else 0.0
        for n in self.lists:
            total += sum(getattr(obj, n))
        for n in self.optionals:
            v = getattr(obj, n)
            if v is not None:
                total += v
        for n in self.dicts:
            total += sum(v for v in getattr(obj, n).values() if isinstance(v, float))
        if not math.isfinite(total):
            self._slow(obj, self.fields)

    @staticmethod
    def _slow(obj: object, fields: list[tuple[str, str]]) -> None:
        cname = type(obj).__name__
        for name, kind in fields:
            value = getattr(obj, name)
            if kind == "f":
                if not math.isfinite(value):
                    raise ValueError(f"{cname}.{name} must be finite, got {value!r}")
            elif kind == "o":
                if value is not None and not math.isfinite(value):
                    raise ValueError(f"{cname}.{name} must be finite or null, got {value!r}")
            elif kind == "l":
                for i, item in enumerate(value):
                    if not math.isfinite(item):
                        raise ValueError(f"{cname}.{name}[{i}] must be finite, got {item!r}")
            else:
                for key, item in value.items():
                    if isinstance(item, float) and not math.isfinite(item):
                        raise ValueError(f"{cname}.{name}[{key!r}] must be finite, got {item!r}")


_checkers: dict[type, _Checker] = {}


def _check_finite(obj: object) -> None:
    cls = type(obj)
    checker = _checkers.get(cls)
    if checker is None:
        checker = _checkers[cls] = _Checker(cls)
    checker.check(obj)


class Message(msgspec.Struct, kw_only=True):
    """Base of every bus message: a time stamp pair and finiteness checking of float fields."""

    t: Phys = 0.0
    """Simulation time of the sample [s]."""
    stamp_ns: int = 0
    """Publisher wall clock when published [ns since the Unix epoch]."""

    def __post_init__(self) -> None:
        _check_finite(self)


class Part(msgspec.Struct, kw_only=True):
    """Base of a nested part of a message (no time stamps of its own); floats must be finite."""

    def __post_init__(self) -> None:
        _check_finite(self)


# --- driver ----------------------------------------------------------------------------------------


class DriverInput(Message, kw_only=True):
    """What the driver does with the controls (``minisim/<cabin>/driver/input``)."""

    throttle: Unit = 0.0
    """Accelerator pedal travel, 0 released … 1 floored [-]."""
    brake: Unit = 0.0
    """Brake pedal travel, 0 released … 1 floored [-]."""
    clutch: Unit = 0.0
    """Clutch pedal travel, 0 released (engaged) … 1 fully down (disengaged) [-]."""
    gear: Annotated[int, msgspec.Meta(ge=-1, le=8)] = 0
    """Selected gear: -1 reverse, 0 neutral, 1… forward (automatic mode: any gear >= 1 means drive)."""
    steer: Phys = 0.0
    """Steering-wheel angle, positive to the left (counter-clockwise) [rad]."""
    buttons: int = 0
    """Bit field of cabin buttons (bit 0 horn, bit 1 start, bit 2 indicator left, bit 3 indicator right)."""
    source: str = "auto"
    """Where the input comes from: 'auto' (driver model), 'replay', 'cabin' (CAN), 'browser'."""


# --- vehicle ---------------------------------------------------------------------------------------


class VehicleState(Message, kw_only=True):
    """State of the simulated car (``minisim/<cabin>/vehicle/state``), published at 250 Hz (integrated at 1 kHz)."""

    x: Phys = 0.0
    """Centre of gravity, world frame [m]."""
    y: Phys = 0.0
    """Centre of gravity, world frame [m]."""
    z: Phys = 0.0
    """Centre of gravity height above the road reference, world frame [m]."""
    yaw: Phys = 0.0
    """Heading, counter-clockwise from world +x [rad]."""
    pitch: Phys = 0.0
    """Sprung-mass pitch, nose down positive (ISO 8855) [rad]."""
    roll: Phys = 0.0
    """Sprung-mass roll, right side down positive [rad]."""
    vx: Phys = 0.0
    """Longitudinal velocity, vehicle frame [m/s]."""
    vy: Phys = 0.0
    """Lateral velocity, vehicle frame [m/s]."""
    yaw_rate: Phys = 0.0
    """[rad/s]"""
    pitch_rate: Phys = 0.0
    """[rad/s]"""
    roll_rate: Phys = 0.0
    """[rad/s]"""
    ax: Phys = 0.0
    """Longitudinal acceleration of the centre of gravity, vehicle frame [m/s²]."""
    ay: Phys = 0.0
    """Lateral acceleration of the centre of gravity, vehicle frame [m/s²]."""
    speed: NonNegative = 0.0
    """Magnitude of the horizontal velocity [m/s]."""
    head_specific_force: list[Phys] = msgspec.field(default_factory=lambda: [0.0, 0.0, G])
    """Specific force (acceleration minus gravity) at the driver's head, vehicle frame, x/y/z [m/s²]."""
    head_angular_velocity: list[Phys] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Angular velocity of the cabin at the driver's head, vehicle frame, roll/pitch/yaw rates [rad/s]."""
    engine_rpm: NonNegative = 0.0
    """Engine speed [rev/min]."""
    gear: int = 0
    """Engaged gear: -1 reverse, 0 neutral, 1… forward."""
    clutch_state: str = "locked"
    """'locked', 'slipping' or 'open'."""
    stalled: bool = False
    """The engine has stalled (below its minimum speed)."""
    wheel_speeds: list[Phys] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    """Wheel angular speeds FL, FR, RL, RR [rad/s]."""
    aligning_torque: Phys = 0.0
    """Front-axle self-aligning moment about the steering axis [N·m]."""
    steer: Phys = 0.0
    """Steering-wheel angle actually applied [rad]."""
    road_wheel_angle: Phys = 0.0
    """Mean front road-wheel steer angle [rad]."""
    lane: str = ""
    """Lane id in the traffic network, when known."""
    input_stamp_ns: int = 0
    """``stamp_ns`` of the ``driver/input`` the step integrated (0: none): hop by hop, what the gateway
    measures the driver → CAN latency with."""


# --- cueing / seat / haptics -----------------------------------------------------------------------


class PlatformSetpoint(Message, kw_only=True):
    """Motion cueing output for the rail (``minisim/<cabin>/cueing/platform_setpoint``)."""

    position: Phys = 0.0
    """Rail position from neutral, forward positive [m]."""
    velocity: Phys = 0.0
    """[m/s]"""
    acceleration: Phys = 0.0
    """[m/s²]"""
    tilt: Phys = 0.0
    """Tilt-coordination pitch angle, nose up positive [rad] (0 when the platform has no pitch DOF)."""
    tilt_rate: Phys = 0.0
    """[rad/s]"""
    algorithm: str = "classical"
    """Cueing algorithm that produced it."""
    input_stamp_ns: int = 0
    """``stamp_ns`` of the ``driver/input`` this sample's chain started from (0: none): hop by hop, what the gateway
    measures the driver → CAN latency with."""


class SeatSetpoint(Message, kw_only=True):
    """Seat or seat-back tilt setpoint (``minisim/<cabin>/seat/setpoint``)."""

    angle: Phys = 0.0
    """Tilt angle from neutral, backwards positive [rad]."""
    rate: Phys = 0.0
    """[rad/s]"""
    acceleration: Phys = 0.0
    """[rad/s²]"""
    part: str = "seat"
    """'seat' (whole seat) or 'back' (seat back only)."""
    input_stamp_ns: int = 0
    """``stamp_ns`` of the ``driver/input`` this sample's chain started from (0: none): hop by hop, what the gateway
    measures the driver → CAN latency with."""


class HapticsTorque(Message, kw_only=True):
    """Torque command for the steering-wheel motor (``minisim/<cabin>/haptics/torque``)."""

    torque: Phys = 0.0
    """Wheel motor torque, positive counter-clockwise (to the left) [N·m]."""
    injected_damping: NonNegative = 0.0
    """Damping the passivity controller added in this step [N·m·s/rad]."""
    input_stamp_ns: int = 0
    """``stamp_ns`` of the ``driver/input`` this sample's chain started from (0: none): hop by hop, what the gateway
    measures the driver → CAN latency with."""


# --- drives ----------------------------------------------------------------------------------------


class AxisState(Part, kw_only=True):
    """Feedback of one drive axis (rail: m, m/s, m/s²; seat and wheel: rad, rad/s, rad/s²)."""

    name: str
    """'rail', 'seat' or 'wheel'."""
    node_id: int = 0
    """CANopen node id of the drive."""
    position: Phys = 0.0
    """Kalman-filtered position."""
    velocity: Phys = 0.0
    """Kalman-filtered velocity."""
    acceleration: Phys = 0.0
    """Kalman-filtered acceleration."""
    torque: Phys = 0.0
    """Measured motor torque [N·m]."""
    raw_position: Phys = 0.0
    """Encoder position, unfiltered."""
    raw_velocity: Phys = 0.0
    """Tachometer velocity, unfiltered."""
    state: str = "unknown"
    """CiA 402 state name, e.g. 'operation_enabled', 'fault'."""
    fault: str = ""
    """Empty when healthy, otherwise the fault's description."""


class DrivesState(Message, kw_only=True):
    """The platform's actual motion as the gateway sees it (``minisim/<cabin>/drives/state``)."""

    axes: list[AxisState] = msgspec.field(default_factory=list)
    """One entry per axis."""
    mode: str = "idle"
    """Gateway state: 'idle', 'homing', 'running', 'neutral', 'hold', 'quick_stop', 'fault'."""
    fault: str = ""
    """Empty when healthy, otherwise the gateway's fault description."""
    sync_count: int = 0
    """The SYNC cycle whose feedback this state reports (cycles sent since start; the drives advance one period
    per SYNC, so ``sync_count · period`` is the drives' own time)."""
    missed_syncs: int = 0
    """SYNC cycles skipped since start (the gateway's loop stalled longer than its catch-up bound)."""
    estop: bool = False
    """True while an e-stop is latched (acknowledges ``safety/estop``: senders repeat it until they see this)."""
    command_seq: int = 0
    """``seq`` of the last ``gateway_can/command`` answered (acknowledgement for its sender)."""
    command_refused: str = ""
    """Why that command was not carried out (e.g. 'resume refused in mode fault'); empty when it was."""
    estop_seq: int = 0
    """``seq`` of the newest ``safety/estop`` message the gateway took (its sender waits for this echo: a
    ``drives/state`` that merely says ``estop`` proves nothing about *its* request)."""
    estop_refused: str = ""
    """Why that e-stop message was not carried out (a release from a sender who is not an operator)."""


class EStop(Message, kw_only=True):
    """Emergency stop request (``minisim/<cabin>/safety/estop``): triggers the CiA 402 quick stop."""

    active: bool = True
    """True to stop; False to release (the gateway still needs a reset command to run again)."""
    reason: Text = ""
    """Who or what pressed it."""
    seq: Annotated[int, msgspec.Meta(ge=0)] = 0
    """Chosen by the sender (a fresh one per request); ``drives/state.estop_seq`` echoes it. 0: no echo wanted."""
    sender: Text = ""
    """The sender's identity: anyone may press; only an operator identity may release."""


class GatewayCommand(Message, kw_only=True):
    """Operator command to the gateway (``minisim/<cabin>/gateway_can/command``); repeated by its sender until
    ``drives/state`` shows ``command_seq == seq``."""

    command: Literal["reset", "neutral", "resume", "hold"]
    """'reset': clear a fault or a released e-stop and enable again (after the neutral check); 'neutral': return
    to neutral and hold; 'resume': track setpoints again after neutral/hold; 'hold': stop where it is."""
    seq: Annotated[int, msgspec.Meta(ge=1)] = 1
    """Increasing per sender; the gateway ignores a seq it has already carried out."""
    reason: Text = ""
    """Who asked and why (logged by the gateway)."""
    sender: Text = ""
    """The sender's identity: ``reset`` and ``resume`` (which move the platform) are taken only from an operator
    identity; ``neutral`` and ``hold`` (which stop it) from anyone."""


# --- traffic ---------------------------------------------------------------------------------------


class TrafficVehicle(Part, kw_only=True):
    """One vehicle of the SUMO world, centre-of-gravity pose in the world frame."""

    id: str
    """SUMO vehicle id."""
    type: str = "passenger"
    """SUMO vehicle type id."""
    x: Phys = 0.0
    """[m]"""
    y: Phys = 0.0
    """[m]"""
    z: Phys = 0.0
    """[m]"""
    yaw: Phys = 0.0
    """Heading, counter-clockwise from world +x [rad] (not SUMO's navigational angle)."""
    speed: Phys = 0.0
    """[m/s]"""
    acceleration: Phys = 0.0
    """Longitudinal acceleration [m/s²]."""
    length: NonNegative = 4.5
    """[m]"""
    width: NonNegative = 1.8
    """[m]"""
    lane: str = ""
    """SUMO lane id."""
    brake_light: bool = False
    """Brake lights on."""


class EgoHeadway(Part, kw_only=True, omit_defaults=True):
    """Car-following quantities of one cabin's ego vehicle. An undefined quantity (no leader, not closing) is left
    out of the JSON (``omit_defaults``) rather than written ``null``: viewers' schema parsers take one type a
    field."""

    cabin: str
    """Cabin whose ego this is."""
    vehicle_id: str
    """SUMO id of the ego vehicle."""
    leader_id: str = ""
    """Empty when there is no leader in range."""
    gap: Phys | None = None
    """Bumper-to-bumper distance to the leader [m]."""
    time_headway: Phys | None = None
    """gap / ego speed [s]; None at standstill or without a leader."""
    ttc: Phys | None = None
    """Time to collision gap / closing speed [s]; None when not closing."""


class WorldTraffic(Message, kw_only=True):
    """All traffic of the SUMO world (``minisim/world/traffic``), published at 100 Hz."""

    vehicles: list[TrafficVehicle] = msgspec.field(default_factory=list)
    """Every vehicle of the world, egos included."""
    egos: list[EgoHeadway] = msgspec.field(default_factory=list)
    """Car-following quantities of each cabin's ego."""
    collisions: int = 0
    """Collisions SUMO reported since start."""


class LaneShape(Part, kw_only=True):
    """One lane of the road network: centre line and width."""

    id: str
    """SUMO lane id."""
    width: NonNegative = 3.2
    """[m]"""
    xs: list[Phys] = msgspec.field(default_factory=list)
    """Centre-line x coordinates, world frame [m]."""
    ys: list[Phys] = msgspec.field(default_factory=list)
    """Centre-line y coordinates, world frame [m]."""


class RoadGeometry(Message, kw_only=True):
    """Answer of the ``minisim/world/road`` queryable: the road of the traffic world and the ego spawn pose."""

    scenario: str = ""
    """Scenario name."""
    lanes: list[LaneShape] = msgspec.field(default_factory=list)
    """Every lane with its centre line."""
    spawn_lane: str = ""
    """Lane the ego starts on."""
    spawn_x: Phys = 0.0
    """Ego spawn pose, centre of gravity, world frame [m]."""
    spawn_y: Phys = 0.0
    """[m]"""
    spawn_yaw: Phys = 0.0
    """Heading, counter-clockwise from world +x [rad]."""


# --- status ----------------------------------------------------------------------------------------


class KeyStats(Part, kw_only=True):
    """Traffic counters of one key in one service."""

    key: str
    """Key expression."""
    direction: str
    """'pub' or 'sub'."""
    count: int = 0
    """Messages published or delivered."""
    rate_hz: NonNegative = 0.0
    """Rate over the last status window [Hz]."""
    nominal_hz: NonNegative = 0.0
    """The rate the publisher is meant to keep [Hz] (what the run's verdict compares with); 0: no fixed rate
    (commands, events) or a subscriber."""
    dropped: int = 0
    """Samples dropped: malformed ones and, of the valid ones, those the service could not use (``rejected``)
    (subscribers); publish errors (publishers). Samples received = count + dropped − rejected."""
    rejected: int = 0
    """Valid samples (in ``count``) that the service's core could not take, also counted in ``dropped``."""
    last_error: str = ""


class LoopStats(Part, kw_only=True):
    """Timing of a fixed-rate loop (see services.common.loop)."""

    rate_hz: NonNegative = 0.0
    """Nominal rate [Hz]."""
    ticks: int = 0
    """Iterations run."""
    overruns: int = 0
    """Deadlines missed (skipped) because an iteration ran late."""
    period_jitter_p50_us: NonNegative = 0.0
    """Median |actual period − nominal period| [µs]."""
    period_jitter_p99_us: NonNegative = 0.0
    """99th percentile of |actual period − nominal period| [µs]."""
    period_jitter_max_us: NonNegative = 0.0
    """Largest |actual period − nominal period| since start [µs]."""
    lateness_p99_us: NonNegative = 0.0
    """99th percentile of wake-up time after the deadline [µs]."""


class Status(Message, kw_only=True, omit_defaults=True):
    """Answer of a service's status queryable (``minisim/<cabin>/<service>/status``); a node without a loop leaves
    ``loop`` out (``omit_defaults``), as viewers' schema parsers take one type per field."""

    service: str
    """Service name, as in its liveliness token."""
    cabin: str
    """Cabin id."""
    pid: int = 0
    """OS process id."""
    host: str = ""
    """Host name of the machine it runs on."""
    uptime_s: NonNegative = 0.0
    """Seconds since the node started [s]."""
    keys: list[KeyStats] = msgspec.field(default_factory=list)
    """Counters per published or subscribed key."""
    loop: LoopStats | None = None
    """Timing of the node's fixed-rate loop, if it has one."""
    last_error: str = ""
    """Most recent error (malformed payload, failed handler), empty if none."""
    extra: dict[str, float | int | str | bool] = msgspec.field(default_factory=dict)
    """Service-specific figures (e.g. the cueing node's running RMS perceived error)."""


class LogRecord(Message, kw_only=True):
    """A log record of a service (``minisim/<cabin>/<service>/log``), INFO and above: what the recorder keeps with
    the data (and writes as ``foxglove.Log``) instead of a text file on the machine that ran the service.
    ``t`` is the seconds since the node started (a log record has no simulation time)."""

    service: Text = ""
    """Service name of the node that logged it."""
    level: Annotated[int, msgspec.Meta(ge=0, le=100)] = 20
    """Python logging level: 10 DEBUG, 20 INFO, 30 WARNING, 40 ERROR, 50 CRITICAL."""
    name: Text = ""
    """Logger name (e.g. 'minisim.gateway_can')."""
    message: Annotated[str, msgspec.Meta(max_length=4096)] = ""
    """The formatted message (with a traceback's last line when there was one)."""
    file: Text = ""
    """Source file that logged it."""
    line: Annotated[int, msgspec.Meta(ge=0)] = 0
    """Line in that file."""


# --- registry and codec ----------------------------------------------------------------------------

MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        DriverInput,
        VehicleState,
        PlatformSetpoint,
        SeatSetpoint,
        HapticsTorque,
        DrivesState,
        EStop,
        GatewayCommand,
        WorldTraffic,
        RoadGeometry,
        Status,
        LogRecord,
    )
}
"""Every top-level message type by name (the recorder's schema names are ``minisim.<name>``)."""

M = TypeVar("M", bound=msgspec.Struct)

_encoder = msgspec.json.Encoder()
_decoders: dict[type[Any], msgspec.json.Decoder[Any]] = {}


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type; the text says why and where."""


def encode(msg: msgspec.Struct) -> bytes:
    """JSON bytes of a message."""
    return _encoder.encode(msg)


def decoder(cls: type[M]) -> msgspec.json.Decoder[M]:
    """A cached validating JSON decoder for ``cls``."""
    dec = _decoders.get(cls)
    if dec is None:
        dec = msgspec.json.Decoder(cls)
        _decoders[cls] = dec
    return dec


def decode(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode and validate; raise :class:`DecodeError` with the reason (field path included)."""
    try:
        return decoder(cls).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(f"invalid {cls.__name__}: {exc}") from None
    except ValueError as exc:  # raised by __post_init__ (finiteness), wrapped by msgspec in some versions
        raise DecodeError(f"invalid {cls.__name__}: {exc}") from None


class Stamp(msgspec.Struct):
    """Only the time stamps of any message: what the recorder needs to index a payload cheaply."""

    t: float = 0.0
    stamp_ns: int = 0


def _inline_refs(node: Any, defs: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            target = copy.deepcopy(defs[ref.removeprefix("#/$defs/")])
            rest = {k: v for k, v in node.items() if k != "$ref"}
            target.update(rest)
            return _inline_refs(target, defs)
        return {k: _inline_refs(v, defs) for k, v in node.items()}
    if isinstance(node, list):
        return [_inline_refs(v, defs) for v in node]
    return node


def _doc_fields(cls: type) -> Iterator[tuple[str, str]]:
    """(field, docstring) pairs from the attribute docstrings in the class source."""
    import ast
    import inspect

    for klass in reversed(cls.__mro__):
        if not (isinstance(klass, type) and issubclass(klass, msgspec.Struct)) or klass is msgspec.Struct:
            continue
        try:
            tree = ast.parse(inspect.getsource(klass))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for prev, node in itertools.pairwise(body):
            if (
                isinstance(prev, ast.AnnAssign)
                and isinstance(prev.target, ast.Name)
                and isinstance(node, ast.Expr)
                and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)
            ):
                yield prev.target.id, node.value.value


def json_schema(cls: type[msgspec.Struct]) -> dict[str, Any]:
    """Self-contained JSON Schema (draft 2020-12, no ``$ref``) of a message type, with field docs.

    Foxglove / Lichtblick show the descriptions; ``$ref`` is inlined because not every viewer resolves it.
    """
    schema = msgspec.json.schema(cls)
    defs = schema.get("$defs", {})
    for name, sub in defs.items():
        sub_cls = _find_struct(cls, name)
        if sub_cls is not None:
            props = sub.get("properties", {})
            for field, doc in _doc_fields(sub_cls):
                if field in props:
                    props[field]["description"] = " ".join(doc.split())
    out = _viewer_dialect(_inline_refs(schema, defs))
    out.pop("$defs", None)
    out["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    assert isinstance(out, dict)
    return out


def _viewer_dialect(node: Any) -> Any:
    """The subset of JSON Schema that Foxglove's and Lichtblick's message-definition parsers take: one ``type`` per
    field. ``X | None`` (msgspec: ``anyOf [X, null]``) becomes X, the field being optional (not ``required``, left out
    of the JSON when None, see ``omit_defaults``); an ``enum`` gets the ``type`` of its values. Both stay exact
    JSON Schema for the data we write."""
    if isinstance(node, list):
        return [_viewer_dialect(v) for v in node]
    if not isinstance(node, dict):
        return node
    node = {k: _viewer_dialect(v) for k, v in node.items()}
    alts = node.get("anyOf")
    if isinstance(alts, list) and {"type": "null"} in alts and len(alts) == 2:
        (inner,) = [a for a in alts if a != {"type": "null"}]
        node.pop("anyOf")
        if node.get("default", 0) is None:
            node.pop("default")
        node = {**inner, **node}
        node["description"] = (node.get("description", "") + " Absent when undefined.").strip()
    enum = node.get("enum")
    if isinstance(enum, list) and "type" not in node and enum:
        if all(isinstance(v, str) for v in enum):
            node["type"] = "string"
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in enum):
            node["type"] = "integer"
    return node


def _find_struct(root: type, name: str) -> type | None:
    seen: set[type] = set()
    stack: list[Any] = [root]
    while stack:
        tp = stack.pop()
        if typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
        if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
            if tp in seen:
                continue
            seen.add(tp)
            if tp.__name__ == name:
                return tp
            stack.extend(typing.get_type_hints(tp, include_extras=True).values())
        else:
            stack.extend(typing.get_args(tp))
    return None
