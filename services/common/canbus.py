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
import threading
from dataclasses import dataclass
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
        peer._arrived.set()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        q = self.queue
        if q:
            return q.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        # wait for a frame (a receive with a timeout must not spin): clear, look again, then wait, so a frame sent
        # in between is never missed
        self._arrived.clear()
        if not q:
            self._arrived.wait(timeout)
        return (q.popleft(), False) if q else (None, False)


def drain(bus: can.BusABC, max_frames: int = 10_000) -> tuple[list[can.Message], int]:
    """Every frame waiting on ``bus`` (``bus.recv(0)``, never blocking), oldest first, and how many could not be
    decoded (python-can raises for a broken datagram: counted and skipped, the next one is read)."""
    frames: list[can.Message] = []
    errors = 0
    recv = bus.recv
    while len(frames) < max_frames and errors < max_frames:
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
