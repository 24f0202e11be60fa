"""The drives' object dictionary as the emulator and the gateway both see it (pure; reads EDS files on request).

* Object indexes of CiA 301 (communication) and CiA 402 (drive profile, IEC 61800-7-201) used by minisim.
* Controlword / statusword bits (CiA 402 §6.2, IEC 61800-7-201 Tables 27 and 30).
* PDO layouts: the mapping objects 0x1600/0x1A00/0x1A01 decoded into ``struct`` formats, from the OD defaults or
  from whatever a master wrote (:func:`pdo_layout`), and the default mapping of the EDS files.
* :class:`AxisScale`: increments ↔ SI from the factor group 0x608F/0x6091/0x6092 and the rated current and
  torque 0x6075/0x6076, readable from an OD (:meth:`AxisScale.from_od`) or by SDO (:meth:`AxisScale.from_reader`
  with :func:`sdo_reader`), so a master derives the same factors as the drive.

The EDS files are ``config/drives/{rail,seat,wheel}.eds`` (node ids 1, 2, 3).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import canopen
from canopen import objectdictionary as cod

from services.common.params import CONFIG_DIR

EDS_DIR = CONFIG_DIR / "drives"

# --- axes ------------------------------------------------------------------------------------------

AXES: tuple[str, ...] = ("rail", "seat", "wheel")
NODE_IDS: dict[str, int] = {"rail": 1, "seat": 2, "wheel": 3}

MODE_NONE = 0
MODE_CSP = 8    # cyclic synchronous position
MODE_CSV = 9    # cyclic synchronous velocity (not supported by the emulator)
MODE_CST = 10   # cyclic synchronous torque
AXIS_MODES: dict[str, int] = {"rail": MODE_CSP, "seat": MODE_CSP, "wheel": MODE_CST}
SUPPORTED_MODE_BITS: dict[int, int] = {MODE_CSP: 1 << 7, MODE_CSV: 1 << 8, MODE_CST: 1 << 9}  # 0x6502 bits

# --- object indexes --------------------------------------------------------------------------------

DEVICE_TYPE = 0x1000             # U32, 0x00020192: CiA 402 (0x0192), servo drive (0x02 in bits 16..23)
DEVICE_TYPE_VALUE = 0x00020192
ERROR_REGISTER = 0x1001          # U8
PRE_DEFINED_ERROR_FIELD = 0x1003  # ARRAY U32: sub 0 number of errors (write 0 clears), 1 newest .. 8 oldest
COB_ID_SYNC = 0x1005             # U32
DEVICE_NAME = 0x1008
COB_ID_EMCY = 0x1014             # U32, 0x80 + node id
COMM_CYCLE_PERIOD = 0x1006       # U32 [µs]: the SYNC period; the emulated drive advances this much per SYNC
CONSUMER_HEARTBEAT = 0x1016      # ARRAY U32: bits 16..23 node id, 0..15 time [ms]
PRODUCER_HEARTBEAT = 0x1017      # U16 [ms]
IDENTITY = 0x1018
SYNC_COUNTER_OVERFLOW = 0x1019   # U8: 0 SYNC without data, 2..240 SYNC with a counter byte 1..value (CiA 301)
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO1_MAP = 0x1800, 0x1A00
TPDO2_COMM, TPDO2_MAP = 0x1801, 0x1A01

ERROR_CODE = 0x603F              # U16
CONTROLWORD = 0x6040             # U16
STATUSWORD = 0x6041              # U16
QUICK_STOP_OPTION = 0x605A       # I16
SHUTDOWN_OPTION = 0x605B         # I16
DISABLE_OPERATION_OPTION = 0x605C  # I16
HALT_OPTION = 0x605D             # I16
FAULT_REACTION_OPTION = 0x605E   # I16
MODES_OF_OPERATION = 0x6060      # I8
MODES_DISPLAY = 0x6061           # I8
POSITION_ACTUAL = 0x6064         # I32 [inc]
FOLLOWING_ERROR_WINDOW = 0x6065  # U32 [inc]; 0xFFFFFFFF switches following-error monitoring off
FOLLOWING_ERROR_TIMEOUT = 0x6066  # U16 [ms]
VELOCITY_ACTUAL = 0x606C         # I32 [inc/s]
TARGET_TORQUE = 0x6071           # I16 [‰ of rated torque]
MAX_TORQUE = 0x6072              # U16 [‰]
RATED_CURRENT = 0x6075           # U32 [mA]
RATED_TORQUE = 0x6076            # U32 [mN·m]
TORQUE_ACTUAL = 0x6077           # I16 [‰ of rated torque]
CURRENT_ACTUAL = 0x6078          # I16 [‰ of rated current]
TARGET_POSITION = 0x607A         # I32 [inc]
SOFTWARE_POSITION_LIMIT = 0x607D  # ARRAY I32: 1 min, 2 max [inc]
QUICK_STOP_DECELERATION = 0x6085  # U32 [inc/s²]
ENCODER_RESOLUTION = 0x608F      # ARRAY U32: 1 increments, 2 motor revolutions
GEAR_RATIO = 0x6091              # ARRAY U32: 1 motor revolutions, 2 shaft revolutions
FEED_CONSTANT = 0x6092           # ARRAY U32: 1 feed [µm | µrad], 2 shaft revolutions
INTERPOLATION_TIME_PERIOD = 0x60C2  # RECORD: 1 value U8, 2 index I8; period = value · 10^index s
FOLLOWING_ERROR_ACTUAL = 0x60F4  # I32 [inc]
SUPPORTED_DRIVE_MODES = 0x6502   # U32
# manufacturer objects of the emulator
HAND_TORQUE = 0x2000             # I32 [mN·m] driver's hand torque on the wheel (emulator input)
END_STOP_HITS = 0x2001           # U32
SYNC_COUNT = 0x2002              # U32

# --- controlword / statusword bits (IEC 61800-7-201 Tables 27, 30; CiA 402-2 §6.2) --------------------

CW_SWITCH_ON = 0x0001
CW_ENABLE_VOLTAGE = 0x0002
CW_QUICK_STOP = 0x0004           # active low: 0 requests a quick stop
CW_ENABLE_OPERATION = 0x0008
CW_FAULT_RESET = 0x0080          # acts on its 0 → 1 edge
CW_HALT = 0x0100

SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020           # active low: 0 while a quick stop is active
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200               # controlword is processed (always 1 in the emulator)
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800       # software position limit or current/torque limit active
SW_OMS12 = 0x1000                # CSP/CST: 1 = target is used as input ("target ignored" when 0)
SW_OMS13 = 0x2000                # CSP: following error

# --- EMCY (CiA 301 §7.2.7.1 codes; CiA 402 Table 4; 0x1001 error register bits) ------------------------

EMCY_NO_ERROR = 0x0000
EMCY_FOLLOWING_ERROR = 0x8611
EMCY_POSITION_LIMIT = 0x8612     # hard end stop hit (the emulator's mechanical stops) or position limit
EMCY_OVER_CURRENT = 0x2310       # continuous over-current (i²t)
EMCY_HEARTBEAT = 0x8130          # life guard / heartbeat consumer timeout
EMCY_SYNC_LENGTH = 0x8240        # unexpected SYNC data length (CiA 301 emergency error codes)
ERR_REG_GENERIC = 0x01
ERR_REG_CURRENT = 0x02
ERR_REG_COMMUNICATION = 0x10
ERR_REG_MANUFACTURER = 0x80
EMCY_ERROR_REGISTER: dict[int, int] = {
    EMCY_FOLLOWING_ERROR: ERR_REG_GENERIC | ERR_REG_MANUFACTURER,
    EMCY_POSITION_LIMIT: ERR_REG_GENERIC | ERR_REG_MANUFACTURER,
    EMCY_OVER_CURRENT: ERR_REG_GENERIC | ERR_REG_CURRENT,
    EMCY_HEARTBEAT: ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
    EMCY_SYNC_LENGTH: ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
}
ERROR_FIELD_SIZE = 8             # sub-indexes 1..8 of 0x1003 in the EDS files

# --- SDO abort codes (CiA 301 §7.2.4.3.17) -------------------------------------------------------------

ABORT_READ_ONLY = 0x06010002
ABORT_MAPPING = 0x06040041
ABORT_VALUE_RANGE = 0x06090030   # value range of parameter exceeded
ABORT_DEVICE_STATE = 0x08000022  # data cannot be transferred or stored because of the present device state
ABORT_NO_DATA = 0x08000024       # no data available (e.g. an empty sub-index of 0x1003)


def interpolation_period(cycle_us: int) -> tuple[int, int]:
    """0x60C2 (value U8, index I8) for a period of ``cycle_us`` µs: value · 10^index s, exact when a value of at
    most 255 can express it (1000 µs → (1, −3), 2000 → (2, −3), 1500 → (15, −4)), else the nearest (3333 → (33,
    −4), 1 % off). ValueError outside 1 µs .. 255 s."""
    if not 1 <= cycle_us <= 255_000_000:
        raise ValueError(f"interpolation period {cycle_us} µs outside 1 µs .. 255 s")
    value, index = cycle_us, -6
    while (value % 10 == 0 and value >= 10) or value > 255:
        value, index = (value // 10 if value % 10 == 0 else round(value / 10)), index + 1
    return value, index


def interpolation_seconds(value: int, index: int) -> float:
    """The 0x60C2 period [s] of (value, index)."""
    return value * 10.0 ** index

# --- EDS -------------------------------------------------------------------------------------------


def eds_path(axis: str, eds_dir: str | Path | None = None) -> Path:
    """``<eds_dir>/<axis>.eds`` (default ``config/drives``); unknown axes raise ValueError."""
    if axis not in NODE_IDS:
        raise ValueError(f"unknown axis {axis!r}: expected one of {', '.join(AXES)}")
    return Path(eds_dir if eds_dir is not None else EDS_DIR) / f"{axis}.eds"


def load_od(axis: str, eds_dir: str | Path | None = None, node_id: int | None = None) -> cod.ObjectDictionary:
    """The object dictionary of ``axis`` from its EDS file (node id: the axis's own unless given)."""
    path = eds_path(axis, eds_dir)
    if not path.is_file():
        raise FileNotFoundError(2, "EDS file not found", str(path))
    return canopen.objectdictionary.import_od(str(path), node_id if node_id is not None else NODE_IDS[axis])


Reader = Callable[[int, int], int]
"""``read(index, subindex) -> int``: one numeric object (subindex 0 for plain variables)."""


def od_variable(od: cod.ObjectDictionary, index: int, subindex: int = 0) -> cod.ODVariable:
    """The variable ``index:subindex`` of ``od`` (a plain variable ignores ``subindex`` 0); KeyError if absent."""
    obj = od[index]
    if isinstance(obj, cod.ODVariable):
        if subindex != 0:
            raise KeyError(f"0x{index:04X} has no sub-index {subindex}")
        return obj
    return obj[subindex]


def od_reader(od: cod.ObjectDictionary) -> Reader:
    """A reader of the values in ``od`` itself (ParameterValue, else DefaultValue; 0 when neither)."""

    def read(index: int, subindex: int) -> int:
        var = od_variable(od, index, subindex)
        value = var.value if var.value is not None else var.default
        return int(value) if value is not None else 0

    return read


def sdo_reader(node: Any) -> Reader:
    """A reader by SDO uploads from a canopen node (``RemoteNode`` from a master; ``LocalNode`` works too)."""

    def read(index: int, subindex: int) -> int:
        var = node.sdo[index] if isinstance(node.object_dictionary[index], cod.ODVariable) else \
            node.sdo[index][subindex]
        return int(var.raw)

    return read


# --- scale factors ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AxisScale:
    """Increments ↔ SI of one axis (CiA 402 factor group, IEC 61800-7-201 §6.6.1).

    SI per increment = feed·1e-6 / feed_shaft_revs / ((increments/motor_revs) · (gear_motor/gear_shaft)):
    rail 0.025 m / 4096 = 6.1035 µm; seat 0.03125 rad (one 5 mm screw turn on the 0.16 m lever) / (4096·5);
    wheel 2π rad / 4096. Velocities and accelerations use the same factor per second (squared).
    """

    increments: int = 4096          # 0x608F:1 encoder increments …
    motor_revs: int = 1             # 0x608F:2 … per motor revolutions
    gear_motor_revs: int = 1        # 0x6091:1
    gear_shaft_revs: int = 1        # 0x6091:2
    feed: int = 25_000              # 0x6092:1 [µm | µrad] per …
    feed_shaft_revs: int = 1        # 0x6092:2 … shaft revolutions
    rated_current: float = 1.0      # 0x6075 [A]
    rated_torque: float = 1.0       # 0x6076 [N·m]
    per_increment: float = field(init=False, repr=False, compare=False)
    """SI position unit (m or rad) per increment (from the fields above; every feedback sample uses it)."""

    def __post_init__(self) -> None:
        for name in ("increments", "motor_revs", "gear_motor_revs", "gear_shaft_revs", "feed", "feed_shaft_revs"):
            if getattr(self, name) <= 0:
                raise ValueError(f"AxisScale.{name} must be positive, got {getattr(self, name)}")
        if not (self.rated_current > 0 and self.rated_torque > 0):
            raise ValueError("rated current and torque (0x6075, 0x6076) must be positive")
        object.__setattr__(self, "per_increment", (self.feed * 1e-6 / self.feed_shaft_revs) / (
            (self.increments / self.motor_revs) * (self.gear_motor_revs / self.gear_shaft_revs)))

    @property
    def motor_rad_per_unit(self) -> float:
        """Motor shaft angle [rad] per SI unit of axis position (2π·motor revolutions per unit)."""
        return 2.0 * math.pi * (self.gear_motor_revs / self.gear_shaft_revs) * self.feed_shaft_revs / (
            self.feed * 1e-6)

    def to_increments(self, x: float) -> int:
        """Position (or velocity, acceleration) in SI → increments (per s, per s²), rounded to nearest."""
        return round(x / self.per_increment)

    def from_increments(self, n: float) -> float:
        return n * self.per_increment

    def torque_to_permille(self, torque: float) -> int:
        """Torque [N·m] → ‰ of the rated torque, saturated to I16."""
        return _sat16(round(torque / self.rated_torque * 1000.0))

    def torque_from_permille(self, permille: float) -> float:
        return permille * self.rated_torque / 1000.0

    def current_to_permille(self, current: float) -> int:
        """Current [A] → ‰ of the rated current, saturated to I16."""
        return _sat16(round(current / self.rated_current * 1000.0))

    def current_from_permille(self, permille: float) -> float:
        return permille * self.rated_current / 1000.0

    @classmethod
    def from_reader(cls, read: Reader) -> AxisScale:
        """The factors from any reader (OD values or SDO uploads)."""
        return cls(
            increments=read(ENCODER_RESOLUTION, 1), motor_revs=read(ENCODER_RESOLUTION, 2),
            gear_motor_revs=read(GEAR_RATIO, 1), gear_shaft_revs=read(GEAR_RATIO, 2),
            feed=read(FEED_CONSTANT, 1), feed_shaft_revs=read(FEED_CONSTANT, 2),
            rated_current=read(RATED_CURRENT, 0) / 1000.0, rated_torque=read(RATED_TORQUE, 0) / 1000.0,
        )

    @classmethod
    def from_od(cls, od: cod.ObjectDictionary) -> AxisScale:
        """The factors from the values in an object dictionary (e.g. ``load_od('rail')``)."""
        return cls.from_reader(od_reader(od))


def _sat16(v: int) -> int:
    return -32768 if v < -32768 else 32767 if v > 32767 else v


# --- PDO layouts -----------------------------------------------------------------------------------

_STRUCT_CODES: dict[int, str] = {
    cod.BOOLEAN: "?", cod.INTEGER8: "b", cod.UNSIGNED8: "B", cod.INTEGER16: "h", cod.UNSIGNED16: "H",
    cod.INTEGER32: "i", cod.UNSIGNED32: "I", cod.INTEGER64: "q", cod.UNSIGNED64: "Q",
    cod.REAL32: "f", cod.REAL64: "d",
}
PDO_DISABLED = 0x80000000        # COB-ID bit 31: PDO not valid


class PdoMappingError(ValueError):
    """A PDO mapping that cannot be used (unknown or unmappable object, wrong length, more than 8 bytes)."""


@dataclass(frozen=True, slots=True)
class Mapped:
    """One mapped object: CiA 301 mapping entry 0xIIIISSLL (index, sub-index, length in bits)."""

    index: int
    subindex: int
    bits: int


def mapping_value(m: Mapped) -> int:
    """The U32 written into a mapping sub-index for ``m``."""
    return (m.index << 16) | (m.subindex << 8) | m.bits


def mapped_from_value(value: int) -> Mapped:
    return Mapped((value >> 16) & 0xFFFF, (value >> 8) & 0xFF, value & 0xFF)


@dataclass(frozen=True, slots=True)
class PdoLayout:
    """One PDO as configured: COB-ID, transmission type, mapped objects and their little-endian struct format."""

    cob_id: int
    transmission_type: int
    entries: tuple[Mapped, ...]
    fmt: str
    """``struct`` format of the payload, e.g. ``'<HiH'`` for statusword + position + torque."""

    @property
    def valid(self) -> bool:
        return not self.cob_id & PDO_DISABLED

    @property
    def can_id(self) -> int:
        return self.cob_id & 0x7FF

    @property
    def size(self) -> int:
        return struct.calcsize(self.fmt)

    def packer(self) -> struct.Struct:
        return struct.Struct(self.fmt)


# default mappings of the EDS files (the gateway writes exactly these at boot)
RPDO1_CSP: tuple[Mapped, ...] = (Mapped(CONTROLWORD, 0, 16), Mapped(TARGET_POSITION, 0, 32))
RPDO1_CST: tuple[Mapped, ...] = (Mapped(CONTROLWORD, 0, 16), Mapped(TARGET_TORQUE, 0, 16))
TPDO1_DEFAULT: tuple[Mapped, ...] = (Mapped(STATUSWORD, 0, 16), Mapped(POSITION_ACTUAL, 0, 32),
                                     Mapped(TORQUE_ACTUAL, 0, 16))
TPDO2_DEFAULT: tuple[Mapped, ...] = (Mapped(VELOCITY_ACTUAL, 0, 32),)
PDO_BASES: dict[int, int] = {RPDO1_COMM: 0x200, TPDO1_COMM: 0x180, TPDO2_COMM: 0x280}


def default_rpdo1(axis: str) -> tuple[Mapped, ...]:
    return RPDO1_CST if AXIS_MODES[axis] == MODE_CST else RPDO1_CSP


def default_mapping(axis: str) -> dict[int, tuple[Mapped, ...]]:
    """Mapping index → mapped objects of the default mapping of ``axis``."""
    return {RPDO1_MAP: default_rpdo1(axis), TPDO1_MAP: TPDO1_DEFAULT, TPDO2_MAP: TPDO2_DEFAULT}


def check_mapping(od: cod.ObjectDictionary, entries: tuple[Mapped, ...]) -> str:
    """The struct format of ``entries`` mapped in a PDO of ``od``; PdoMappingError if they cannot be."""
    codes = ["<"]
    total = 0
    for m in entries:
        try:
            var = od_variable(od, m.index, m.subindex)
        except KeyError:
            raise PdoMappingError(f"0x{m.index:04X}:{m.subindex} is not in the object dictionary") from None
        if not var.pdo_mappable:
            raise PdoMappingError(f"0x{m.index:04X}:{m.subindex} cannot be mapped into a PDO")
        code = _STRUCT_CODES.get(var.data_type) if var.data_type is not None else None
        if code is None or struct.calcsize("<" + code) * 8 != m.bits:
            raise PdoMappingError(f"0x{m.index:04X}:{m.subindex} is {len(var)} bits, mapped as {m.bits}")
        codes.append(code)
        total += m.bits
    if total > 64:
        raise PdoMappingError(f"PDO mapping of {total} bits exceeds 8 bytes")
    return "".join(codes)


def pdo_layout(od: cod.ObjectDictionary, comm_index: int, map_index: int, read: Reader | None = None) -> PdoLayout:
    """The layout of the PDO at ``comm_index``/``map_index`` as ``read`` (default: the OD values) has it."""
    r = read or od_reader(od)
    n = r(map_index, 0)
    if not 0 <= n <= 8:
        raise PdoMappingError(f"0x{map_index:04X}: {n} mapped objects (at most 8)")
    entries = tuple(mapped_from_value(r(map_index, k)) for k in range(1, n + 1))
    return PdoLayout(cob_id=r(comm_index, 1), transmission_type=r(comm_index, 2), entries=entries,
                     fmt=check_mapping(od, entries))
