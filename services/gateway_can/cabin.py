"""The cabin acquisition board's CAN frames (``config/cabin.dbc``): encode them, decode them into DriverInput.

The paper's commercial version reads the pedals, the gear lever and the buttons with a micro-controller board
on the CAN bus; a real board plugs in by sending the frames of ``config/cabin.dbc`` (standard 11-bit ids,
little-endian signals):

======  =============  ====  =========================================================================
id      name           DLC   content
======  =============  ====  =========================================================================
0x300   CabinPedals    7     throttle, brake, clutch: 16-bit unsigned, scale 1/65535 (0..1); counter
0x301   CabinLever     2     gear: signed 8-bit (-1 reverse, 0 neutral, 1..8); lever mode (2 bits); counter
0x302   CabinButtons   2     horn, start, indicator left, indicator right (bits 0..3); counter
======  =============  ====  =========================================================================

Pedals and lever at 100 Hz, buttons on change and at least at 10 Hz. Every frame carries a 4-bit rolling
counter (bits 48..51 of the pedals, 12..15 of the lever, 8..11 of the buttons), incremented by one per frame
*of that id*, modulo 16. CabinPedals is 7 bytes, not the 6 of the first draft of the contract: three 16-bit
travels fill 6 bytes, and the counter needs a seventh.

:class:`CabinDecoder` never raises on a frame: a wrong DLC, an extended id or remote frame with a cabin id, or
an out-of-range gear is counted in ``malformed`` and ignored; a counter that does not follow the previous
one counts the frames it skipped in ``lost``. Pedal frames older than ``timeout`` (50 ms: five missed frames)
make the decoder :attr:`~CabinDecoder.stale`; a stale decoder reports the throttle released.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import can
import cantools

from services.common.messages import DriverInput
from services.common.params import CONFIG_DIR, ConfigError

DBC_FILE = CONFIG_DIR / "cabin.dbc"

PEDALS_ID = 0x300
LEVER_ID = 0x301
BUTTONS_ID = 0x302
FRAME_LENGTHS = {PEDALS_ID: 7, LEVER_ID: 2, BUTTONS_ID: 2}
"""Data length of each cabin frame [bytes]."""

PEDAL_SCALE = 1.0 / 65535.0
"""[-/increment] Pedal travel per raw count (16-bit, 0..65535 = 0..1)."""

GEAR_MIN, GEAR_MAX = -1, 8
LEVER_MANUAL, LEVER_AUTOMATIC, LEVER_SEQUENTIAL = 0, 1, 2

BUTTON_BITS = ("Horn", "Start", "IndicatorLeft", "IndicatorRight")
"""Button signals by bit of ``DriverInput.buttons`` (bit 0 horn … bit 3 indicator right)."""

STALE_TIMEOUT = 0.050
"""[s] No pedal frame for longer than this → stale (five missed 100 Hz frames)."""

_db_cache: dict[Path, cantools.database.can.Database] = {}


def load_dbc(path: str | Path | None = None) -> cantools.database.can.Database:
    """The cabin database (``config/cabin.dbc`` or ``path``); the shipped file is parsed once and cached."""
    p = Path(path) if path is not None else DBC_FILE
    if path is None and p in _db_cache:
        return _db_cache[p]
    db = cantools.database.load_file(str(p))
    if not isinstance(db, cantools.database.can.Database):
        raise ConfigError(f"{p}: not a CAN database")
    if path is None:
        _db_cache[p] = db
    return db


def _unit(x: float) -> float:
    """Pedal travel clamped to [0, 1]; non-finite → 0 (released)."""
    return min(max(float(x), 0.0), 1.0) if math.isfinite(x) else 0.0


def encode_frames(throttle: float, brake: float, clutch: float, gear: int, buttons: int, counter: int, *,
                  lever_mode: int = LEVER_MANUAL, timestamp: float = 0.0,
                  db: cantools.database.can.Database | None = None) -> list[can.Message]:
    """The three cabin frames (pedals, lever, buttons) for one sample, as the acquisition board sends them.

    Travels are clamped to [0, 1] (non-finite → 0), the gear to [-1, 8]; ``counter`` is taken modulo 16 and
    used for all three frames, so a sender that transmits the buttons less often than the pedals keeps a
    counter of its own for them (or encodes them in a separate call and picks the frame).
    """
    db = db if db is not None else load_dbc()
    c = int(counter) & 0xF
    g = min(max(int(gear), GEAR_MIN), GEAR_MAX)
    pedals = db.get_message_by_frame_id(PEDALS_ID).encode(
        {"Throttle": _unit(throttle), "Brake": _unit(brake), "Clutch": _unit(clutch), "Counter": c})
    lever = db.get_message_by_frame_id(LEVER_ID).encode(
        {"Gear": g, "LeverMode": int(lever_mode) & 0x3, "Counter": c})
    values: dict[str, int] = {name: (int(buttons) >> bit) & 1 for bit, name in enumerate(BUTTON_BITS)}
    values["Counter"] = c
    btn = db.get_message_by_frame_id(BUTTONS_ID).encode(values)
    return [can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=timestamp)
            for fid, data in ((PEDALS_ID, pedals), (LEVER_ID, lever), (BUTTONS_ID, btn))]


class CabinDecoder:
    """Latest cabin inputs from a stream of CAN frames; counts what was malformed or lost.

    Times (``now`` of :meth:`feed` and :meth:`tick`, default the frame's ``timestamp``) must all come from
    one clock; staleness is judged at the latest time seen.
    """

    def __init__(self, db: cantools.database.can.Database | None = None, timeout: float = STALE_TIMEOUT) -> None:
        self.db = db if db is not None else load_dbc()
        self.timeout = timeout
        self._msgs = {fid: self.db.get_message_by_frame_id(fid) for fid in FRAME_LENGTHS}
        self.throttle = 0.0
        self.brake = 0.0
        self.clutch = 0.0
        self.gear = 0
        self.lever_mode = LEVER_MANUAL
        self.buttons = 0
        self.frames = 0
        """Cabin frames decoded."""
        self.malformed = 0
        """Frames with a cabin id that could not be used (wrong DLC, extended/remote/error frame, bad value)."""
        self.lost = 0
        """Frames missing according to the rolling counters."""
        self._counters: dict[int, int] = {}
        self._last_pedal_t: float | None = None
        self._now = -math.inf

    def feed(self, msg: can.Message, now: float | None = None) -> bool:
        """Take one frame; True when it had a cabin id (decoded or counted as malformed). Never raises."""
        fid = msg.arbitration_id
        if fid not in FRAME_LENGTHS:
            return False
        t = msg.timestamp if now is None else now
        if math.isfinite(t) and t > self._now:
            self._now = t
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.malformed += 1
            return True
        data = bytes(msg.data)
        if len(data) != FRAME_LENGTHS[fid] or msg.dlc != len(data):
            self.malformed += 1
            return True
        try:
            decoded: Any = self._msgs[fid].decode(data, decode_choices=False, scaling=False)
            v = {str(k): int(x) for k, x in decoded.items()}
        except Exception:  # cantools raises several types on bad payloads; a frame never stops the gateway
            self.malformed += 1
            return True
        if fid == LEVER_ID and not GEAR_MIN <= v["Gear"] <= GEAR_MAX:
            self.malformed += 1
            return True
        c = v["Counter"]
        last = self._counters.get(fid)
        if last is not None:
            self.lost += (c - last - 1) % 16  # a repeated counter reads as 15 frames lost: 4 bits cannot tell
        self._counters[fid] = c
        self.frames += 1
        if fid == PEDALS_ID:  # raw counts → travel (cantools' scaled value is raw · factor; same numbers)
            self.throttle = min(v["Throttle"] * PEDAL_SCALE, 1.0)
            self.brake = min(v["Brake"] * PEDAL_SCALE, 1.0)
            self.clutch = min(v["Clutch"] * PEDAL_SCALE, 1.0)
            self._last_pedal_t = t
        elif fid == LEVER_ID:
            self.gear = v["Gear"]
            self.lever_mode = v["LeverMode"]
        else:
            self.buttons = sum(v[name] << bit for bit, name in enumerate(BUTTON_BITS))
        return True

    def tick(self, now: float) -> None:
        """Advance the decoder's clock without a frame (so that :attr:`stale` sees time pass)."""
        if math.isfinite(now) and now > self._now:
            self._now = now

    @property
    def stale(self) -> bool:
        """No pedal frame yet, or none for longer than ``timeout`` at the latest time seen."""
        return self._last_pedal_t is None or self._now - self._last_pedal_t > self.timeout

    def driver_input(self, steer: float, t: float) -> DriverInput:
        """``driver/input`` from the latest frames and the wheel angle ``steer`` [rad] (axis 3).

        When :attr:`stale`, the throttle reads released (0); brake, clutch, gear and buttons keep their last
        values. A non-finite ``steer`` is reported as 0.
        """
        return DriverInput(
            t=t, throttle=0.0 if self.stale else self.throttle, brake=self.brake, clutch=self.clutch,
            gear=self.gear, steer=steer if math.isfinite(steer) else 0.0, buttons=self.buttons, source="cabin")
