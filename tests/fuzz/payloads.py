"""Hostile payloads for every key a service subscribes to: random bytes and text, random JSON, and structurally
near-valid messages (a valid message with one thing broken: a field of the wrong type, a number out of bounds or
not finite, a list of the wrong length, a field deleted or added, huge strings, truncated or wrapped JSON).

Whether a payload is valid is not decided here: the tests ask :func:`services.common.messages.decode` (and the
receiver's own extra rule, e.g. "not stamped in the future"), then check that the receiver counted exactly the
ones it had to drop and took every other one.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from typing import Any

import msgspec
from hypothesis import strategies as st

from services.common.keys import WORLD_TRAFFIC, CabinKeys
from services.common.messages import (
    DriverInput,
    DrivesState,
    EStop,
    GatewayCommand,
    HapticsTorque,
    Message,
    PlatformSetpoint,
    SeatSetpoint,
    VehicleState,
    WorldTraffic,
)
from tests.strategies import for_struct

K = CabinKeys("cab0")
SUBSCRIBED: dict[str, type[Message]] = {
    K.driver_input: DriverInput,         # vehicle, drives (cabin echo)
    K.vehicle_state: VehicleState,       # cueing, seat, haptics, driver, traffic, gateway (wheel loop)
    K.platform_setpoint: PlatformSetpoint,   # gateway, seat, driver (perception)
    K.seat_setpoint: SeatSetpoint,       # gateway
    K.haptics_torque: HapticsTorque,     # gateway
    K.drives_state: DrivesState,         # haptics, the operator CLI
    K.estop: EStop,                      # gateway
    K.gateway_command: GatewayCommand,   # gateway
    WORLD_TRAFFIC: WorldTraffic,         # driver
}
"""Every key a minisim service subscribes to, with the type it expects."""

BAD_VALUES: list[Any] = [
    None, "", "x", "NaN", [], {}, True, False, 0, -1, 1e308, -1e308, 1.0000001e7, -1.0000001e7, 10**30, -(10**30),
    2**63, -(2**63) - 1, [1.0] * 300, ["a"], [None, None, None], {"t": 1.0}, "é" * 300, "a" * 5000, 1.5, -0.0,
]

# JSON text that no encoder writes but hands and other languages do
RAW_NUMBERS = ["1e999", "-1e999", "NaN", "Infinity", "-Infinity", "1e-400", "00", "0x10", "+1", ".5", "1.", "1e"]


def valid(cls: type[Message]) -> st.SearchStrategy[Message]:
    """A valid message of ``cls``, stamped 0 or in the past (never ahead of any receiver's clock)."""
    return for_struct(cls).map(lambda m: msgspec.structs.replace(m, stamp_ns=min(max(m.stamp_ns, 0), 10**18)))


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:4]):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


def _set(doc: Any, path: tuple[Any, ...], value: Any, delete: bool = False) -> Any:
    if not path:
        return value
    cur = doc
    for p in path[:-1]:
        cur = cur[p]
    if delete:
        del cur[path[-1]]
    else:
        cur[path[-1]] = value
    return doc


@st.composite
def near_valid(draw: st.DrawFn, cls: type[Message]) -> bytes:
    """A valid message of ``cls`` with one thing broken (or, sometimes, nothing: then it must be taken)."""
    doc = msgspec.to_builtins(draw(valid(cls)))
    paths = _paths(doc)
    how = draw(st.sampled_from(["value", "value", "value", "delete", "add", "raw", "truncate", "wrap", "same"]))
    if how in ("value", "delete", "raw") and paths:
        path = draw(st.sampled_from(paths))
        if how == "delete":
            _set(doc, path, None, delete=True)
        elif how == "value":
            _set(doc, path, draw(st.sampled_from(BAD_VALUES)))
        else:
            marker = "__RAW__"
            _set(doc, path, marker)
            return json.dumps(doc).replace(f'"{marker}"', draw(st.sampled_from(RAW_NUMBERS))).encode()
    elif how == "add":
        doc[draw(st.text(max_size=8))] = draw(st.sampled_from(BAD_VALUES))
    elif how == "wrap":
        doc = draw(st.sampled_from([[doc], {"msg": doc}, json.dumps(doc)]))
    text = json.dumps(doc).encode()
    if how == "truncate":
        text = text[: draw(st.integers(0, max(len(text) - 1, 0)))]
    return text


def mutations(msg: Message) -> list[bytes]:
    """Every one-thing-broken variant of ``msg``: each field (nested ones too) set to each of BAD_VALUES, deleted, and
    written as each of RAW_NUMBERS; then the whole wrapped and truncated."""
    doc = msgspec.to_builtins(msg)
    out: list[bytes] = []
    for path in _paths(doc):
        for v in BAD_VALUES:
            d = json.loads(json.dumps(doc))
            out.append(json.dumps(_set(d, path, v)).encode())
        d = json.loads(json.dumps(doc))
        out.append(json.dumps(_set(d, path, None, delete=True)).encode())
        for raw in RAW_NUMBERS[:4]:
            d = json.loads(json.dumps(doc))
            out.append(json.dumps(_set(d, path, "__RAW__")).replace('"__RAW__"', raw).encode())
    text = json.dumps(doc).encode()
    out += [b"[" + text + b"]", text[: len(text) // 2], text + b"}", b"{" + text, text.replace(b":", b"=", 1)]
    return out


JSON = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=10),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
                    max_leaves=12)


def payload(cls: type[Message]) -> st.SearchStrategy[bytes]:
    """Anything a hostile or broken peer could put on a key of type ``cls``, valid messages included."""
    return st.one_of(
        near_valid(cls),
        near_valid(cls),
        valid(cls).map(msgspec.json.encode),
        st.binary(max_size=200),
        st.text(max_size=60).map(str.encode),
        JSON.map(lambda v: json.dumps(v).encode()),
    )


class Putter:
    """A child process putting payloads on ``key`` (tests/fuzz/putter.py): :meth:`put`, then :meth:`flush` to know
    that every earlier payload has been handed to Zenoh."""

    def __init__(self, key: str, endpoint: str, source: str = "") -> None:
        from tests.conftest import Proc

        self.proc = Proc([sys.executable, "-m", "tests.fuzz.putter", key, endpoint, *([source] if source else [])],
                         stdin=subprocess.PIPE)
        self._in = self.proc.p.stdin
        self._out = self.proc.p.stdout

    def put(self, payload: bytes) -> None:
        assert self._in is not None
        self._in.write(struct.pack("<I", len(payload) + 1) + payload)     # 0 is the flush

    def flush(self) -> None:
        assert self._in is not None and self._out is not None
        self._in.write(struct.pack("<I", 0))
        self._in.flush()
        if self._out.read(1) != b"k":
            raise AssertionError(f"the putter died: {self.proc.p.stderr.read().decode() if self.proc.p.stderr else ''}")

    def close(self) -> None:
        if self._in is not None:
            self._in.close()
        try:
            self.proc.p.wait(10)
        except subprocess.TimeoutExpired:
            pass
        self.proc.end()
