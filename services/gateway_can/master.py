"""The CANopen master of the gateway (no Zenoh): boot-up, PDO configuration, CiA 402 supervision, SYNC cycle.

Built on the ``canopen`` package over a python-can bus (:func:`services.common.canbus.open_bus`): one
``canopen.Network`` on the bus and one ``RemoteNode`` per axis from ``config/drives/<axis>.eds`` (node ids 1 rail,
2 seat, 3 wheel).

Boot-up of one node (:meth:`Master.configure`, CiA 301 §7.3 "network management" and §7.5.2 "PDO"):

1. its boot-up message or a heartbeat within the consumer timeout, else wait for one (``--boot-timeout``;
   silence → :class:`MasterError`);
2. NMT "enter pre-operational" (PDO configuration is a pre-operational job), SDO uploads of the device type
   0x1000 (must be CiA 402, 0x0192 in the low 16 bits) and the identity 0x1018;
3. the scale objects 0x608F/0x6091/0x6092/0x6075/0x6076 by SDO → :class:`objects.AxisScale`;
4. the PDO mapping of the contract by SDO, each PDO disabled while it is re-mapped (CiA 301 §7.5.2.35/36: set
   COB-ID bit 31, sub-index 0 of the mapping to 0, the entries, sub-index 0 to the count, then the COB-ID with bit
   31 cleared), transmission type 1 (synchronous, every SYNC); read back and checked;
5. modes of operation 0x6060 (8 CSP rail/seat, 10 CST wheel), checked in 0x6061; producer heartbeat 0x1017;
   the option codes the gateway relies on (:data:`OPTION_CODES`); the SYNC: 0x1006 = 0, the synchronous counter
   overflow 0x1019 = :data:`SYNC_COUNTER_OVERFLOW` (CiA 301 §7.5.2.22: changed only while 0x1006 is 0; a drive left
   at 0x1019 = 0 would take our counting SYNC as one of the wrong length and raise EMCY 0x8240), the SYNC period
   0x1006 and the interpolation time period 0x60C2 = the same period (CiA 402: a CSP drive interpolates its
   targets over it), each read back; all of it while the node is pre-operational;
6. NMT start (operational), sent with the next cycle's frames, before its SYNC (:meth:`Master.cycle`).

The CiA 402 enable sequence runs in the cyclic path, by the controlword in the RPDO, with the statusword from the
TPDO checked at each step (:class:`DriveControl`): shutdown 0x06 → Ready to switch on, switch on 0x07 → Switched
on, enable operation 0x0F → Operation enabled; a step that does not reach its state within ``step_timeout`` is a
refusal = fault. Fault reset is the rising edge of controlword bit 7 (0x80), then the sequence again.

Cyclic path (:meth:`Master.cycle`, 1 kHz): one RPDO per active axis (controlword + target position in increments,
or target torque in ‰ of the rated torque) then the SYNC (COB-ID 0x80, no data). The drives apply the RPDO at
that SYNC and answer with TPDO1 (statusword, position, torque) and TPDO2 (velocity), decoded into the latest
:class:`Feedback` per axis, tagged with the number of the SYNC they answer (the SYNC count when received).

Frames in and out are the caller's (the gateway core is stepped with them, see gateway.py): :meth:`Master.feed`
hands received frames to canopen (SDO responses, heartbeats, EMCY: ``Network.notify``) and to the TPDO decoders;
:meth:`Master.cycle` returns the cyclic frames to send, in order — an NMT start of a node that finished its
boot-up, the RPDOs, the SYNC — so a node started by a boot-up in a worker thread answers exactly the first SYNC
sent after it, with no lock between the two threads. SDO transfers (boot-up, in a worker thread) go out through
canopen's network directly and get their responses from the next :meth:`feed`, within one cycle. No
``can.Notifier``: measured with canopen's Notifier thread on udp_multicast, every frame we sent came back to our
own socket and woke the receive thread, which took the GIL from the cyclic thread (cycle bodies of 450–950 µs at
1 kHz on 2 CPUs); the node drains the bus through python-can's public ``recv``. Heartbeats are time-stamped
with the master's clock when fed, i.e. after any stall of the gateway itself, so its own stalls are never
mistaken for a silent node.

PDO frames are packed/unpacked with ``struct`` from the mapping this master wrote and sent with ``bus.send``;
TPDOs are received with ``network.subscribe`` on their COB-IDs. canopen's generic PDO objects (``node.rpdo[1]
['Controlword'].raw = …; node.rpdo[1].transmit()``, and ``node.tpdo`` decoding per variable) do the same work
through per-variable objects and locks; :func:`pdo_costs` measures both (``make bench``): the struct path is
about an order of magnitude cheaper per frame, which matters at 1 kHz × 3 axes on a 2-CPU machine.

Heartbeat consumer: each heartbeat is time-stamped (monotonic, on arrival); a node silent for longer than
``heartbeat_factor`` × its producer period is a fault, and so is a boot-up message from a node that was running
(it has reset). EMCY consumer: ``node.emcy.add_callback`` → a fault with the code's text (code 0x0000 "error reset"
is not one).
"""

from __future__ import annotations

import collections
import math
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import can
import canopen
from canopen.emcy import EmcyError

from services.common.canbus import frame_bits
from services.drives import objects as ob
from services.drives.cia402 import State, state_of_statusword

SYNC_COB_ID = 0x80
SYNC_COUNTER_OVERFLOW = 240
"""CiA 301 0x1019: the SYNC carries a counter 1..240 (so a drive tells a lost SYNC from a late one); written to
every drive at boot. The one source of the value: the emulated drives read it from their 0x1019."""

OPTION_CODES: tuple[tuple[int, int, str], ...] = (
    (ob.QUICK_STOP_OPTION, 2, "the e-stop is a quick stop (controlword 0x02): the drive ramps down on its quick stop "
                              "deceleration 0x6085, then ends in Switch on disabled (DriveControl expects it)"),
    (ob.FAULT_REACTION_OPTION, 2, "a drive that faults stops itself on the quick stop ramp before Fault (the gateway "
                                  "can no longer steer it), rather than coasting"),
)
"""(object, value, why) written at boot: the CiA 402 option codes the gateway's safety behaviour relies on. Not
written: 0x605B shutdown and 0x605C disable operation (the gateway sends shutdown 0x06 only to an axis it has
brought to rest, and never disable operation), 0x605D halt (the gateway never sets the halt bit). Not read: 0x1003
(the error history; the EMCY consumer takes each error as it is sent)."""
_NO_VELOCITY = -(1 << 40)
NMT_BOOTUP = 0
NMT_OPERATIONAL = 0x05
NMT_NAMES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}

# Controlword *commands* (IEC 61800-7-201 controlword table), built from the bits of objects.py
CMD_DISABLE_VOLTAGE = 0x00
CMD_QUICK_STOP = ob.CW_ENABLE_VOLTAGE                               # 0x02: bit 2 (quick stop, active low) = 0
CMD_SHUTDOWN = ob.CW_ENABLE_VOLTAGE | ob.CW_QUICK_STOP              # 0x06
CMD_SWITCH_ON = CMD_SHUTDOWN | ob.CW_SWITCH_ON                      # 0x07
CMD_ENABLE_OPERATION = CMD_SWITCH_ON | ob.CW_ENABLE_OPERATION       # 0x0F
CMD_FAULT_RESET = ob.CW_FAULT_RESET                                 # 0x80

EMCY_TEXT: dict[int, str] = {
    ob.EMCY_FOLLOWING_ERROR: "following error",
    ob.EMCY_POSITION_LIMIT: "position limit / hard end stop",
    ob.EMCY_OVER_CURRENT: "continuous over-current",
    ob.EMCY_HEARTBEAT: "heartbeat consumer timeout",
    ob.EMCY_SYNC_LENGTH: "unexpected SYNC data length (synchronous counter overflow 0x1019 not as the SYNC)",
}


class MasterError(RuntimeError):
    """A node that cannot be brought up (no boot-up, SDO failure, wrong device, refused mode)."""


def state_name(state: State | None) -> str:
    """'operation_enabled', 'fault', … ('unknown' for a statusword pattern the profile does not define)."""
    return state.name.lower() if state is not None else "unknown"


def emcy_text(code: int, register: int = 0) -> str:
    """``"EMCY 0x8611 following error (register 0x81)"``; canopen's generic description for other codes."""
    desc = EMCY_TEXT.get(code) or EmcyError(code, register, b"", 0.0).get_desc() or "unknown"
    return f"EMCY 0x{code:04X} {desc} (register 0x{register:02X})"


# --- CiA 402 supervision of one drive (pure, cycle-driven) ------------------------------------------------


class DriveControl:
    """The controlword of one drive, cycle by cycle, from its goal and the statusword it reports.

    Goals: ``'enabled'`` (run the enable sequence, then hold Operation enabled), ``'disabled'`` (shutdown 0x06:
    power stage off, Ready to switch on), ``'quick_stop'`` (controlword 0x02: the drive stops on its quick stop ramp
    and, with option code 2, ends in Switch on disabled). A fault state is left only by :meth:`reset` (the rising
    edge of bit 7). ``fault`` holds the text of a refusal (a step that did not reach its state within
    ``step_timeout`` s) or of a drive that reported the Fault state; empty when healthy.
    """

    NEXT: ClassVar[dict[State, int]] = {
        State.SWITCH_ON_DISABLED: CMD_SHUTDOWN,
        State.READY_TO_SWITCH_ON: CMD_SWITCH_ON,
        State.SWITCHED_ON: CMD_ENABLE_OPERATION,
        State.OPERATION_ENABLED: CMD_ENABLE_OPERATION,
        State.QUICK_STOP_ACTIVE: CMD_QUICK_STOP,        # option 2: ends in Switch on disabled, then again
    }

    def __init__(self, step_timeout: float = 0.5) -> None:
        self.step_timeout = step_timeout
        self.goal = "disabled"
        self.controlword = CMD_SHUTDOWN
        self.state: State | None = None
        self.fault = ""
        self._reset = False
        self._step_key: tuple[State | None, int] | None = None
        self._step_t = 0.0
        self._held = False
        """Operation enabled was reached under the goal 'enabled' and not left since."""

    def set_goal(self, goal: str) -> None:
        if goal not in ("enabled", "disabled", "quick_stop"):
            raise ValueError(f"invalid drive goal {goal!r}")
        if goal != self.goal:
            self._held = False
        self.goal = goal

    def reset(self) -> None:
        """Clear the fault text; a drive in Fault gets the bit 7 edge at the next cycles."""
        self.fault = ""
        self._reset = True
        self._step_key = None
        self._held = False

    @property
    def enabled(self) -> bool:
        return self.state is State.OPERATION_ENABLED

    def step(self, statusword: int | None, now: float) -> int:
        """The controlword to send this cycle given the newest ``statusword`` (None: none yet)."""
        s = state_of_statusword(statusword) if statusword is not None else None
        self.state = s
        if s in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self._held = False         # a drive fault is reported as such, not as a drop-out
            if self._reset and s is State.FAULT_REACTION_ACTIVE:
                self.controlword = CMD_DISABLE_VOLTAGE     # reset asked for: wait for the reaction to end in Fault
                return self.controlword
            if self._reset and s is State.FAULT:
                # rising edge of bit 7: 0x00 for one cycle, then 0x80 until the drive leaves Fault
                self.controlword = CMD_FAULT_RESET if self.controlword == CMD_DISABLE_VOLTAGE or \
                    self.controlword == CMD_FAULT_RESET else CMD_DISABLE_VOLTAGE
                return self.controlword
            if not self.fault:
                self.fault = f"drive in {state_name(s)}"
            self.controlword = CMD_DISABLE_VOLTAGE
            return self.controlword
        self._reset = False
        if self.goal == "quick_stop":
            self.controlword = CMD_QUICK_STOP if s in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE) \
                else CMD_DISABLE_VOLTAGE
            return self.controlword
        if self.goal == "disabled":
            self.controlword = CMD_SHUTDOWN if s is not State.QUICK_STOP_ACTIVE else CMD_QUICK_STOP
            return self.controlword
        # goal 'enabled': a drive that leaves Operation enabled by itself (not in Fault: e.g. it lost its NMT state,
        # or its own logic switched it off) is a fault, never re-enabled behind the gateway's back: the neutral
        # check and the homing come first (reset)
        if s is State.OPERATION_ENABLED:
            self._held = True
        elif self._held:
            self._held = False
            if not self.fault:
                self.fault = f"dropped out of operation enabled (now {state_name(s)})"
        if self.fault:
            self.controlword = CMD_DISABLE_VOLTAGE
            return self.controlword
        # one step of the sequence; time each step from when its command was first sent
        cw = CMD_DISABLE_VOLTAGE if s is None or s is State.NOT_READY_TO_SWITCH_ON else self.NEXT[s]
        key = (s, cw)
        if s is State.OPERATION_ENABLED:
            self._step_key = None
        elif key != self._step_key:
            self._step_key, self._step_t = key, now
        elif now - self._step_t > self.step_timeout and not self.fault:
            self.fault = (f"enable refused: still {state_name(s)} {self.step_timeout:.2f} s after controlword "
                          f"0x{cw:02X}")
        self.controlword = cw
        return cw


# --- feedback ------------------------------------------------------------------------------------------


class Feedback(NamedTuple):
    """The newest TPDO data of one axis (SI units)."""

    cycle: int
    """SYNC number that TPDO1 answered (the SYNC count when it arrived)."""
    statusword: int
    position: float
    torque: float
    velocity: float
    velocity_cycle: int
    """SYNC number of TPDO2 (velocity)."""
    raw_position: int
    """Position actual value [increments]."""


@dataclass
class AxisLink:
    """One drive as the master sees it."""

    name: str
    node_id: int
    node: canopen.RemoteNode
    mode: int
    scale: ob.AxisScale = field(default_factory=ob.AxisScale)
    rpdo: struct.Struct = field(default_factory=lambda: struct.Struct("<Hi"))
    tpdo1: struct.Struct = field(default_factory=lambda: struct.Struct("<Hih"))
    tpdo2: struct.Struct = field(default_factory=lambda: struct.Struct("<i"))
    configured: bool = False
    """Configured by SDO and started (NMT operational)."""
    identity: tuple[int, int, int] = (0, 0, 0)
    """0x1018 vendor id, product code, revision."""
    heartbeat_t: float = -math.inf
    """Monotonic time of the last heartbeat (or boot-up)."""
    nmt_state: int = -1
    operational_seen: bool = False
    """A heartbeat said Operational since the NMT start (from then on any other state is a fault)."""
    booted: threading.Event = field(default_factory=threading.Event)
    fault: str = ""
    """Communication fault (heartbeat lost, EMCY, reboot, SDO failure); empty when healthy."""
    needs_boot: bool = True
    """Not configured since start or since communication was lost: a reset re-runs the boot-up."""
    emcy_count: int = 0
    tpdo_count: int = 0
    malformed: int = 0
    control: DriveControl = field(default_factory=DriveControl)
    _tp1: tuple[int, int, int, int] | None = None
    _tp2: tuple[int, int] | None = None
    first_sync: int = 0
    """The first SYNC the node answered after NMT start."""
    samples: int = 0
    """TPDO1 samples taken since then: the newest one answers SYNC first_sync + samples − 1."""
    _pending: list[list[int]] = field(default_factory=list)
    """TPDO samples not yet taken: [statusword, position, torque, velocity or _NO_VELOCITY] in increments/‰."""

    @property
    def feedback_sync(self) -> int:
        """Number of the SYNC the newest sample taken answers (−1 before any)."""
        return self.first_sync + self.samples - 1 if self.samples else -1

    def newest_answer(self) -> int:
        """Number of the SYNC the newest sample received answers, taken or not (first_sync − 1 before any)."""
        return self.first_sync + self.samples + len(self._pending) - 1

    def take_samples(self) -> list[tuple[float, float | None, float]]:
        """(position, velocity or None, torque) in SI of every TPDO1 received since the last call, oldest first.

        The drives answer every SYNC with one TPDO1 (+ TPDO2), computed after one step of the cycle period, so
        each sample is one period of drive time whenever it arrives (a late TPDO is still the next period)."""
        if not self._pending:
            return []
        pend, self._pending = self._pending, []
        self.samples += len(pend)
        sc = self.scale
        return [(sc.from_increments(p[1]), None if p[3] == _NO_VELOCITY else sc.from_increments(p[3]),
                 sc.torque_from_permille(p[2])) for p in pend]

    def feedback(self) -> Feedback | None:
        tp1, tp2 = self._tp1, self._tp2   # one read each: feed replaces the tuples whole
        if tp1 is None:
            return None
        cycle, sw, pos, torque = tp1
        vcycle, vel = tp2 if tp2 is not None else (-1, 0)
        sc = self.scale
        return Feedback(cycle, sw, sc.from_increments(pos), sc.torque_from_permille(torque),
                        sc.from_increments(vel), vcycle, pos)


@dataclass(frozen=True, slots=True)
class MasterConfig:
    axes: tuple[str, ...] = ob.AXES
    node_ids: Mapping[str, int] = field(default_factory=lambda: dict(ob.NODE_IDS))
    eds_dir: str | Path | None = None
    heartbeat_ms: int = 20
    """Producer heartbeat time written to 0x1017 of every drive [ms] (the CLI's --heartbeat-ms default)."""
    cycle_us: int = 1000
    """SYNC period [µs] written to 0x1006 of every drive at boot (the gateway's --sync-hz): a drive that
    interpolates its CSP targets, and the emulated one, advance this much per SYNC."""
    heartbeat_factor: float = 5.0
    # 3 periods (60 ms at 20 ms) was seen to lapse in CI on a loaded 2-CPU machine while the drives were healthy:
    # the emulator's heartbeat thread was not scheduled for 60 ms. 5 periods: a dead drive is seen within 100 ms.
    """A node silent for more than this many heartbeat periods is lost."""
    sdo_timeout: float = 1.0
    """SDO response timeout [s] (canopen's default 0.3 s is short for a loaded 2-CPU machine; 0.5 s was seen to
    time out at boot with the nine services of ``make run``)."""
    step_timeout: float = 0.5
    """Time allowed for each step of the enable sequence [s]."""

    feedback_timeout: float | None = None
    """[s] an axis whose newest TPDO answers a SYNC older than this is a fault (None: the heartbeat timeout, so
    an emulated drive in another process on a loaded machine is judged as its heartbeat is)."""

    @property
    def heartbeat_timeout(self) -> float:
        return self.heartbeat_factor * self.heartbeat_ms / 1000.0

    @property
    def feedback_timeout_cycles(self) -> int:
        t = self.feedback_timeout if self.feedback_timeout is not None else self.heartbeat_timeout
        return max(3, math.ceil(t * 1e6 / self.cycle_us))


class Master:
    """CANopen master of the three drives on ``bus`` (which it does not close: the caller opened it)."""

    def __init__(self, bus: can.BusABC, cfg: MasterConfig | None = None,
                 listeners: Sequence[can.Listener] = (), clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg or MasterConfig()
        self.bus = bus
        self.clock = clock
        """Time of the heartbeat consumer [s]: monotonic, or a fake clock in lock-step."""
        self.network = canopen.Network(bus)
        self.sync_count = 0
        self.sync_hold = False
        """No SYNC while True (the first boot: a drive not yet given 0x1019 would take a counting SYNC as one of
        the wrong length); the cycle's other frames go on."""
        self.tx_frames = 0
        self.tx_bits = 0
        self.rx_frames = 0
        self.rx_bits = 0
        self._start: list[AxisLink] = []
        """Nodes whose boot-up is done, to be started (NMT) in the next cycle's frames, before its SYNC."""
        self._start_lock = threading.Lock()
        self._on_fault: Callable[[str, str], None] | None = None
        # SYNC with the CiA 301 synchronous counter (1..240, wrapping): a drive can tell a lost SYNC from a late one
        self._sync_msgs = [can.Message(arbitration_id=SYNC_COB_ID, data=bytes([k]), is_extended_id=False)
                           for k in range(1, SYNC_COUNTER_OVERFLOW + 1)]
        self._sync_bits = frame_bits(1)
        self.links: dict[str, AxisLink] = {}
        for name in self.cfg.axes:
            nid = self.cfg.node_ids[name]
            od = ob.load_od(name, self.cfg.eds_dir, nid)
            node = canopen.RemoteNode(nid, od)
            node.sdo.RESPONSE_TIMEOUT = self.cfg.sdo_timeout
            self.network.add_node(node)
            link = AxisLink(name=name, node_id=nid, node=node, mode=ob.AXIS_MODES[name],
                            control=DriveControl(self.cfg.step_timeout))
            self.links[name] = link
            node.nmt.add_heartbeat_callback(self._heartbeat_cb(link))
            node.emcy.add_callback(self._emcy_cb(link))
            self.network.subscribe(ob.PDO_BASES[ob.TPDO1_COMM] + nid, self._tpdo1_cb(link))
            self.network.subscribe(ob.PDO_BASES[ob.TPDO2_COMM] + nid, self._tpdo2_cb(link))
        # no can.Notifier: the cyclic thread feeds the frames itself (feed), see the module docstring
        self.listeners: list[Any] = [*self.network.listeners, _Counter(self), *listeners]
        self.malformed_rx = 0
        self.error_frames = 0
        """CAN error frames received (python-can ``is_error_frame``: a controller that reports bus errors)."""
        self._error_t: collections.deque[float] = collections.deque(maxlen=4096)

    # --- callbacks (from feed: short, never raise) ---

    def _heartbeat_cb(self, link: AxisLink) -> Callable[[int], None]:
        def cb(state: int) -> None:
            link.heartbeat_t = self.clock()
            if state == NMT_BOOTUP and link.configured:
                self._fault(link, "node rebooted (boot-up message while running)")
                link.configured = False
                link.needs_boot = True
            if state == NMT_OPERATIONAL and link.configured:
                link.operational_seen = True
            link.nmt_state = state
            link.booted.set()
        return cb

    def _emcy_cb(self, link: AxisLink) -> Callable[[EmcyError], None]:
        def cb(err: EmcyError) -> None:
            if err.code == ob.EMCY_NO_ERROR:
                return
            link.emcy_count += 1
            self._fault(link, emcy_text(err.code, err.register))
        return cb

    def _tpdo1_cb(self, link: AxisLink) -> Callable[[int, bytearray, float], None]:
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            try:
                sw, pos, torque = link.tpdo1.unpack(data)
            except struct.error:
                link.malformed += 1
                return
            link._tp1 = (self.sync_count, sw, pos, torque)
            if len(link._pending) < 1000:
                link._pending.append([sw, pos, torque, _NO_VELOCITY])
            link.tpdo_count += 1
        return cb

    def _tpdo2_cb(self, link: AxisLink) -> Callable[[int, bytearray, float], None]:
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            try:
                (vel,) = link.tpdo2.unpack(data)
            except struct.error:
                link.malformed += 1
                return
            link._tp2 = (self.sync_count, vel)
            if link._pending and link._pending[-1][3] == _NO_VELOCITY:
                link._pending[-1][3] = vel     # TPDO2 follows the TPDO1 of the same SYNC
        return cb

    def _fault(self, link: AxisLink, text: str) -> None:
        if not link.fault:
            link.fault = text
            if self._on_fault is not None:
                self._on_fault(link.name, text)

    def on_fault(self, cb: Callable[[str, str], None] | None) -> None:
        """Call ``cb(axis, text)`` (from whichever thread detects it) when an axis gets a communication fault."""
        self._on_fault = cb

    # --- boot-up ---

    def wait_boot(self, name: str, timeout: float) -> bool:
        """Wait for a boot-up message or a heartbeat of ``name`` (True when one arrived within ``timeout``)."""
        return self.links[name].booted.wait(timeout)

    def configure(self, name: str, boot_timeout: float = 5.0) -> None:
        """Boot-up steps 1–6 of the module docstring for one axis; :class:`MasterError` with the reason."""
        link = self.links[name]
        link.needs_boot = True
        # the node is there if heard from within the consumer timeout (its boot-up message or a heartbeat);
        # otherwise wait for a fresh sign of life. Until the node is heard from, its RPDOs go on as they were
        # (a drive left enabled behind a bus that went away still gets the quick stop when it comes back)
        if self.clock() - link.heartbeat_t > self.cfg.heartbeat_timeout:
            link.booted.clear()
            if not self.wait_boot(name, boot_timeout):
                raise MasterError(f"{name} (node {link.node_id}): no boot-up or heartbeat within "
                                  f"{boot_timeout:g} s")
        link.configured = False                # re-mapped from here: no RPDO until the NMT start
        link._tp1 = link._tp2 = None
        link._pending = []
        node = link.node
        try:
            node.nmt.send_command(0x80)        # enter pre-operational
            dtype = int(node.sdo[ob.DEVICE_TYPE].raw)
            if dtype & 0xFFFF != ob.DEVICE_TYPE_VALUE & 0xFFFF:
                raise MasterError(f"{name} (node {link.node_id}): device type 0x{dtype:08X} is not a CiA 402 drive")
            link.identity = (int(node.sdo[ob.IDENTITY][1].raw), int(node.sdo[ob.IDENTITY][2].raw),
                             int(node.sdo[ob.IDENTITY][3].raw))
            link.scale = ob.AxisScale.from_reader(ob.sdo_reader(node))
            od = node.object_dictionary
            rpdo_map = ob.default_rpdo1(name)
            link.rpdo = struct.Struct(self._map_pdo(node, ob.RPDO1_COMM, ob.RPDO1_MAP, rpdo_map))
            link.tpdo1 = struct.Struct(self._map_pdo(node, ob.TPDO1_COMM, ob.TPDO1_MAP, ob.TPDO1_DEFAULT))
            link.tpdo2 = struct.Struct(self._map_pdo(node, ob.TPDO2_COMM, ob.TPDO2_MAP, ob.TPDO2_DEFAULT))
            read = ob.sdo_reader(node)
            for comm, mapi, entries in ((ob.RPDO1_COMM, ob.RPDO1_MAP, rpdo_map),
                                        (ob.TPDO1_COMM, ob.TPDO1_MAP, ob.TPDO1_DEFAULT),
                                        (ob.TPDO2_COMM, ob.TPDO2_MAP, ob.TPDO2_DEFAULT)):
                lay = ob.pdo_layout(od, comm, mapi, read)
                if lay.entries != entries or not lay.valid or lay.transmission_type != 1:
                    raise MasterError(f"{name}: PDO 0x{mapi:04X} reads back as {lay} after mapping")
            node.sdo[ob.MODES_OF_OPERATION].raw = link.mode
            shown = int(node.sdo[ob.MODES_DISPLAY].raw)
            if shown != link.mode:
                raise MasterError(f"{name}: mode of operation {link.mode} refused (0x6061 shows {shown})")
            node.sdo[ob.PRODUCER_HEARTBEAT].raw = self.cfg.heartbeat_ms
            self._write_sync_objects(name, node)
        except KeyError as exc:
            raise MasterError(f"{name}: the EDS lacks object {exc.args[0]} the gateway writes at boot") from None
        except MasterError:
            raise
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError, ob.PdoMappingError, can.CanError) as exc:
            raise MasterError(f"{name} (node {link.node_id}): SDO failure: {exc}") from None
        link.heartbeat_t = self.clock()
        link.fault = ""
        link.control = DriveControl(self.cfg.step_timeout)
        link.needs_boot = False
        with self._start_lock:                 # NMT start goes out with the next cycle (see cycle)
            self._start.append(link)

    def _write_sync_objects(self, name: str, node: canopen.RemoteNode) -> None:
        """Option codes, 0x1019, 0x1006 and 0x60C2 (boot step 5), each read back; MasterError if one is not kept."""
        sdo = node.sdo
        od = node.object_dictionary
        for index in (ob.SYNC_COUNTER_OVERFLOW, ob.INTERPOLATION_TIME_PERIOD, *(i for i, _, _ in OPTION_CODES)):
            if index not in od:
                raise KeyError(f"0x{index:04X}")
        for index, value, _why in OPTION_CODES:
            sdo[index].raw = value
            if int(sdo[index].raw) != value:
                raise MasterError(f"{name}: option code 0x{index:04X} = {value} not kept")
        sdo[ob.COMM_CYCLE_PERIOD].raw = 0                  # 0x1019 may change only while 0x1006 is 0 (CiA 301)
        sdo[ob.SYNC_COUNTER_OVERFLOW].raw = SYNC_COUNTER_OVERFLOW
        if int(sdo[ob.SYNC_COUNTER_OVERFLOW].raw) != SYNC_COUNTER_OVERFLOW:
            raise MasterError(f"{name}: synchronous counter overflow {SYNC_COUNTER_OVERFLOW} refused (0x1019)")
        sdo[ob.COMM_CYCLE_PERIOD].raw = self.cfg.cycle_us
        if int(sdo[ob.COMM_CYCLE_PERIOD].raw) != self.cfg.cycle_us:
            raise MasterError(f"{name}: SYNC period {self.cfg.cycle_us} µs refused (0x1006)")
        value, exp = ob.interpolation_period(self.cfg.cycle_us)
        ip = sdo[ob.INTERPOLATION_TIME_PERIOD]
        ip[1].raw = value
        ip[2].raw = exp
        if (int(ip[1].raw), int(ip[2].raw)) != (value, exp):
            raise MasterError(f"{name}: interpolation time period {value}e{exp} s refused (0x60C2)")

    @staticmethod
    def _map_pdo(node: canopen.RemoteNode, comm: int, mapi: int, entries: Sequence[ob.Mapped]) -> str:
        """Write one PDO's mapping by SDO (CiA 301 §7.5.2.35/36 procedure); returns its struct format."""
        fmt = ob.check_mapping(node.object_dictionary, tuple(entries))
        cob = ob.PDO_BASES[comm] + int(node.id or 0)
        sdo = node.sdo
        sdo[comm][1].raw = cob | ob.PDO_DISABLED       # 1. disable the PDO
        sdo[mapi][0].raw = 0                           # 2. disable the mapping
        for k, m in enumerate(entries, start=1):       # 3. the entries
            sdo[mapi][k].raw = ob.mapping_value(m)
        sdo[mapi][0].raw = len(entries)                # 4. enable the mapping
        sdo[comm][2].raw = 1                           # synchronous, every SYNC
        sdo[comm][1].raw = cob                         # 5. enable the PDO
        return fmt

    def read_mapping(self, name: str) -> dict[int, ob.PdoLayout]:
        """The three PDOs of ``name`` read back by SDO (for tests and diagnostics)."""
        node = self.links[name].node
        read = ob.sdo_reader(node)
        od = node.object_dictionary
        return {mapi: ob.pdo_layout(od, comm, mapi, read) for comm, mapi in
                ((ob.RPDO1_COMM, ob.RPDO1_MAP), (ob.TPDO1_COMM, ob.TPDO1_MAP), (ob.TPDO2_COMM, ob.TPDO2_MAP))}

    # --- receiving ---

    def feed(self, frames: Iterable[can.Message]) -> int:
        """Hand received frames to canopen and the listeners (never raises); returns how many."""
        n = 0
        listeners = self.listeners
        for msg in frames:
            n += 1
            if msg.is_error_frame:         # canopen's listener ignores them: counted here, judged by the gateway
                self.error_frames += 1
                self._error_t.append(self.clock())
            for lst in listeners:
                try:
                    lst.on_message_received(msg)
                except Exception:           # a callback must not stop the cycle
                    self.malformed_rx += 1
        return n

    def error_burst(self, window: float) -> int:
        """Error frames received within the last ``window`` s (on the master's clock)."""
        q = self._error_t
        t0 = self.clock() - window
        while q and q[0] < t0:
            q.popleft()
        return len(q)

    # --- cyclic path ---

    def cycle(self, commands: Mapping[str, tuple[int, float]]) -> list[can.Message]:
        """The frames of one cycle, in the order to send them: NMT start of the nodes whose boot-up is done
        (they answer this cycle's SYNC first), the RPDO of every configured axis in ``commands`` (controlword,
        target in SI: m/rad, or N·m for CST), then the SYNC (CiA 301 counter 1..240; none while
        :attr:`sync_hold`). :attr:`sync_count` is the number of the newest SYNC."""
        frames: list[can.Message] = []
        bits = 0
        if self._start:
            with self._start_lock:
                start, self._start = self._start, []
            for link in start:
                frames.append(can.Message(arbitration_id=0x000, data=bytes([0x01, link.node_id]),
                                          is_extended_id=False))
                bits += frame_bits(2)
                link.first_sync = self.sync_count + 1
                link.samples = 0
                link.operational_seen = False
                link._pending = []
                link.configured = True
        for name, (cw, target) in commands.items():
            link = self.links[name]
            if not link.configured:
                continue
            sc = link.scale
            raw = sc.torque_to_permille(target) if link.mode == ob.MODE_CST else _sat32(sc.to_increments(target))
            data = link.rpdo.pack(cw & 0xFFFF, raw)
            frames.append(can.Message(arbitration_id=ob.PDO_BASES[ob.RPDO1_COMM] + link.node_id, data=data,
                                      is_extended_id=False))
            bits += frame_bits(len(data))
        if not self.sync_hold:
            self.sync_count += 1
            frames.append(self._sync_msgs[(self.sync_count - 1) % SYNC_COUNTER_OVERFLOW])
            bits += self._sync_bits
        self.tx_frames += len(frames)
        self.tx_bits += bits
        return frames

    def check_heartbeats(self, now: float | None = None) -> None:
        """Supervise every configured drive, not only its heartbeat: a heartbeat older than the consumer timeout,
        an NMT state other than Operational in its heartbeat (after it once said Operational), or TPDOs that stopped
        answering the SYNC (the newest one older than ``feedback_timeout_cycles``) is a fault with its reason, and
        the node is re-booted by the next reset (one NMT frame from anyone on the bus takes a drive out of
        Operational: its PDOs stop while its heartbeat goes on)."""
        t = self.clock() if now is None else now
        limit = self.cfg.heartbeat_timeout
        lag_max = self.cfg.feedback_timeout_cycles
        for link in self.links.values():
            if not link.configured or link.needs_boot:
                continue
            nid = link.node_id
            lag = self.sync_count - link.newest_answer()
            if t - link.heartbeat_t > limit:
                link.needs_boot = True
                silent = (t - link.heartbeat_t) * 1e3
                self._fault(link, f"heartbeat lost: node {nid} silent for {silent:.0f} ms "
                                  f"(> {limit * 1e3:.0f} ms)")
            elif link.operational_seen and link.nmt_state != NMT_OPERATIONAL:
                link.needs_boot = True
                state = NMT_NAMES.get(link.nmt_state, f"0x{link.nmt_state:02X}")
                self._fault(link, f"node {nid} left Operational: its heartbeat says {state}")
            elif lag > lag_max:
                link.needs_boot = True
                self._fault(link, f"no feedback from node {nid} for {lag} SYNCs (> {lag_max})")

    def close(self) -> None:
        """Mark every axis unconfigured (the bus stays open: its owner shuts it down)."""
        for link in self.links.values():
            link.configured = False


def _own_ids(master: Master) -> frozenset[int]:
    """COB-IDs only the master sends (udp_multicast loops them back to its own socket)."""
    own = {SYNC_COB_ID, 0x000}
    for link in master.links.values():
        own |= {ob.PDO_BASES[ob.RPDO1_COMM] + link.node_id, 0x600 + link.node_id}
    return frozenset(own)


class _Counter(can.Listener):
    """Counts the frames the master receives, except its own."""

    def __init__(self, master: Master) -> None:
        self.m = master
        self.own = _own_ids(master)

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id in self.own:
            return
        self.m.rx_frames += 1
        self.m.rx_bits += frame_bits(min(msg.dlc, 8))


def _sat32(v: int) -> int:
    return -0x80000000 if v < -0x80000000 else 0x7FFFFFFF if v > 0x7FFFFFFF else v


def pdo_costs(n: int = 2000) -> dict[str, float]:
    """µs per RPDO packed and per TPDO decoded: struct (this master) vs canopen's generic PDO objects.

    Runs on a ``virtual`` bus of its own with nothing listening (the send cost of the bus itself is included in
    both figures alike).
    """
    from canopen.pdo.base import PdoMap  # noqa: F401 (import check: canopen's generic PDO objects)

    bus = can.Bus(interface="virtual", channel=f"pdo_costs_{id(object())}", receive_own_messages=False)
    net = canopen.Network(bus)
    node = canopen.RemoteNode(1, ob.load_od("rail"))
    net.add_node(node)
    out: dict[str, float] = {}
    try:
        node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
        node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
        rp = node.rpdo[1]
        tp = node.tpdo[1]
        cw_var, tgt_var = rp["Controlword"], rp["Target position"]
        t0 = time.perf_counter()
        for k in range(n):
            cw_var.raw = 0x0F
            tgt_var.raw = k
            rp.transmit()
        out["canopen_rpdo_us"] = (time.perf_counter() - t0) / n * 1e6
        st = struct.Struct("<Hi")
        t0 = time.perf_counter()
        for k in range(n):
            bus.send(can.Message(arbitration_id=0x201, data=st.pack(0x0F, k), is_extended_id=False))
        out["struct_rpdo_us"] = (time.perf_counter() - t0) / n * 1e6
        data = bytearray(struct.pack("<Hih", 0x27, 12345, -7))
        t0 = time.perf_counter()
        for _ in range(n):
            tp.on_message(tp.cob_id, data, 0.0)
            _ = (tp["Statusword"].raw, tp["Position actual value"].raw, tp["Torque actual value"].raw)
        out["canopen_tpdo_us"] = (time.perf_counter() - t0) / n * 1e6
        st1 = struct.Struct("<Hih")
        t0 = time.perf_counter()
        for _ in range(n):
            _ = st1.unpack(data)
        out["struct_tpdo_us"] = (time.perf_counter() - t0) / n * 1e6
    finally:
        bus.shutdown()
    return out
