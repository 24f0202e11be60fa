"""Cabin frames (config/cabin.dbc): the DBC as documented, encode → decode round trip, bad frames counted."""

from __future__ import annotations

import can
import cantools
from hypothesis import given, settings
from hypothesis import strategies as st

from services.gateway_can.cabin import (
    BUTTONS_ID,
    DBC_FILE,
    LEVER_ID,
    PEDALS_ID,
    CabinDecoder,
    encode_frames,
    load_dbc,
)

unit = st.floats(0.0, 1.0, allow_nan=False)


def test_dbc_loads_with_the_documented_ids_and_lengths() -> None:
    db = cantools.database.load_file(str(DBC_FILE))
    assert isinstance(db, cantools.database.can.Database)
    by_name = {m.name: m for m in db.messages}
    assert {n: (m.frame_id, m.length, m.is_extended_frame) for n, m in by_name.items()} == {
        "CabinPedals": (0x300, 7, False), "CabinLever": (0x301, 2, False), "CabinButtons": (0x302, 2, False)}
    assert by_name["CabinPedals"].cycle_time == 10 and by_name["CabinLever"].cycle_time == 10
    assert by_name["CabinButtons"].cycle_time == 100
    for m in db.messages:  # a 4-bit rolling counter in each
        c = m.get_signal_by_name("Counter")
        assert c.length == 4 and not c.is_signed
    gear = by_name["CabinLever"].get_signal_by_name("Gear")
    assert gear.is_signed and gear.length == 8
    for name in ("Throttle", "Brake", "Clutch"):
        s = by_name["CabinPedals"].get_signal_by_name(name)
        assert s.length == 16 and not s.is_signed and abs(s.scale * 65535 - 1.0) < 1e-15
    assert [by_name["CabinButtons"].get_signal_by_name(n).start for n in
            ("Horn", "Start", "IndicatorLeft", "IndicatorRight")] == [0, 1, 2, 3]


@settings(max_examples=200, deadline=None)
@given(th=unit, br=unit, cl=unit, gear=st.integers(-1, 8), buttons=st.integers(0, 15),
       counter=st.integers(0, 15), steer=st.floats(-8.0, 8.0))
def test_encode_decode_round_trip(th: float, br: float, cl: float, gear: int, buttons: int, counter: int,
                                  steer: float) -> None:
    frames = encode_frames(th, br, cl, gear, buttons, counter, timestamp=1.0)
    assert [(f.arbitration_id, f.dlc, f.is_extended_id) for f in frames] == [
        (PEDALS_ID, 7, False), (LEVER_ID, 2, False), (BUTTONS_ID, 2, False)]
    dec = CabinDecoder()
    assert all(dec.feed(f) for f in frames)
    d = dec.driver_input(steer, t=2.0)
    q = 1.0 / 65535
    assert abs(d.throttle - th) <= q and abs(d.brake - br) <= q and abs(d.clutch - cl) <= q
    assert 0.0 <= d.throttle <= 1.0 and 0.0 <= d.brake <= 1.0 and 0.0 <= d.clutch <= 1.0
    assert (d.gear, d.buttons, d.steer, d.t, d.source) == (gear, buttons, steer, 2.0, "cabin")
    assert (dec.frames, dec.malformed, dec.lost) == (3, 0, 0)


def test_out_of_range_inputs_are_clamped_when_encoding() -> None:
    dec = CabinDecoder()
    for f in encode_frames(float("nan"), 2.0, -1.0, 12, 0xFF, 17):
        dec.feed(f)
    d = dec.driver_input(0.0, 0.0)
    assert (d.throttle, d.brake, d.clutch, d.gear, d.buttons) == (0.0, 1.0, 0.0, 8, 15)


def test_malformed_frames_are_counted_and_never_raise() -> None:
    dec = CabinDecoder()
    good = encode_frames(0.5, 0.25, 0.0, 3, 0b0101, 0, timestamp=0.0)
    for f in good:
        dec.feed(f)
    bad = [
        can.Message(arbitration_id=PEDALS_ID, data=b"\x00" * 6, is_extended_id=False),  # short
        can.Message(arbitration_id=PEDALS_ID, data=b"\x00" * 8, is_extended_id=False),  # long
        can.Message(arbitration_id=LEVER_ID, data=b"", is_extended_id=False),
        can.Message(arbitration_id=LEVER_ID, data=bytes([0x7F, 0x01]), is_extended_id=False),  # gear 127
        can.Message(arbitration_id=BUTTONS_ID, data=b"\x01\x01", is_extended_id=True),  # extended id
        can.Message(arbitration_id=BUTTONS_ID, is_remote_frame=True, dlc=2, is_extended_id=False),
    ]
    for f in bad:
        assert dec.feed(f)
    assert dec.malformed == len(bad) and dec.frames == 3
    d = dec.driver_input(0.0, 0.0)  # the good values are kept
    assert (d.gear, d.buttons) == (3, 0b0101) and abs(d.throttle - 0.5) <= 1 / 65535
    # a frame with another id is not a cabin frame
    assert not dec.feed(can.Message(arbitration_id=0x181, data=b"\x00" * 8, is_extended_id=False))
    assert dec.malformed == len(bad)


def test_counter_jumps_count_lost_frames_with_wrap_around() -> None:
    dec = CabinDecoder()
    for c in (13, 14, 15, 0, 1):  # in sequence across the wrap: nothing lost
        dec.feed(encode_frames(0, 0, 0, 0, 0, c)[0])
    assert dec.lost == 0
    dec.feed(encode_frames(0, 0, 0, 0, 0, 5)[0])  # 2, 3, 4 missing
    assert dec.lost == 3
    dec.feed(encode_frames(0, 0, 0, 0, 0, 2)[0])  # 6..15, 0, 1 missing (12 frames)
    assert dec.lost == 15
    # counters are per id: the lever's first frame loses nothing
    dec.feed(encode_frames(0, 0, 0, 0, 0, 9)[1])
    assert dec.lost == 15 and dec.malformed == 0


def test_stale_pedals_release_the_throttle() -> None:
    dec = CabinDecoder()
    assert dec.stale  # nothing received yet
    dec.feed(encode_frames(0.8, 0.1, 0.0, 1, 0, 0, timestamp=10.0)[0])
    assert not dec.stale
    dec.tick(10.049)
    assert not dec.stale and dec.driver_input(0.0, 0.0).throttle > 0.79
    dec.tick(10.051)
    assert dec.stale
    d = dec.driver_input(0.0, 0.0)
    assert d.throttle == 0.0 and abs(d.brake - 0.1) <= 1 / 65535
    # a fresh frame (explicit receive time) clears it; lever/button frames alone do not
    dec.feed(encode_frames(0.8, 0.1, 0.0, 1, 0, 1)[1], now=10.2)
    assert dec.stale
    dec.feed(encode_frames(0.8, 0.1, 0.0, 1, 0, 1)[0], now=10.2)
    assert not dec.stale


def test_load_dbc_is_cached_and_accepts_a_path() -> None:
    assert load_dbc() is load_dbc()
    assert load_dbc(DBC_FILE).get_message_by_name("CabinPedals").frame_id == PEDALS_ID
