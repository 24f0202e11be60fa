"""Every Zenoh key expression of minisim, and nothing else spells one.

Layout (DESIGN.md):

* ``minisim/<cabin>/<service>/<topic>`` — data local to one cabin;
* ``minisim/world/<topic>`` — shared by every cabin of one SUMO world;
* ``minisim/<cabin>/alive/<service>`` — liveliness token of a running service;
* ``minisim/<cabin>/<service>/status`` — queryable answering with a :class:`~services.common.messages.Status`;
* ``minisim/<cabin>/<service>/log`` — the service's log records (INFO and above), recorded with the data;
* ``minisim/<cabin>/<service>/params`` — queryable answering with the service's effective parameters (JSON).

The cabin id defaults to ``cab0``. Cabin and service ids are single key chunks: letters, digits, ``_`` and
``-`` only, so they can never inject wildcards or extra chunks.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "minisim"
WORLD = "world"
DEFAULT_CABIN = "cab0"

_CHUNK = re.compile(r"^[A-Za-z0-9_-]+$")


class InvalidIdError(ValueError):
    """An id that cannot be used as one key chunk."""


def check_chunk(value: str, what: str) -> str:
    """Return ``value`` if it is a valid single key chunk, else raise naming ``what``."""
    if not _CHUNK.match(value) or value == WORLD:
        raise InvalidIdError(
            f"invalid {what} {value!r}: use letters, digits, '_' or '-' (and not {WORLD!r})"
        )
    return value


# --- world keys -------------------------------------------------------------------------------------

WORLD_TRAFFIC = f"{ROOT}/{WORLD}/traffic"
"""Every vehicle of the SUMO world plus per-ego headway data (published at 100 Hz)."""

WORLD_ROAD = f"{ROOT}/{WORLD}/road"
"""Queryable: road geometry (lane centre lines, widths, spawn pose)."""

ALL = f"{ROOT}/**"
"""Every minisim key (the recorder's default)."""


@dataclass(frozen=True, slots=True)
class CabinKeys:
    """The keys of one cabin. ``CabinKeys("cab1").vehicle_state == "minisim/cab1/vehicle/state"``."""

    cabin: str = DEFAULT_CABIN

    def __post_init__(self) -> None:
        check_chunk(self.cabin, "cabin id")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.cabin}"

    @property
    def driver_input(self) -> str:
        return f"{self.prefix}/driver/input"

    @property
    def vehicle_state(self) -> str:
        return f"{self.prefix}/vehicle/state"

    @property
    def platform_setpoint(self) -> str:
        return f"{self.prefix}/cueing/platform_setpoint"

    @property
    def seat_setpoint(self) -> str:
        return f"{self.prefix}/seat/setpoint"

    @property
    def haptics_torque(self) -> str:
        return f"{self.prefix}/haptics/torque"

    @property
    def drives_state(self) -> str:
        return f"{self.prefix}/drives/state"

    @property
    def estop(self) -> str:
        return f"{self.prefix}/safety/estop"

    @property
    def gateway_command(self) -> str:
        return f"{self.prefix}/gateway_can/command"

    def status(self, service: str) -> str:
        return f"{self.prefix}/{check_chunk(service, 'service name')}/status"

    def params(self, service: str) -> str:
        return f"{self.prefix}/{check_chunk(service, 'service name')}/params"

    @property
    def all_params(self) -> str:
        return f"{self.prefix}/*/params"

    @property
    def all_status(self) -> str:
        return f"{self.prefix}/*/status"

    def log(self, service: str) -> str:
        return f"{self.prefix}/{check_chunk(service, 'service name')}/log"

    def alive(self, service: str) -> str:
        return f"{self.prefix}/alive/{check_chunk(service, 'service name')}"

    @property
    def all_alive(self) -> str:
        return f"{self.prefix}/alive/*"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"


def service_of_alive_key(key: str) -> tuple[str, str] | None:
    """``"minisim/cab0/alive/vehicle"`` → ``("cab0", "vehicle")``; ``None`` for any other key."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == ROOT and parts[2] == "alive":
        return parts[1], parts[3]
    return None


def service_of_status_key(key: str) -> tuple[str, str] | None:
    """``"minisim/cab0/vehicle/status"`` → ``("cab0", "vehicle")``; ``None`` for any other key."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == ROOT and parts[3] == "status" and parts[1] != WORLD:
        return parts[1], parts[2]
    return None


# Topic suffixes (the part of a cabin key after the cabin id) → message type name in messages.py.
# The recorder uses this to give each channel its schema; world keys are matched whole.
CABIN_TOPIC_TYPES: dict[str, str] = {
    "driver/input": "DriverInput",
    "vehicle/state": "VehicleState",
    "cueing/platform_setpoint": "PlatformSetpoint",
    "seat/setpoint": "SeatSetpoint",
    "haptics/torque": "HapticsTorque",
    "drives/state": "DrivesState",
    "safety/estop": "EStop",
    "gateway_can/command": "GatewayCommand",
}
WORLD_KEY_TYPES: dict[str, str] = {
    WORLD_TRAFFIC: "WorldTraffic",
    WORLD_ROAD: "RoadGeometry",  # a queryable on the bus; the recorder writes its answer once, the replay serves it
}


def message_type_name(key: str) -> str | None:
    """Name of the message type carried on a concrete ``key``, or ``None`` when the key is not minisim's."""
    if key in WORLD_KEY_TYPES:
        return WORLD_KEY_TYPES[key]
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == ROOT and parts[1] != WORLD:
        svc, _, topic = parts[2].partition("/")
        if topic == "log" and _CHUNK.match(svc):     # every node's log records (CabinKeys.log)
            return "LogRecord"
        return CABIN_TOPIC_TYPES.get(parts[2])
    return None


def check_key_expr(value: str) -> str:
    """A Zenoh key expression as a CLI option (``--keys``): returned as is, or ValueError with Zenoh's reason in one
    line (``a//b`` once reached Zenoh's declare and hung the recorder's start)."""
    import zenoh

    try:
        zenoh.KeyExpr(value)
    except Exception as exc:       # zenoh.ZError
        raise ValueError(f"invalid key expression {value!r}: {str(exc).splitlines()[0]}") from None
    return value

