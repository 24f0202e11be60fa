"""The gateway's CANopen master against ``minisim-drives`` in its own process over udp_multicast.

Each test uses a UDP port of its own. The cyclic path is run in lock-step here: one RPDO set + SYNC, then wait
(on a condition the received frames notify) until every axis's TPDO answering that SYNC is in. Nothing asserts
wall time; timeouts only bound the waits.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

from services.gateway_can import canbus
from services.gateway_can import objects as ob
from services.gateway_can.cia402 import State, statusword
from services.gateway_can.master import (
    CMD_ENABLE_OPERATION,
    CMD_FAULT_RESET,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    DriveControl,
    Master,
    MasterConfig,
    MasterError,
    emcy_text,
)
from tests.conftest import Proc, free_port

WAIT = 30.0


class _Notify(can.Listener):
    def __init__(self, cond: threading.Condition) -> None:
        self.cond = cond

    def on_message_received(self, msg: can.Message) -> None:
        with self.cond:
            self.cond.notify_all()


class Rig:
    """The master on the test's port (with a poller thread) and helpers to run it in lock-step."""

    def __init__(self, port: int, cfg: MasterConfig | None = None) -> None:
        self.opts = canbus.CanOptions(port=port)
        self.bus = canbus.open_bus(self.opts)
        self.cond = threading.Condition()
        # the udp_multicast fast path hands only frames no canopen subscriber takes to extra listeners: notify
        # from the TPDO decoders too, by polling in our own thread and notifying after each poll
        self.m = Master(self.bus, cfg)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._poll, daemon=True)
        self._t.start()

    def _poll(self) -> None:
        while not self._stop.wait(0.0002):
            if self.m.poll():
                with self.cond:
                    self.cond.notify_all()

    def wait_for(self, pred: Callable[[], bool], timeout: float = WAIT) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout)

    def step(self, targets: dict[str, float] | None = None, now: float = 0.0) -> int:
        """One cycle: the DriveControl controlwords + targets (default: hold the actual position), SYNC, and wait
        until every configured axis's TPDO of that SYNC has arrived."""
        cmds = {}
        for name, link in self.m.links.items():
            fb = link.feedback()
            cw = link.control.step(fb.statusword if fb else None, now)
            default = fb.position if fb is not None and link.mode == ob.MODE_CSP else 0.0
            cmds[name] = (cw, (targets or {}).get(name, default))
        k = self.m.cycle(cmds)
        live = [lk for lk in self.m.links.values() if lk.configured]
        assert self.wait_for(lambda: all((fb := lk.feedback()) is not None and fb.cycle >= k for lk in live)), \
            f"no TPDO answering SYNC {k}"
        return k

    def close(self) -> None:
        self._stop.set()
        self._t.join(5)
        self.m.close()
        self.bus.shutdown()


def drives(port: int, *args: str) -> Proc:
    return Proc([sys.executable, "-m", "services.gateway_can.drives", "--no-zenoh", "--can-port", str(port), *args])


@pytest.fixture
def rig(procs: list[Proc]) -> Iterator[tuple[Rig, Proc]]:
    port = free_port()
    p = drives(port)
    procs.append(p)
    r = Rig(port)
    try:
        yield r, p
    finally:
        r.close()


def test_boot_maps_pdos_and_enables(rig: tuple[Rig, Proc]) -> None:
    r, _ = rig
    for name in ob.AXES:
        r.m.configure(name, WAIT)
    for name, link in r.m.links.items():
        assert link.configured and not link.fault
        assert link.identity[1] in (0x620, 0x320) or link.identity[1] > 0     # product code from 0x1018:2
        # the mapping read back by SDO is exactly the contract's, every PDO valid and synchronous
        read = r.m.read_mapping(name)
        assert read[ob.RPDO1_MAP].entries == ob.default_rpdo1(name)
        assert read[ob.TPDO1_MAP].entries == ob.TPDO1_DEFAULT
        assert read[ob.TPDO2_MAP].entries == ob.TPDO2_DEFAULT
        assert all(lay.valid and lay.transmission_type == 1 for lay in read.values())
        assert read[ob.RPDO1_MAP].can_id == 0x200 + link.node_id
        assert int(link.node.sdo[ob.MODES_DISPLAY].raw) == ob.AXIS_MODES[name]
        assert int(link.node.sdo[ob.PRODUCER_HEARTBEAT].raw) == r.m.cfg.heartbeat_ms
    assert r.m.links["rail"].scale.per_increment == pytest.approx(0.025 / 4096)
    for link in r.m.links.values():
        link.control.set_goal("enabled")
    seen: dict[str, list[State | None]] = {n: [] for n in ob.AXES}
    for _ in range(50):
        r.step()
        for n, link in r.m.links.items():
            if not seen[n] or seen[n][-1] is not link.control.state:
                seen[n].append(link.control.state)
        if all(link.control.enabled for link in r.m.links.values()):
            break
    for n, link in r.m.links.items():
        assert link.control.enabled, (n, seen[n], link.control.fault)
        # the sequence went through the profile's states in order (shutdown → switch on → enable operation)
        assert seen[n][-3:] == [State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED], seen[n]
    # CSP: a target 1 mm ahead moves the rail there
    x0 = r.m.links["rail"].feedback().position  # type: ignore[union-attr]
    for _ in range(300):
        r.step({"rail": x0 + 0.001})
    fb = r.m.links["rail"].feedback()
    assert fb is not None and fb.position == pytest.approx(x0 + 0.001, abs=5e-5)
    assert r.m.tx_frames > 0 and r.m.rx_frames > 0


def test_a_node_that_does_not_exist_is_refused(procs: list[Proc]) -> None:
    port = free_port()
    procs.append(drives(port, "--axes", "rail,seat"))            # no wheel on the bus
    r = Rig(port)
    try:
        r.m.configure("rail", WAIT)
        with pytest.raises(MasterError, match=r"wheel.*no boot-up or heartbeat"):
            r.m.configure("wheel", 0.5)
        assert not r.m.links["wheel"].configured
    finally:
        r.close()


def test_emcy_is_a_fault_and_fault_reset_recovers(rig: tuple[Rig, Proc]) -> None:
    r, _ = rig
    r.m.configure("rail", WAIT)
    rail = r.m.links["rail"]
    faults: list[tuple[str, str]] = []
    r.m.on_fault(lambda axis, text: faults.append((axis, text)))
    rail.control.set_goal("enabled")
    for _ in range(100):
        r.step()
        if rail.control.enabled:
            break
    assert rail.control.enabled
    # a following-error window of 1 increment and a target 10 mm away: the drive faults with EMCY 0x8611
    rail.node.sdo[ob.FOLLOWING_ERROR_WINDOW].raw = 1
    x0 = rail.feedback().position  # type: ignore[union-attr]
    for _ in range(200):
        r.step({"rail": x0 + 0.01})
        if rail.fault:
            break
    assert rail.fault == emcy_text(ob.EMCY_FOLLOWING_ERROR, ob.ERR_REG_GENERIC | ob.ERR_REG_MANUFACTURER)
    assert faults and faults[0][0] == "rail" and rail.emcy_count >= 1
    for _ in range(100):
        r.step()
        if rail.control.state is State.FAULT:
            break
    assert rail.control.state is State.FAULT and rail.control.fault.startswith("drive in fault")
    # fault reset (bit 7 edge), then the enable sequence again
    rail.node.sdo[ob.FOLLOWING_ERROR_WINDOW].raw = 0xFFFFFFFF
    rail.fault = ""
    rail.control.reset()
    cws = []
    for _ in range(100):
        r.step()
        cws.append(rail.control.controlword)
        if rail.control.enabled:
            break
    assert rail.control.enabled and not rail.control.fault
    assert CMD_FAULT_RESET in cws and cws.index(CMD_FAULT_RESET) < cws.index(CMD_SHUTDOWN)


def test_heartbeat_loss_is_a_fault(rig: tuple[Rig, Proc]) -> None:
    r, p = rig
    for name in ob.AXES:
        r.m.configure(name, WAIT)
    r.m.check_heartbeats()
    assert not any(link.fault for link in r.m.links.values())
    os.kill(p.p.pid, signal.SIGSTOP)
    try:
        seen = threading.Event()
        r.m.on_fault(lambda axis, text: seen.set())
        deadline = time.monotonic() + WAIT
        while not seen.wait(0.005) and time.monotonic() < deadline:   # the consumer checks, every 5 ms
            r.m.check_heartbeats()
        assert seen.is_set()
        assert all("heartbeat lost" in link.fault for link in r.m.links.values() if link.fault)
        assert r.m.links["rail"].needs_boot
    finally:
        os.kill(p.p.pid, signal.SIGCONT)
    # the node is back: configuring it again clears the fault
    r.m.configure("rail", WAIT)
    assert r.m.links["rail"].configured and not r.m.links["rail"].fault


# --- DriveControl (pure) -----------------------------------------------------------------------------------


def _sw(state: State) -> int:
    return statusword(state)


def test_drive_control_runs_the_enable_sequence() -> None:
    c = DriveControl(step_timeout=0.5)
    c.set_goal("enabled")
    assert c.step(_sw(State.SWITCH_ON_DISABLED), 0.0) == CMD_SHUTDOWN
    assert c.step(_sw(State.READY_TO_SWITCH_ON), 0.001) == CMD_SWITCH_ON
    assert c.step(_sw(State.SWITCHED_ON), 0.002) == CMD_ENABLE_OPERATION
    assert c.step(_sw(State.OPERATION_ENABLED), 0.003) == CMD_ENABLE_OPERATION and c.enabled and not c.fault


def test_drive_control_a_refused_step_is_a_fault() -> None:
    c = DriveControl(step_timeout=0.5)
    c.set_goal("enabled")
    c.step(_sw(State.SWITCH_ON_DISABLED), 0.0)
    c.step(_sw(State.READY_TO_SWITCH_ON), 0.1)
    assert c.step(_sw(State.READY_TO_SWITCH_ON), 0.5) == CMD_SWITCH_ON and not c.fault
    c.step(_sw(State.READY_TO_SWITCH_ON), 0.61)
    assert c.fault.startswith("enable refused: still ready_to_switch_on")


def test_drive_control_quick_stop_and_fault_reset_edge() -> None:
    c = DriveControl()
    c.set_goal("quick_stop")
    assert c.step(_sw(State.OPERATION_ENABLED), 0.0) == 0x02
    c.set_goal("enabled")
    assert c.step(_sw(State.FAULT), 0.0) == 0x00 and c.fault == "drive in fault"
    c.reset()
    assert not c.fault
    cws = [c.step(_sw(State.FAULT), 0.001 * k) for k in range(3)]
    assert cws == [CMD_FAULT_RESET] * 3       # after 0x00: a rising edge of bit 7, held until it acts
    c2 = DriveControl()
    c2.controlword = CMD_ENABLE_OPERATION     # a drive that faulted while enabled: 0x00 first, then the edge
    c2.reset()
    assert [c2.step(_sw(State.FAULT), 0.0) for _ in range(2)] == [0x00, CMD_FAULT_RESET]
    assert c.step(_sw(State.SWITCH_ON_DISABLED), 0.01) == CMD_SHUTDOWN
