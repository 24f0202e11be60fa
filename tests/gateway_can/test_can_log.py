"""The gateway's CAN trace (``--can-log FILE``): :class:`~services.common.canbus.TracedBus` between the master and
its bus, :class:`~services.common.canbus.CanTrace` writing with python-can's ``can.Logger``, read back with
``can.LogReader``.

In lock-step (:class:`~services.cosim.drive_chain.DriveChain` on the simulated clock, the trace stamped with it):
the file holds exactly the frames the gateway took and sent, in order, with their direction and time. Then the
echo filter (udp_multicast hands our own frames back), a full disk, the path checks, and the gateway's CLI: a bad
path is one line and exit 2; a gateway stopped by SIGTERM leaves a complete file.
"""

from __future__ import annotations

import itertools
import logging
import os
import signal
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import can
import pytest

from services.common import canbus
from services.common.bus import BusOptions, Node, query_one
from services.common.messages import DrivesState, Status
from services.cosim.drive_chain import DriveChain
from services.drives import objects as ob
from services.gateway_can.gateway import GatewayOptions
from tests.conftest import ROOT, Proc, child_env, free_port

OPTS = GatewayOptions(sync_hz=1000.0, state_every=4)
NODES = (1, 2, 3)
SYNC, NMT = 0x080, 0x000
RPDO = {ob.PDO_BASES[ob.RPDO1_COMM] + n for n in NODES}
TPDO = {ob.PDO_BASES[c] + n for c in (ob.TPDO1_COMM, ob.TPDO2_COMM) for n in NODES}
HEARTBEAT = {0x700 + n for n in NODES}

Row = tuple[int, bytes, bool, float]
"""(arbitration id, data, is_rx, timestamp) of one frame."""


def traced(c: DriveChain, path: Path) -> tuple[canbus.TracedBus, canbus.CanTrace]:
    """A TracedBus between the chain's gateway and its end of the bus, as the gateway's main puts one; the chain
    opens its bus itself, so the three holders of it (the chain, the master, canopen's network) get the wrapper
    before the boot. The trace is stamped with the chain's simulated clock."""
    trace = canbus.CanTrace(path, clock=c.clock)
    bus = canbus.TracedBus(c.gw_bus, trace)
    c.gw_bus = c.master.bus = c.master.network.bus = bus
    return bus, trace


def read(path: Path) -> list[Row]:
    return [(m.arbitration_id, bytes(m.data), m.is_rx, m.timestamp) for m in can.LogReader(path)]


def run(c: DriveChain, steps: int) -> list[Row]:
    """Boot, then ``steps`` SYNC periods; the frames of the steps as the gateway took (rx) and sent (tx) them."""
    c.boot()
    rows: list[Row] = []
    for _ in range(steps):
        c.step()
        rows += [(f.arbitration_id, bytes(f.data), True, c.t) for f in c.received]
        rows += [(f.arbitration_id, bytes(f.data), False, c.t) for f in c.sent]
    return rows


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc", ".log"])
def test_a_lockstep_run_is_traced_frame_by_frame_with_direction_and_time(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"can{suffix}"
    with DriveChain(OPTS) as c:
        bus, trace = traced(c, path)
        steps = run(c, 300)
        bus.shutdown()
        syncs = c.master.sync_count
    with DriveChain(OPTS) as plain:
        assert [r[:2] for r in run(plain, 300)] == [r[:2] for r in steps]     # the wrapper changes nothing
    got = read(path)
    assert trace.figures() == {"can_log_frames": len(got), "can_log_errors": 0, "can_log_dropped": 0}
    # the cyclic part: exactly the frames of each step, rx (the drives' answers) then tx, at the step's time
    tail = got[len(got) - len(steps):]
    assert [r[:3] for r in tail] == [r[:3] for r in steps]
    assert max(abs(a[3] - b[3]) for a, b in zip(tail, steps, strict=True)) < 1e-6
    ids = Counter((r[0], r[2]) for r in tail)
    assert ids[SYNC, False] == syncs == 300 and not ids[SYNC, True]
    assert all(ids[i, False] == 300 for i in RPDO) and all(ids[i, True] == 299 for i in TPDO)
    assert [r[1][0] for r in tail if r[0] == SYNC] == [k % 240 + 1 for k in range(300)]
    assert all(ids[i, True] >= 14 and not ids[i, False] for i in HEARTBEAT)     # 20 ms heartbeats over 300 ms
    # the boot-up, the clock stopped: boot-up messages, NMT pre-operational, SDO requests each before its answer
    head = got[:len(got) - len(steps)]
    assert {r[3] for r in head} == {0.0}
    assert [r[:3] for r in head if r[0] in HEARTBEAT] == [(0x700 + n, b"\x00", True) for n in NODES]
    assert [r[:3] for r in head if r[0] == NMT] == [(NMT, bytes([0x80, n]), False) for n in NODES]
    for n in NODES:
        sdo = [r[2] for r in head if r[0] in (0x600 + n, 0x580 + n)]
        assert sdo and sdo == [False, True] * (len(sdo) // 2)
        assert all(not r[2] for r in head if r[0] == 0x600 + n) and all(r[2] for r in head if r[0] == 0x580 + n)
    assert len(head) == sum(1 for r in head if r[0] in HEARTBEAT | {NMT} | {0x600 + n for n in NODES}
                            | {0x580 + n for n in NODES})


def test_csv_keeps_every_frame_but_has_no_direction(tmp_path: Path) -> None:
    path = tmp_path / "can.csv"
    with DriveChain(OPTS) as c:
        bus, _ = traced(c, path)
        steps = run(c, 50)
        bus.shutdown()
    got = read(path)
    assert [r[:2] for r in got[len(got) - len(steps):]] == [r[:2] for r in steps]


def test_echoes_of_our_own_frames_are_not_logged_as_received(tmp_path: Path) -> None:
    """udp_multicast hands every frame we send back to our socket (python-can's virtual bus does the same with
    receive_own_messages): the caller still gets them, the trace logs them once, as sent."""
    channel = f"can-log-echo-{os.getpid()}"
    own = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    trace = canbus.CanTrace(tmp_path / "echo.blf")
    bus = canbus.TracedBus(own, trace, echoes=True)
    try:
        for k in range(3):
            bus.send(can.Message(arbitration_id=SYNC, data=[k + 1], is_extended_id=False))
        peer.send(can.Message(arbitration_id=0x181, data=b"\x27\x00", is_extended_id=False))
        peer.send(can.Message(arbitration_id=SYNC, data=[9], is_extended_id=False))   # another node's SYNC
        frames, errors = canbus.drain(bus)
    finally:
        bus.shutdown()
        peer.shutdown()
    assert errors == 0 and [(f.arbitration_id, bytes(f.data)) for f in frames] == [
        (SYNC, b"\x01"), (SYNC, b"\x02"), (SYNC, b"\x03"), (0x181, b"\x27\x00"), (SYNC, b"\x09")]
    assert [r[:3] for r in read(tmp_path / "echo.blf")] == [
        (SYNC, b"\x01", False), (SYNC, b"\x02", False), (SYNC, b"\x03", False), (0x181, b"\x27\x00", True),
        (SYNC, b"\x09", True)]


def test_a_lost_echo_does_not_hide_the_frames_after_it(tmp_path: Path) -> None:
    ours, theirs = canbus.LockstepBus.pair("can-log-lost-echo")
    trace = canbus.CanTrace(tmp_path / "lost.asc")
    bus = canbus.TracedBus(ours, trace, echoes=True)
    sent = [can.Message(arbitration_id=0x201, data=[k, 0, 0, 0, 0, 0], is_extended_id=False) for k in range(3)]
    for m in sent:
        bus.send(m)
    ours.queue.extend(sent[1:])            # the echo of the first one was lost (a full socket buffer)
    theirs.send(can.Message(arbitration_id=0x201, data=[0, 0, 0, 0, 0, 0], is_extended_id=False))  # a foreign copy
    assert len(canbus.drain(bus)[0]) == 3
    bus.shutdown()
    theirs.shutdown()
    assert [r[2] for r in read(tmp_path / "lost.asc")] == [False, False, False, True]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs Linux's /dev/full")
@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_a_full_disk_is_one_warning_and_a_count_and_the_gateway_goes_on(tmp_path: Path, suffix: str,
                                                                     caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / f"full{suffix}"
    path.symlink_to("/dev/full")           # every write: ENOSPC
    caplog.set_level(logging.WARNING, logger="minisim.can_log")
    with DriveChain(OPTS) as c:
        bus, trace = traced(c, path)
        steps = run(c, 3000)               # > one BLF container and many text buffers
        bus.shutdown()
        assert c.master.sync_count == 3000 and c.gateway.mode == "running" and not c.gateway.fault
    f = trace.figures()
    # the frames written before the error depend on the writer thread's pace, not the count of errors
    assert f["can_log_errors"] == 1 and f["can_log_dropped"] >= 1 and f["can_log_frames"] < len(steps)
    warnings = [r for r in caplog.records if r.name == "minisim.can_log"]
    assert len(warnings) == 1 and "No space left on device" in warnings[0].getMessage()


def test_the_path_is_checked_before_anything_is_opened(tmp_path: Path) -> None:
    assert canbus.check_log_path(tmp_path / "run.BLF") == tmp_path / "run.BLF"
    for path, why in ((tmp_path / "run.txt", "unsupported suffix '.txt'"), (tmp_path / "run", "no suffix"),
                      (tmp_path / "run.asc.gz", "unsupported suffix '.gz'"),
                      (tmp_path / "missing" / "run.blf", "does not exist"), (tmp_path, "is a folder")):
        with pytest.raises(ValueError, match=why):
            canbus.check_log_path(path)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is not a folder"):
        canbus.check_log_path(tmp_path / "file" / "run.blf")
    (tmp_path / "dir.blf").mkdir()
    with pytest.raises(ValueError, match="is a folder"):
        canbus.check_log_path(tmp_path / "dir.blf")


def test_a_bad_can_log_path_exits_2_in_one_line_before_the_bus_opens(tmp_path: Path) -> None:
    for path in (tmp_path / "can.txt", tmp_path / "missing" / "can.blf", tmp_path):
        res = subprocess.run([sys.executable, "-m", "services.gateway_can", "--emulate-drives", "--can-log",
                              str(path), "--connect", "tcp/127.0.0.1:9"], capture_output=True, text=True,
                             timeout=60, env=child_env(), cwd=ROOT)
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("minisim-gateway-can: error: --can-log "), res.stderr
    assert list(tmp_path.iterdir()) == []


def test_the_gateway_stopped_by_sigterm_leaves_a_complete_trace(tmp_path: Path) -> None:
    """``python -m services.gateway_can --emulate-drives --can-log RUN/can.blf`` as ``minisim up`` would start it:
    after SIGTERM the file reads back with every SYNC sent (no counter skipped), the drives' answers received."""
    path = tmp_path / "can.blf"
    ep = f"tcp/127.0.0.1:{free_port()}"
    states: list[DrivesState] = []
    enough = threading.Event()

    def on_state(m: DrivesState) -> None:
        states.append(m)
        if m.sync_count >= 500:
            enough.set()

    with Node("test_can_log", BusOptions(listen=(ep,), connect=())) as node:
        node.subscriber(node.keys.drives_state, DrivesState, on_state)
        gw = Proc([sys.executable, "-m", "services.gateway_can", "--emulate-drives", "--can-log", str(path),
                   "--connect", ep])
        try:
            assert enough.wait(60), gw.p.stderr.read().decode() if gw.p.poll() is not None else "no drives/state"
            st = query_one(node.session, node.keys.status("gateway_can"), Status, 10.0)
            assert st is not None and st.extra["can_log_errors"] == 0 and st.extra["can_log_dropped"] == 0
            last = states[-1].sync_count
            gw.p.send_signal(signal.SIGTERM)
            _, err = gw.p.communicate(timeout=30)
            assert gw.p.returncode == 0, err.decode()
        finally:
            gw.end()
    assert "CAN trace: " in err.decode() and "write error" not in err.decode()
    got = read(path)
    syncs = [r for r in got if r[0] == SYNC]
    assert len(syncs) >= last and not any(r[2] for r in syncs)
    assert all(b[1][0] == a[1][0] % 240 + 1 for a, b in itertools.pairwise(syncs))
    rx = {r[0] for r in got if r[2]}
    assert TPDO | HEARTBEAT | {0x580 + n for n in NODES} <= rx
    assert RPDO | {NMT} | {0x600 + n for n in NODES} <= {r[0] for r in got if not r[2]}
