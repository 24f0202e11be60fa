"""The CAN options shared by the gateway and the drive emulator, and the bus they open.

``--can-interface`` picks a python-can backend by name (python-can's own ``interface=`` argument):

* ``udp_multicast`` (default) — python-can's ``UdpMulticastBus``: every process on the machine that joins the
  same group and port sees every frame, so the emulator and the gateway run as separate processes without vcan.
  Classic CAN frames only (``fd=False``). The default group is ``UdpMulticastBus.DEFAULT_GROUP_IPv4``; the
  UDP port defaults to 43113, and tests give each run a free port of its own, because a Linux socket bound to a
  port receives the datagrams of every group joined on that port.
* ``socketcan`` — real drives (``can0``); the bit rate is set with ``ip link``, not here.
* ``virtual`` — python-can's in-process bus (several buses with the same channel in one process).

``--bitrate`` is passed to socketcan set-ups that accept it and is used for bus-load figures
(:func:`frame_bits`).
"""

from __future__ import annotations

import argparse
import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus

INTERFACES = ("udp_multicast", "socketcan", "virtual")
DEFAULT_INTERFACE = "udp_multicast"
DEFAULT_PORT = 43113
DEFAULT_BITRATE = 1_000_000
DEFAULT_CHANNELS: dict[str, str] = {
    "udp_multicast": UdpMulticastBus.DEFAULT_GROUP_IPv4,
    "socketcan": "can0",
    "virtual": "minisim",
}


@dataclass(frozen=True, slots=True)
class CanOptions:
    """How to reach the CAN bus (the shared ``--can-*`` options)."""

    interface: str = DEFAULT_INTERFACE
    """python-can interface name: 'udp_multicast', 'socketcan' or 'virtual'."""
    channel: str = DEFAULT_CHANNELS[DEFAULT_INTERFACE]
    """Multicast group (udp_multicast), network device (socketcan) or channel name (virtual)."""
    bitrate: int = DEFAULT_BITRATE
    """Nominal bit rate [bit/s] (bus-load figures; socketcan)."""
    port: int = DEFAULT_PORT
    """UDP port of the multicast group (udp_multicast only)."""

    def __post_init__(self) -> None:
        if self.interface not in INTERFACES:
            raise ValueError(f"invalid CAN interface {self.interface!r}: expected one of {', '.join(INTERFACES)}")
        if not self.channel:
            raise ValueError("empty CAN channel")
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise ValueError(f"invalid bit rate {self.bitrate}: expected 10000..1000000 bit/s")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"invalid UDP port {self.port}: expected 1..65535")


def _port(value: str) -> int:
    try:
        port = int(value, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid port {value!r}: expected an integer 1..65535") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"invalid port {value!r}: expected 1..65535")
    return port


def _bitrate(value: str) -> int:
    try:
        rate = int(float(value))
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid bit rate {value!r}: expected bit/s, e.g. 1000000") from None
    if not 10_000 <= rate <= 1_000_000:
        raise argparse.ArgumentTypeError(f"invalid bit rate {value!r}: expected 10000..1000000 bit/s")
    return rate


def add_can_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--can-interface``, ``--can-channel``, ``--bitrate`` and ``--can-port`` (in a group of their own)."""
    g = parser.add_argument_group("CAN bus")
    g.add_argument("--can-interface", choices=INTERFACES, default=DEFAULT_INTERFACE,
                   help=f"python-can interface ({DEFAULT_INTERFACE})")
    g.add_argument("--can-channel", default=None, metavar="CHANNEL",
                   help="multicast group, network device or virtual channel (default: "
                        + ", ".join(f"{k} {v}" for k, v in DEFAULT_CHANNELS.items()) + ")")
    g.add_argument("--bitrate", type=_bitrate, default=DEFAULT_BITRATE, metavar="BIT/S",
                   help=f"nominal bit rate, for socketcan and bus-load figures ({DEFAULT_BITRATE})")
    g.add_argument("--can-port", type=_port, default=DEFAULT_PORT, metavar="PORT",
                   help=f"UDP port of the udp_multicast group ({DEFAULT_PORT})")


def can_options(args: argparse.Namespace) -> CanOptions:
    """The :class:`CanOptions` given by the options of :func:`add_can_arguments` on ``args``."""
    interface = args.can_interface
    return CanOptions(interface=interface, channel=args.can_channel or DEFAULT_CHANNELS[interface],
                      bitrate=args.bitrate, port=args.can_port)


def can_argv(opts: CanOptions) -> list[str]:
    """Command-line arguments that reproduce ``opts`` (for starting the emulator from the gateway or a test)."""
    return ["--can-interface", opts.interface, "--can-channel", opts.channel, "--bitrate", str(opts.bitrate),
            "--can-port", str(opts.port)]


def open_bus(opts: CanOptions) -> can.BusABC:
    """Open the python-can bus described by ``opts`` (classic CAN frames; own frames not received)."""
    if opts.interface == "udp_multicast":
        # the kernel's default receive buffer (~200 kB, ~250 datagrams) is kept on purpose: a process that falls
        # behind then loses frames (counted: the SYNC counter, heartbeats) instead of queueing seconds of them —
        # with a 4 MB buffer an overloaded emulator answered SDO requests seconds late (make run on 2 CPUs)
        return can.Bus(interface="udp_multicast", channel=opts.channel, port=opts.port, fd=False)
    if opts.interface == "socketcan":
        return can.Bus(interface="socketcan", channel=opts.channel)
    return can.Bus(interface="virtual", channel=opts.channel, receive_own_messages=False)


class LockstepBus(can.BusABC):
    """One end of an in-process pair of CAN buses for lock-step stepping (a python-can backend: ``BusABC`` with
    ``send`` and ``_recv_internal``): a frame sent on one end is received on the other, in order, with no thread
    and no copy; a receive with a timeout waits for the next frame. python-can's ``virtual`` bus deep-copies every
    frame into a queue (37 µs per frame here against 1.7 µs); minisim's senders never modify a frame after sending
    it, so none needs copying. :meth:`pair` makes the two ends."""

    def __init__(self, channel: Any = "lockstep", **kwargs: Any) -> None:
        self.peer: LockstepBus | None = None
        self.queue: collections.deque[can.Message] = collections.deque()
        self._arrived = threading.Event()
        self._waiting = False
        """A receive waits for the next frame: the sender wakes it (else no Event to set: a lock per frame)."""
        self.channel_info = f"lockstep {channel}"
        super().__init__(channel=channel, **kwargs)

    @classmethod
    def pair(cls, channel: str = "lockstep") -> tuple[LockstepBus, LockstepBus]:
        a, b = cls(channel), cls(channel)
        a.peer, b.peer = b, a
        return a, b

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.peer is None:
            raise can.CanOperationError("lockstep bus without a peer")
        peer = self.peer
        peer.queue.append(msg)
        if peer._waiting:
            peer._arrived.set()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        q = self.queue
        if q:
            return q.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        # wait for a frame (a receive with a timeout must not spin): clear, say so, look again, then wait — a sender
        # appends before it looks at _waiting, so a frame sent in between is never missed
        self._arrived.clear()
        self._waiting = True
        try:
            if not q:
                self._arrived.wait(timeout)
        finally:
            self._waiting = False
        return (q.popleft(), False) if q else (None, False)


def drain(bus: can.BusABC, max_frames: int = 10_000, max_errors: int = 8) -> tuple[list[can.Message], int]:
    """Every frame waiting on ``bus`` (``bus.recv(0)``, never blocking), oldest first, and how many could not be
    decoded (python-can raises for a broken datagram: counted and skipped, the next one is read). At most
    ``max_errors`` errors per call: a bus whose receive fails every time (socketcan on an interface that went
    down) once raised 10 000 times in each 1 ms cycle; the frames behind them wait for the next call."""
    frames: list[can.Message] = []
    errors = 0
    recv = bus.recv
    while len(frames) < max_frames and errors < max_errors:
        try:
            msg = recv(0.0)
        except (can.CanError, OSError, ValueError):
            errors += 1
            continue
        if msg is None:
            break
        frames.append(msg)
    return frames, errors


_BITS: dict[tuple[int, bool], int] = {}


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Nominal length of a classic data frame in bits, with worst-case bit stuffing and the 3-bit intermission.

    Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis: refuted, revisited and
    revised", Real-Time Systems 35 (2007), eq. (2): 8n + g + 13 + ⌊(g + 8n − 1)/4⌋ with g = 34 stuffed bits of
    header and CRC for 11-bit identifiers (54 for 29-bit). 8 data bytes, standard id → 135 bits.
    """
    b = _BITS.get((dlc, extended))
    if b is not None:
        return b
    if not 0 <= dlc <= 8:
        raise ValueError(f"invalid DLC {dlc}: expected 0..8")
    g = 54 if extended else 34
    b = _BITS[dlc, extended] = 8 * dlc + g + 13 + (g + 8 * dlc - 1) // 4
    return b


# --- CAN trace: every frame of one bus in a python-can log file --------------------------------------------------

CAN_LOG_SUFFIXES = (".asc", ".blf", ".csv", ".log", ".trc")
"""The ``can.Logger`` formats a trace may be written in: those ``can.LogReader`` reads back with no extra package
(.mf4 needs asammdf, .txt is write-only, .db runs a thread of its own). .csv has no direction column."""


def check_log_path(path: str | Path) -> Path:
    """``path`` as a CAN trace to write (overwritten if it exists): a suffix of :data:`CAN_LOG_SUFFIXES` (any
    case), in an existing folder, not a folder itself; ValueError with a one-line reason. Opens nothing."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{path}: is a folder, expected a file name such as can.blf")
    if p.suffix.lower() not in CAN_LOG_SUFFIXES:
        what = f"unsupported suffix {p.suffix!r}" if p.suffix else "no suffix"
        raise ValueError(f"{path}: {what}, expected one of {', '.join(CAN_LOG_SUFFIXES)}")
    parent = p.parent
    if not parent.is_dir():
        raise ValueError(f"{path}: folder {parent} {'is not a folder' if parent.exists() else 'does not exist'}")
    return p


class CanTrace:
    """The frames handed to :meth:`sent` and :meth:`received`, written to ``path`` by ``can.Logger`` (the format
    by the suffix, :func:`check_log_path`) in a thread of its own.

    The callers (the 1 kHz loop, canopen's SDO worker) only append to a queue: formatting, BLF's compression of a
    128 KiB container every ~2700 frames (3.5 ms measured) and the writes happen in the writer thread, which wakes
    every ``period`` s and pauses every :attr:`BATCH` frames. Received frames keep their timestamp (the
    interface's; ``clock()`` when it has none, as LockstepBus frames) and is_rx=True; sent ones get ``clock()`` at
    the send and is_rx=False. The file is complete and readable by ``can.LogReader`` once :meth:`stop` returned.
    A write error (disk full) is logged once as a warning and counted in :attr:`errors`; logging then stops, the
    callers go on. More than ``max_pending`` frames waiting (a stalled disk) are dropped and counted."""

    BATCH = 16
    PAUSE_S = 1e-4
    """The writer sleeps this long after every BATCH frames (~80 µs of its Python): a loop thread waking meanwhile
    gets the GIL at once, not after the switch interval. Still ~60k frames/s, 6× a 1 Mbit/s bus at 1 kHz SYNC."""

    def __init__(self, path: str | Path, *, clock: Callable[[], float] = time.time, channel: str | None = None,
                 max_pending: int = 100_000, period: float = 0.1, log: logging.Logger | None = None) -> None:
        """``channel``: the channel name written in a .log file (python-can's default 'vcan0' otherwise; the other
        formats number the one channel 1). Opens the file: OSError if it cannot."""
        self.path = check_log_path(path)
        self.clock = clock
        self.max_pending = max_pending
        self.period = period
        self.log = log or logging.getLogger("minisim.can_log")
        kwargs: dict[str, Any] = {}
        if channel and self.path.suffix.lower() == ".log":
            kwargs["channel"] = "".join(channel.split())   # the .log reader splits its lines on whitespace
        self.writer: can.Listener = can.Logger(self.path, **kwargs)   # a MessageWriter: on_message_received, stop
        self.frames = 0
        """Frames handed to the writer."""
        self.errors = 0
        self.dropped = 0
        """Frames queued but not written: the queue was full, or they waited when a write failed (frames offered
        after the failure are not logged, nor counted)."""
        self._pending: collections.deque[tuple[float, bool, can.Message]] = collections.deque()
        self._open = True
        self._count_lock = threading.Lock()        # the rare counter updates from several threads
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-log", daemon=True)
        self._thread.start()

    def sent(self, msg: can.Message) -> None:
        """Log ``msg`` as sent now (any thread; never raises). ``msg`` must not be modified afterwards (none of
        minisim's senders does: see LockstepBus); the copy with its direction and time is made in the writer."""
        if self._open:
            if len(self._pending) < self.max_pending:
                self._pending.append((self.clock(), False, msg))
            else:
                self._drop(1)

    def received(self, msg: can.Message) -> None:
        """Log ``msg`` as received, at its own timestamp (any thread; never raises)."""
        if self._open:
            if len(self._pending) < self.max_pending:
                self._pending.append((msg.timestamp or self.clock(), True, msg))
            else:
                self._drop(1)

    def figures(self) -> dict[str, int]:
        """``can_log_frames``, ``can_log_errors``, ``can_log_dropped`` (for a status's extra)."""
        return {"can_log_frames": self.frames, "can_log_errors": self.errors, "can_log_dropped": self.dropped}

    def stop(self) -> None:
        """Write what is queued and close the file (``writer.stop()``); idempotent, never raises."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        self._thread.join()
        self._write_pending(pause=False)
        if self._open:
            self._open = False
            try:
                self.writer.stop()
            except Exception as exc:    # the file's last buffer or BLF's header could not be written
                self._fail(exc)

    def _drop(self, n: int) -> None:
        with self._count_lock:
            self.dropped += n

    def _run(self) -> None:
        while not self._stopping.wait(self.period):
            self._write_pending()

    def _write_pending(self, pause: bool = True) -> None:
        """Write every queued frame (the writer thread, then :meth:`stop` once it has ended)."""
        q = self._pending
        write = self.writer.on_message_received
        n = 0
        try:
            while q and self._open:
                t, rx, m = q.popleft()
                write(can.Message(timestamp=t, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                                  is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, dlc=m.dlc,
                                  data=m.data, is_fd=m.is_fd, is_rx=rx, bitrate_switch=m.bitrate_switch,
                                  error_state_indicator=m.error_state_indicator, check=False))
                n += 1
                if pause and n % self.BATCH == 0:
                    time.sleep(self.PAUSE_S)    # hand the GIL over (see PAUSE_S); not in stop's final drain
        except Exception as exc:        # disk full, file gone: the gateway goes on without its trace
            self.frames += n
            n = 0
            self._drop(1)               # the frame being written
            self._fail(exc)
        finally:
            self.frames += n

    def _fail(self, exc: Exception) -> None:
        self._open = False
        lost = len(self._pending)
        self._pending.clear()
        self._drop(lost)
        self.errors += 1
        self.log.warning("CAN log %s: write failed (%s): trace stopped after %d frames", self.path, exc,
                         self.frames)
        try:
            self.writer.stop()          # close the file; its end may be missing
        except Exception:
            pass


ECHO_WINDOW = 32
"""Frames sent whose echo may be looked for ahead of the oldest one (those before a match were lost)."""


class TracedBus(can.BusABC):
    """``bus`` with every frame sent and received through it logged to ``trace`` (a python-can backend wrapping
    another): the one place the gateway's frames pass — its loop's sends and drains and canopen's SDO/NMT sends.

    Owns both: :meth:`shutdown` stops the trace (the file complete) and shuts ``bus`` down. A send and its entry
    in the trace are one step under a lock a receive's entry also takes, so an answer is never logged before the
    request it answers (canopen's SDO worker sends while the loop receives). ``echoes``: ``bus`` hands our own
    frames back (udp_multicast loops every datagram back to its socket); a received frame equal to one sent and
    not yet seen back is that echo, passed on to the caller but not logged as received."""

    def __init__(self, bus: can.BusABC, trace: CanTrace, *, echoes: bool = False) -> None:
        self.bus = bus
        self.trace = trace
        self.channel_info = f"{bus.channel_info}, traced to {trace.path}"
        self._lock = threading.Lock()
        self._echoes: collections.deque[tuple[int, bytes]] | None = (
            collections.deque(maxlen=8 * ECHO_WINDOW) if echoes else None)
        super().__init__(channel="traced")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            echoes = self._echoes
            if echoes is not None:
                echoes.append((msg.arbitration_id, bytes(msg.data)))   # before the send: its echo may come at once
            try:
                self.bus.send(msg, timeout)
            except BaseException:
                if echoes:
                    echoes.pop()
                raise
            self.trace.sent(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.bus.recv(timeout)
        if msg is not None:
            with self._lock:
                if not (self._echoes and self._is_echo(msg)):
                    self.trace.received(msg)
        return msg, False

    def _is_echo(self, msg: can.Message) -> bool:
        """``msg`` is the echo of a frame sent (consumed with the older ones, whose echoes were lost)."""
        echoes = self._echoes
        assert echoes is not None
        key = (msg.arbitration_id, bytes(msg.data))
        for i in range(min(len(echoes), ECHO_WINDOW)):
            if echoes[i] == key:
                for _ in range(i + 1):
                    echoes.popleft()
                return True
        return False

    def fileno(self) -> int:
        return self.bus.fileno()

    def shutdown(self) -> None:
        """Stop the trace, then shut the wrapped bus down (both idempotent)."""
        self.trace.stop()
        self.bus.shutdown()
        super().shutdown()
