"""The drive chain in lock-step: the gateway core and the emulated drives on one in-process CAN bus, stepped SYNC
by SYNC on a simulated clock — no sleeps, no wall clock, no threads for timing.

The bus is a python-can backend either way: ``bus="lockstep"`` (default, :class:`~services.common.canbus.
LockstepBus`: a pair of ends, no copy, no thread) or ``bus="virtual"`` (python-can's own in-process bus, which
deep-copies every frame: 25× slower per frame). The gateway and the drives see the same frames on both
(tests/gateway_can/test_lockstep.py checks it).

Each :meth:`DriveChain.step` (one SYNC period ``dt``):

1. the clock advances to ``k·dt``; the drives send the heartbeats due then (:meth:`DriveBus.tick`);
2. the gateway takes every frame the drives sent since the last step (the TPDOs of the previous SYNC,
   heartbeats, EMCY) and the setpoints, and returns its frames (NMT start, RPDOs, SYNC), which go on the bus;
3. the drives handle them at once (:meth:`DriveBus.pump`): the RPDOs apply at the SYNC, every axis advances one
   period, the TPDOs go back on the bus for the next step.

So the gateway sees the feedback of SYNC k at step k + 1, every time, which is what a real bus gives when the
drives answer within the cycle. The boot-up (SDO by canopen in the gateway's worker thread) happens with the
clock stopped: :meth:`boot` hands frames between the two ends until the worker is done, so the drives' state and
the clock at the first SYNC are the same in every run. A reset that re-boots a drive (after a lost heartbeat)
is served the same way at the next step.
"""

from __future__ import annotations

import dataclasses
import itertools
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

import can

from services.common.canbus import LockstepBus, drain
from services.drives import objects as ob
from services.drives.axes import make_axes
from services.drives.bus import DriveBus
from services.drives.emulator import DriveAxis
from services.gateway_can import safety
from services.gateway_can.gateway import Gateway, GatewayOptions
from services.gateway_can.master import Master, MasterConfig
from services.platform import plant

Setpoints = Mapping[str, tuple[int, float, float | None, float]]
"""Per axis: (count, t, value or None, rate), as :meth:`Gateway.step` takes them (the count changes with every
new sample, as a mailbox's does)."""

_channels = itertools.count()
T = TypeVar("T")


class DriveChain:
    """The gateway core + the drive emulator over one in-process bus, in lock-step (see the module docstring)."""

    def __init__(self, opts: GatewayOptions | None = None, *, axes: Sequence[str] = ob.AXES,
                 limits: tuple[safety.AxisLimits, safety.AxisLimits, safety.TorqueLimits] | None = None,
                 platform: tuple[plant.RailParams, plant.SeatParams, plant.WheelParams] | None = None,
                 master: MasterConfig | None = None, seed: int = 0, drive_axes: Sequence[DriveAxis] | None = None,
                 drive_names: Sequence[str] | None = None, bus: str = "lockstep") -> None:
        self.opts = opts or GatewayOptions()
        self.dt = self.opts.dt
        self.k = 0
        """SYNC periods stepped; the clock is ``k·dt``."""
        channel = f"minisim-drive-chain-{next(_channels)}"
        self.gw_bus: can.BusABC
        self.dr_bus: can.BusABC
        if bus == "virtual":
            self.gw_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
            self.dr_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        elif bus == "lockstep":
            self.gw_bus, self.dr_bus = LockstepBus.pair(channel)
        else:
            raise ValueError(f"bus must be 'virtual' or 'lockstep', got {bus!r}")
        params = platform or plant.load_platform()
        if drive_axes is None:
            drive_axes = make_axes(drive_names or axes, seed=seed)
        self.drives = DriveBus(self.dr_bus, drive_axes, clock=self.clock)
        self.axes = {a.axis: a for a in drive_axes}
        cfg = master or MasterConfig(axes=tuple(axes))
        cfg = dataclasses.replace(cfg, cycle_us=round(1e6 / self.opts.sync_hz))
        self.master = Master(self.gw_bus, cfg, clock=self.clock)
        self.gateway = Gateway(self.master, limits or safety.load_limits(), self.opts, params)
        self.to_gateway: Callable[[can.Message], bool] | None = None
        """A filter of the frames from the drives to the gateway (False: lost on the way), for fault tests."""
        self.dropped = 0
        self.sent: list[can.Message] = []
        """The frames the gateway sent in the last step."""
        self.received: list[can.Message] = []
        """The frames the gateway took in the last step (the drives' answers to the step before)."""
        self.drives.boot()

    def clock(self) -> float:
        """The simulated time [s] of the master and the drives."""
        return self.k * self.dt

    @property
    def t(self) -> float:
        return self.clock()

    def take_frames(self) -> list[can.Message]:
        """Every frame the drives sent that the gateway has not taken yet (through :attr:`to_gateway`)."""
        frames, errors = drain(self.gw_bus)
        self.master.malformed_rx += errors
        f = self.to_gateway
        if f is None:
            return frames
        kept = [m for m in frames if f(m)]
        self.dropped += len(frames) - len(kept)
        return kept

    def boot(self, names: list[str] | None = None) -> None:
        """Boot the drives (SDO configuration), the clock stopped; returns when the gateway's worker is done."""
        self.master.feed(self.take_frames())       # the boot-up messages sent so far
        self.gateway.boot(names)
        self._serve_boot()

    def _serve(self, busy: Callable[[], bool]) -> None:
        """Hand frames between the two ends, the clock stopped, while ``busy()`` (an SDO client waiting)."""
        drives = self.drives
        while busy():
            drives.tick(self.t)                      # a node silent before may answer now
            drives.pump(0.005)                       # wake on the client's next SDO request
            self.master.feed(self.take_frames())

    def _serve_boot(self) -> None:
        self._serve(lambda: self.gateway.booting)

    def call(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` (blocking SDO transfers through the master, e.g. ``master.read_mapping``) in a thread while
        this one serves the bus, the clock stopped; its result, or its exception raised here."""
        out: list[T] = []
        err: list[BaseException] = []

        def work() -> None:
            try:
                out.append(fn())
            except BaseException as exc:  # re-raised in the caller
                err.append(exc)

        th = threading.Thread(target=work, name="drive-chain-call", daemon=True)
        th.start()
        self._serve(th.is_alive)
        th.join()
        if err:
            raise err[0]
        return out[0]

    def step(self, setpoints: Setpoints | None = None, stamps: Mapping[str, int] | None = None) -> list[can.Message]:
        """One SYNC period (see the module docstring); returns the frames the gateway sent. ``stamps[axis]``: the
        newest setpoint's ``input_stamp_ns`` (``Gateway.effects`` then says which targets first carry them)."""
        if self.gateway.booting:
            self._serve_boot()
        self.k += 1
        now = self.t
        self.drives.tick(now)
        self.received = self.take_frames()
        out = self.gateway.step(now, setpoints or {}, self.received, 1, stamps)
        for f in out:
            self.gw_bus.send(f)
        self.drives.pump()
        self.sent = out
        return out

    def run(self, n: int, setpoints: Callable[[float], Setpoints] | None = None) -> None:
        """``n`` steps; ``setpoints(t)`` gives each step's setpoints."""
        for _ in range(n):
            self.step(setpoints(self.t + self.dt) if setpoints is not None else None)

    def until(self, pred: Callable[[], bool], max_steps: int,
              setpoints: Callable[[float], Setpoints] | None = None) -> int:
        """Step until ``pred()`` (checked after each step); returns the steps taken; AssertionError after
        ``max_steps``."""
        for n in range(1, max_steps + 1):
            self.step(setpoints(self.t + self.dt) if setpoints is not None else None)
            if pred():
                return n
        raise AssertionError(f"not reached within {max_steps} steps (mode {self.gateway.mode}, "
                             f"fault {self.gateway.fault!r})")

    def rpdo(self, axis: str) -> tuple[int, int] | None:
        """(controlword, raw target) of ``axis`` in the last step's frames, None if it sent none."""
        link = self.master.links[axis]
        cob = ob.PDO_BASES[ob.RPDO1_COMM] + link.node_id
        for f in self.sent:
            if f.arbitration_id == cob:
                cw, raw = link.rpdo.unpack(bytes(f.data))
                return int(cw), int(raw)
        return None

    def close(self) -> None:
        self.master.close()
        self.gw_bus.shutdown()
        self.dr_bus.shutdown()

    def __enter__(self) -> DriveChain:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
