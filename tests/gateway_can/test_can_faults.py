"""CAN faults, end to end in lock-step (issue 18, "Faults across machines", its CAN half): the gateway core and the
drive emulator over python-can's virtual bus on the simulated clock (:class:`~services.cosim.drive_chain.
DriveChain`), the gateway's frames sent through :meth:`Gateway.transmit` as the live node sends them.

* error frames: isolated ones are counted and ignored; a burst beyond ``error_frames_max`` is a bus fault;
* the bus goes away (``send`` raises ``can.CanError``, nothing is delivered) and comes back;
* a drive reboots (boot-up message 0x700 + id, data 0x00, while running).

Each: the gateway's mode sequence, the controlwords it sends, the drives' CiA 402 states, and what ``reset``
writes by SDO (0x1019 among it, while the node is pre-operational).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import can
import pytest

from services.common.messages import GatewayCommand
from services.cosim.drive_chain import DriveChain, Setpoints
from services.drives import objects as ob
from services.drives.bus import NMT_PRE_OPERATIONAL, NMT_RESET_NODE
from services.drives.cia402 import State
from services.gateway_can.gateway import GatewayOptions
from services.gateway_can.master import (
    CMD_ENABLE_OPERATION,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    SYNC_COUNTER_OVERFLOW,
)

OPTS = GatewayOptions(sync_hz=1000.0, state_every=4)
DT = OPTS.dt
NODES = {name: ob.NODE_IDS[name] for name in ob.AXES}


class FlakyBus(can.BusABC):
    """The gateway's end of the bus, which can go away: while ``down`` a send raises ``can.CanOperationError``
    (as socketcan's does on an interface that is down) and nothing sent by the drives is delivered."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.down = False
        self.channel_info = f"flaky {bus.channel_info}"
        super().__init__(channel="flaky")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            raise can.CanOperationError("Failed to transmit: [Errno 100] Network is down")
        self.bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.down:
            while self.bus.recv(0.0) is not None:      # lost on the way
                pass
            return None, False
        return self.bus.recv(timeout), False

    def shutdown(self) -> None:
        self.bus.shutdown()
        super().shutdown()


class Chain(DriveChain):
    """A DriveChain over python-can's virtual bus whose gateway sends through :meth:`Gateway.transmit` (the live
    node's path: a failed send is a bus fault, not an exception), with a :class:`FlakyBus` on the gateway's end,
    the gateway's mode recorded per step and the SDO downloads the drives receive (node, index, sub, value, NMT
    state of the node then)."""

    def __init__(self, opts: GatewayOptions = OPTS) -> None:
        super().__init__(opts, bus="virtual")
        self.flaky = FlakyBus(self.gw_bus)
        self.gw_bus = self.master.bus = self.master.network.bus = self.flaky
        self.modes: list[str] = []
        self.downloads: list[tuple[int, int, int, int, int]] = []
        handle = self.drives.handle

        def spy(msg: can.Message) -> None:
            d = bytes(msg.data)
            nid = msg.arbitration_id - 0x600
            if 1 <= nid <= 127 and len(d) == 8 and d[0] & 0xE3 == 0x23:     # expedited download, size given
                n = 4 - ((d[0] >> 2) & 3)
                self.downloads.append((nid, d[1] | d[2] << 8, d[3], int.from_bytes(d[4:4 + n], "little"),
                                       self.drives.by_id[nid].nmt))
            handle(msg)

        self.drives.handle = spy  # type: ignore[method-assign]

    def step(self, setpoints: Setpoints | None = None, stamps: Any = None) -> list[can.Message]:
        if self.gateway.booting:
            self._serve_boot()
        self.k += 1
        self.drives.tick(self.t)
        self.received = self.take_frames()
        out = self.gateway.step(self.t, setpoints or {}, self.received, 1, stamps)
        self.gateway.transmit(self.gw_bus.send, out)
        self.drives.pump()
        self.sent = out
        if not self.modes or self.modes[-1] != self.gateway.mode:
            self.modes.append(self.gateway.mode)
        return out

    def __enter__(self) -> Chain:
        return self

    def cw(self) -> dict[str, int]:
        """The controlword of each axis in the frames the gateway handed over this step."""
        out = {}
        for name, nid in NODES.items():
            for f in self.sent:
                if f.arbitration_id == ob.PDO_BASES[ob.RPDO1_COMM] + nid:
                    out[name] = int(self.master.links[name].rpdo.unpack(bytes(f.data))[0])
        return out


def run(c: Chain, n: int, until: Any = None, sp: Any = None) -> int:
    for k in range(1, n + 1):
        c.step(sp(c) if sp is not None else None)
        if until is not None and until():
            return k
    if until is not None:
        raise AssertionError(f"not reached in {n} steps: mode {c.gateway.mode}, fault {c.gateway.fault!r}")
    return n


def reset(c: Chain, seq: int) -> None:
    c.gateway.put(GatewayCommand(command="reset", seq=seq, reason="test", sender="operator"))


def states(c: Chain) -> dict[str, State]:
    return {name: ax.machine.state for name, ax in c.axes.items()}


def boot_writes(c: Chain, since: int) -> dict[int, list[tuple[int, int, int]]]:
    """Per node, the SDO downloads of 0x1006, 0x1019, 0x605A, 0x605E and 0x60C2 since download number ``since``,
    in order (index, sub, value); each was made while the node was pre-operational."""
    out: dict[int, list[tuple[int, int, int]]] = {}
    for nid, index, sub, value, nmt in c.downloads[since:]:
        if index in (ob.COMM_CYCLE_PERIOD, ob.SYNC_COUNTER_OVERFLOW, ob.QUICK_STOP_OPTION, ob.FAULT_REACTION_OPTION,
                     ob.INTERPOLATION_TIME_PERIOD):
            assert nmt == NMT_PRE_OPERATIONAL, (nid, hex(index), nmt)
            out.setdefault(nid, []).append((index, sub, value))
    return out


# the boot's writes of the SYNC and option-code objects, in order, at a 1 kHz SYNC (0x60C2 = 1·10⁻³ s)
BOOT_WRITES = [(ob.QUICK_STOP_OPTION, 0, 2), (ob.FAULT_REACTION_OPTION, 0, 2), (ob.COMM_CYCLE_PERIOD, 0, 0),
               (ob.SYNC_COUNTER_OVERFLOW, 0, SYNC_COUNTER_OVERFLOW), (ob.COMM_CYCLE_PERIOD, 0, 1000),
               (ob.INTERPOLATION_TIME_PERIOD, 1, 1), (ob.INTERPOLATION_TIME_PERIOD, 2, 0xFD)]   # −3 as an I8


@pytest.fixture
def chain() -> Iterator[Chain]:
    with Chain() as c:
        c.boot()
        run(c, 20_000, until=lambda: c.gateway.mode == "running")
        yield c


def test_the_boot_writes_0x1019_and_the_sync_objects_to_every_drive_while_pre_operational(chain: Chain) -> None:
    c = chain
    assert boot_writes(c, 0) == {nid: BOOT_WRITES for nid in NODES.values()}
    for ax in c.axes.values():
        assert ax.read(ob.SYNC_COUNTER_OVERFLOW) == SYNC_COUNTER_OVERFLOW and ax.ip_period == pytest.approx(DT)
    # every SYNC carries its counter and was taken by every node as one: none of the wrong length, none lost
    assert c.drives.counters.sync_length_errors == 0 and c.drives.counters.syncs_lost == 0
    assert all(not ax.error_history for ax in c.axes.values())
    assert c.modes == ["homing", "running"]


def error_frame() -> can.Message:
    return can.Message(arbitration_id=0x20000080, is_error_frame=True, is_extended_id=True, dlc=8,
                       data=bytes(8))


def test_isolated_error_frames_are_counted_and_ignored_a_burst_faults_safely_and_reset_recovers(
        chain: Chain) -> None:
    c = chain
    o = c.opts
    assert (o.error_frames_max, o.error_window) == (10, 0.1)
    # 40 error frames, one every 20 ms (5 within any 100 ms window): counted, the gateway runs on
    for k in range(800):
        if k % 20 == 0:
            c.dr_bus.send(error_frame())
        c.step()
    assert c.gateway.mode == "running" and c.master.error_frames == 40
    assert c.gateway.figures()["can_error_frames"] == 40 and c.gateway.fault == ""
    run(c, 100)                               # a quiet window; then 11 in one cycle: beyond the limit
    for _ in range(11):
        c.dr_bus.send(error_frame())
    c.step()
    g = c.gateway
    assert g.mode == "fault" and g.fault == g.bus_fault == "CAN bus: 11 error frames within 100 ms (> 10)"
    assert c.master.error_frames == 51
    assert c.cw() == {"rail": CMD_QUICK_STOP, "seat": CMD_QUICK_STOP, "wheel": CMD_QUICK_STOP}   # that very cycle
    run(c, 3000, until=lambda: set(states(c).values()) == {State.SWITCH_ON_DISABLED})
    assert all(link.needs_boot for link in c.master.links.values())
    assert all(ax.end_stop_hits == 0 for ax in c.axes.values())
    # reset re-boots every node (0x1019 written again, pre-operational), then homing and running
    before = len(c.downloads)
    reset(c, 1)
    run(c, 20_000, until=lambda: g.mode == "running")
    assert boot_writes(c, before) == {nid: BOOT_WRITES for nid in NODES.values()}
    assert c.modes == ["homing", "running", "fault", "idle", "homing", "running"]
    assert g.fault == g.bus_fault == "" and c.cw() == dict.fromkeys(NODES, CMD_ENABLE_OPERATION)


def test_a_bus_that_goes_away_faults_safely_and_reset_recovers_once_it_is_back() -> None:
    with Chain(dataclasses.replace(OPTS, boot_timeout=0.2)) as c:
        c.boot()
        run(c, 20_000, until=lambda: c.gateway.mode == "running")
        g = c.gateway
        c.flaky.down = True
        c.step()                                  # no exception out of the cycle: every frame failed, counted
        assert g.mode == "fault" and g.send_errors == len(c.sent) == 4       # three RPDOs and the SYNC
        assert g.bus_fault == "CAN bus: send failed (CanOperationError: Failed to transmit: [Errno 100] Network " \
                              "is down)"
        run(c, 100)
        assert c.cw() == dict.fromkeys(NODES, CMD_QUICK_STOP) and g.send_errors == 4 * 101
        assert g.figures()["can_send_errors"] == 404
        # a reset while the bus is away: the boot hears no node and stays in fault
        reset(c, 1)
        run(c, 1)
        run(c, 5)
        assert g.mode == "fault" and "no boot-up or heartbeat within 0.2 s" in g.fault
        # the bus is back: the quick stops (still sent) reach the drives, which ramp down on their own, switch off
        c.flaky.down = False
        c.step()
        assert c.cw() == dict.fromkeys(NODES, CMD_QUICK_STOP) and g.bus_fault.startswith("CAN bus: send failed")
        run(c, 3000, until=lambda: set(states(c).values()) == {State.SWITCH_ON_DISABLED}
            and all(c.t - link.heartbeat_t < 0.05 for link in c.master.links.values()))    # and heard from again
        assert g.mode == "fault" and all(ax.end_stop_hits == 0 for ax in c.axes.values())
        before = len(c.downloads)
        reset(c, 2)
        run(c, 20_000, until=lambda: g.mode == "running")
        assert boot_writes(c, before) == {nid: BOOT_WRITES for nid in NODES.values()}
        assert c.modes == ["homing", "running", "fault", "idle", "fault", "idle", "homing", "running"]
        assert g.fault == "" and c.cw() == dict.fromkeys(NODES, CMD_ENABLE_OPERATION)


def test_a_drive_that_reboots_is_a_fault_the_others_go_safe_and_reset_re_boots_it(chain: Chain) -> None:
    c = chain
    g = c.gateway
    count = [0]

    def rail_at(x: float) -> Any:
        def sp(ch: Chain) -> Setpoints:
            count[0] += 1
            return {"rail": (count[0], ch.t + ch.dt, x, 0.0)}
        return sp

    run(c, 1500, sp=rail_at(0.05))                       # the rail tracks 5 cm
    assert g.mode == "running" and abs(c.axes["rail"].state.position - 0.05) < 0.001
    seat = c.drives.by_id[NODES["seat"]]
    seat.nmt_command(NMT_RESET_NODE, c.drives.send)      # the seat drive reboots: boot-up 0x702 [00]
    assert c.axes["seat"].read(ob.SYNC_COUNTER_OVERFLOW) == 0                 # its 0x1019 back to the EDS default
    c.step(rail_at(0.05)(c))
    assert g.mode == "fault" and g.fault == "seat: node rebooted (boot-up message while running)"
    # the seat, at 0x1019 = 0 again, takes our counting SYNC as one of the wrong length and says so (once)
    run(c, 20, sp=rail_at(0.05))
    assert c.axes["seat"].error_history == [ob.EMCY_SYNC_LENGTH] and c.master.links["seat"].emcy_count == 1
    # the healthy axes: the rail back to neutral through the envelope, then both disabled (shutdown 0x06)
    run(c, 20_000, sp=rail_at(0.05), until=lambda: c.cw().get("rail") == CMD_SHUTDOWN
        and c.cw().get("wheel") == CMD_SHUTDOWN and states(c)["rail"] is State.READY_TO_SWITCH_ON)
    assert abs(c.axes["rail"].state.position) < g.opts.home_tolerance["rail"]
    assert states(c) == {"rail": State.READY_TO_SWITCH_ON, "seat": State.SWITCH_ON_DISABLED,
                         "wheel": State.READY_TO_SWITCH_ON}
    assert "seat" not in c.cw()                         # not configured: no RPDO for it
    # reset re-boots the seat only (0x1019 written while it is pre-operational), the others are enabled again
    before = len(c.downloads)
    reset(c, 1)
    run(c, 20_000, until=lambda: g.mode == "running")
    assert boot_writes(c, before) == {NODES["seat"]: BOOT_WRITES}
    assert c.axes["seat"].read(ob.SYNC_COUNTER_OVERFLOW) == SYNC_COUNTER_OVERFLOW
    assert c.modes == ["homing", "running", "fault", "idle", "homing", "running"]
    errors = c.drives.counters.sync_length_errors
    run(c, 100)
    assert g.mode == "running" and g.fault == "" and c.cw() == dict.fromkeys(NODES, CMD_ENABLE_OPERATION)
    assert c.drives.counters.sync_length_errors == errors                   # every SYNC is one for it again


def test_the_first_boot_holds_the_sync_until_every_drive_counts_it() -> None:
    """Live, the SYNC loop runs on while the boot worker configures the drives one after the other by SDO. The
    first boot sends no SYNC until it is done: a drive still at the CiA 301 default 0x1019 = 0 takes a counting
    SYNC as one of the wrong length (EMCY 0x8240 into its error history, at every start of the cabin)."""
    with Chain() as c:
        c.master.feed(c.take_frames())             # the boot-up messages
        c.gateway.boot()
        early = cycles = 0
        for _ in range(200_000):                   # the cycles of the live loop meanwhile, on the simulated clock
            if not c.gateway.booting:
                break
            c.k += 1
            c.drives.tick(c.t)
            out = c.gateway.step(c.t, {}, c.take_frames(), 1)
            c.gateway.transmit(c.gw_bus.send, out)
            cycles += 1
            if any(ax.read(ob.SYNC_COUNTER_OVERFLOW) != SYNC_COUNTER_OVERFLOW for ax in c.axes.values()):
                early += sum(f.arbitration_id == 0x080 for f in out)    # a SYNC before every drive counts it
            c.drives.pump(0.005)                   # the boot's next SDO request, answered at once
        assert not c.gateway.booting and cycles > 3 * 10   # it took cycles: at least the SDOs of three nodes
        assert early == 0
        run(c, 20_000, until=lambda: c.gateway.mode == "running")
        assert c.drives.counters.sync_length_errors == 0 and c.drives.counters.syncs_lost == 0
        assert all(not ax.error_history for ax in c.axes.values())
        assert c.master.sync_count > 0 and not c.master.sync_hold
