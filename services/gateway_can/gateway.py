"""The gateway's core: cueing setpoints → safety envelope → CANopen drives; feedback → Kalman → drives/state.

No Zenoh, no wall clock, no bus of its own: :meth:`Gateway.step` takes the time, the newest setpoints and the
frames received since the last cycle, and returns the frames to send; :meth:`Gateway.drives_state` is the state
to publish. The node (node.py) calls it from a :class:`~services.common.loop.RateLoop` at ``--sync-hz``; the
lock-step drive chain (services/cosim/drive_chain.py) calls it with a fake clock, SYNC by SYNC. The boot-up's SDO
transfers run in a worker thread through canopen (see master.py), answered through the frames fed to ``step``.

Each cycle:

1. the received frames to canopen and the TPDO decoders; heartbeat consumer check; faults of the drives
   (heartbeat lost, EMCY, refused enable, SDO failure at boot);
2. the newest feedback of every axis (TPDOs of the previous SYNC) → :class:`~services.gateway_can.kalman.AxisKalman`
   (encoder, tachometer, torque; ``None`` for an axis whose TPDO has not arrived: predict only);
3. the newest ``cueing/platform_setpoint`` (rail position), ``seat/setpoint`` (angle), ``haptics/torque`` (wheel):
   a new sample is passed as is; between samples the last one is extrapolated with its own rate for at most
   ``extrapolate`` s (a 500 Hz or jittery stream still gives one setpoint per cycle, which the envelope expects);
   after that ``None``. The envelope's watchdog is shortened by the same horizon, so it trips when the last
   *received* setpoint is older than ``watchdog_s`` (50 ms, config/gateway.toml), as DESIGN.md says;
4. gateway mode → per-axis envelope command (safety.step, safety.torque_step) and CiA 402 goal
   (master.DriveControl); the targets and controlwords as RPDOs, then the SYNC: the frames returned.

The node publishes ``drives/state`` every ``state_every``-th cycle, and with ``--cabin-input`` ``driver/input``
every 10 ms.

``drives/state`` time stamps: ``sync_count`` is the number of the SYNC whose feedback the state reports (the rail's
newest TPDO: the drives' own time, one period per SYNC); ``t`` is the simulation time of the rail setpoint the
drives were executing at that SYNC (the jitter buffer's playback clock; the gateway's own clock before any
setpoint), so the platform's motion can be compared with the vehicle's at the same ``t``; ``stamp_ns`` is the
wall clock when that SYNC was sent.

Gateway modes (``DrivesState.mode``):

* ``idle`` — booting the drives (SDO configuration in a worker thread; the SYNC runs meanwhile).
* ``homing`` — the enable sequence on every drive (only once every CSP axis is at rest), then every CSP axis to
  neutral through the envelope (``neutral_velocity``, ``neutral_acceleration``: below the vestibular thresholds);
  → ``running`` once every CSP axis is within ``home_tolerance`` of neutral and at rest.
* ``running`` — each CSP axis waits at neutral until its first fresh setpoint, then tracks; the wheel gets the
  haptics torque. A watchdog trip on any CSP axis → ``neutral``.
* ``neutral`` (watchdog or command) — every CSP axis returns to neutral, then ``hold`` (stays there). Resumed by
  the ``resume`` command (the axes wait for fresh setpoints again).
* ``hold`` (command, or the end of ``neutral``) — stop where they are and stay.
* ``quick_stop`` — ``safety/estop`` active: CiA 402 quick stop (controlword 0x02) on every drive, latched
  (``estop`` True) until the e-stop is released **and** a ``reset`` command arrives.
* ``fault`` on a *bus fault* — a frame could not be sent (:meth:`Gateway.transmit`: ``can.CanError`` / OSError,
  e.g. the interface went down or bus-off), or more than ``error_frames_max`` error frames within
  ``error_window``: no axis can be steered through the envelope over such a bus, so every drive gets the CiA 402
  quick stop (controlword 0x02, option code 0x605A = 2 written at boot: it ramps down on its own deceleration
  and ends in Switch on disabled, whether or not more of our frames get through), and every node is re-booted by
  ``reset`` (its NMT state is unknown after the loss); a reset while the bus is still away fails its boot and
  stays in fault, the quick stops still sent (the bus fault ends with a boot that reached every node).
* ``fault`` — a drive's heartbeat lost, an EMCY, a refused enable, a failed boot: the healthy CSP axes, and
  those whose only fault is a lost heartbeat (alive but silent, e.g. a stalled process), go to
  neutral through the envelope, then are disabled (shutdown 0x06: RPDOs keep carrying the controlword and the
  actual position as target, which a disabled drive ignores); the wheel's torque ramps to 0, then it is disabled.
  ``reset`` re-boots the axes that lost communication, fault-resets the others (controlword bit 7 edge) and
  starts ``homing`` again.

A drive that never boots does not stop the gateway: it stays up in ``fault`` with the reason (so ``minisim up``
and ``minisim status`` show it) and tries again on ``reset``.

The SYNC runs at 500 Hz by default (services.common.rates: what a real 1 Mbit/s bus carries with three axes).
``drives/state`` is published every ``--state-rate`` (default 250 Hz, every 2nd SYNC): building and putting one
costs ~30 µs in the gateway (and as much again in every subscriber); 250 Hz is ample for evaluating the perceived
cues. ``--state-rate 500`` gives every SYNC. The haptic wheel loop closes in the gateway's loop (``--haptics``,
services.haptics.wheel_loop), so it needs no wheel feedback over Zenoh.

Commands (``gateway_can/command``) are carried out once per ``seq`` (the seqs carried out recently are kept);
``drives/state.command_seq`` acknowledges them. ``safety/estop`` and commands arrive on Zenoh threads and are
queued; the loop takes them at the start of a cycle.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from services.common import rates
from services.common.messages import AxisState, DrivesState, EStop, GatewayCommand
from services.drives import objects as ob
from services.drives.cia402 import State, state_of_statusword
from services.gateway_can import kalman, safety
from services.gateway_can.master import AxisLink, Master, MasterError, state_name
from services.platform import plant

CSP_AXES = ("rail", "seat")
MODES = ("idle", "homing", "running", "neutral", "hold", "quick_stop", "fault")


@dataclass(frozen=True, slots=True)
class GatewayOptions:
    sync_hz: float = rates.SYNC_HZ
    state_every: int = round(rates.SYNC_HZ / rates.DRIVES_STATE_HZ)
    """Publish drives/state every N cycles (2 at 500 Hz = 250 Hz)."""
    boot_timeout: float = 5.0
    extrapolate: float = 0.010
    """[s] a setpoint stream whose newest sample arrived longer ago than this is stale (< the watchdog)."""
    setpoint_delay: float = 0.003
    """[s] jitter buffer: setpoints are played out this far behind the newest sample's time. Below the 4 ms spacing
    of the 250 Hz setpoint streams, so the newest sample is always in play (measured driver → CAN on the rail,
    p50/p99: 4.3/6.4 ms at 5 ms, 3.6/4.5 ms at 3 ms, the tracking unchanged at 0.064 mm RMS)."""
    home_tolerance: Mapping[str, float] = field(default_factory=lambda: {"rail": 0.002, "seat": math.radians(0.2)})
    """|position − neutral| below which a CSP axis is at neutral [m, rad]."""
    rest_velocity: Mapping[str, float] = field(default_factory=lambda: {"rail": 0.005, "seat": math.radians(0.5)})
    """|velocity| below which a CSP axis is at rest [m/s, rad/s]."""
    cabin_every: int = round(rates.SYNC_HZ / rates.DRIVER_HZ)
    """driver/input every N cycles with the cabin input (4 at 500 Hz: the driver rate, 125 Hz)."""
    error_frames_max: int = 10
    """CAN error frames within ``error_window`` beyond which the bus is judged failing: a fault (the bus fault of
    the module docstring). Isolated error frames (a disturbance the controllers' retransmission absorbs) are counted
    (``can_error_frames``) and ignored. 10 in 100 ms: an error frame with its retransmission costs ~0.3 ms of a
    1 Mbit/s bus, so that many is several percent of it, far beyond the odd one of a healthy bus."""
    error_window: float = 0.1
    """[s] the window of ``error_frames_max``."""
    catch_up: int = 0
    """After a stall, send up to this many overdue SYNCs at once instead of skipping them (services.common.loop).
    For the emulated drives (one plant period per SYNC) it keeps every cycle: the CLI uses 50 on the emulated
    buses (a burst of 200 frames still fits a socket's default receive buffer). Never on real drives (0 on
    socketcan): a CSP drive interpolates its targets over the SYNC period it measures, so a burst would run the
    skipped cycles' motion at burst speed. Skipped cycles are counted in
    ``missed_syncs``, late ones in status (``late_syncs``)."""

    source_release: float = 1.0
    """[s] a setpoint source silent this long is let go, and the next instance of its service is locked on to (a
    restarted cueing); meanwhile the watchdog has long taken the axis to neutral, and only ``resume`` moves it."""
    operators: tuple[str, ...] = ("operator",)
    """Identities (``sender``) from which an e-stop release, ``reset`` and ``resume`` are taken: what moves the
    platform again. Anyone may press the e-stop or ask for ``neutral`` or ``hold``. With ``--secure`` Zenoh's
    access control lets only the operator's and the gateway's certificates put on those keys at all."""
    future_tolerance: float = 0.05
    """[s] a setpoint stamped further ahead of the gateway's wall clock is dropped (machines of a lab keep their clocks
    within a millisecond with NTP/PTP; a sample from the future would win every "newest" comparison)."""

    @property
    def dt(self) -> float:
        return 1.0 / self.sync_hz

    @property
    def horizon(self) -> float:
        """[s] how old a stream's newest sample may be and still count as fresh: ``extrapolate``, but at least 1.5
        SYNC periods — arrivals are seen at cycle boundaries, so a stream with a sample every cycle is one period
        old at the next one (at 100 Hz the period equals the 10 ms default, and every stream looked stale)."""
        return max(self.extrapolate, 1.5 * self.dt)


TORQUE_MODEL_SIGMA: dict[str, float] = {"rail": 0.3, "seat": 0.3, "wheel": 0.5}
"""[N·m] 1σ of the motor torque read as an acceleration J·a by the Kalman filter. Not the sensor's noise
(0.02–0.05 N·m): friction, gravity (the seat holds 0.12–0.23 N·m over ±10°) and loads the filter does not see
(the driver's hand on the wheel) bias that reading by tenths of a N·m. At the sensor's σ the filter trusted it
so much that 13–20 % of the encoder samples failed the innovation gate in live runs; at these values 0–0.4 %
do, with the same tracking (1.1 mm RMS on the ±0.2 m sine)."""


ARM_STEADY_S = 0.25
"""[s] a CSP axis leaves neutral for its setpoint stream once that stream has arrived without a stale gap this
long."""

MAX_COMMANDS_QUEUED = 8
"""Operator commands waiting for the next cycle at most; more are dropped and counted (e-stops never are)."""

BOOT_ATTEMPTS = 3
"""Configuring a drive is retried after an SDO failure (a slow answer on a loaded machine), up to this many times."""


@dataclass
class SetpointInput:
    """Jitter buffer of one axis's setpoint stream, played out once per cycle ``delay`` s behind the newest sample.

    Setpoints arrive over Zenoh with the transport's and the publisher's jitter (two in one cycle, none in the
    next); fed as they come, the envelope would see their second and third differences as huge jerks and clamp
    every cycle. So each sample is kept with its own simulation time ``t``, and a playback clock ``tau`` advances
    by exactly one period per deadline, ``delay`` behind the newest sample time (a slow correction, at most 5 % of
    the rate, keeps it there; a jump of more than ``resync`` re-seeds it). The value at ``tau`` is the cubic Hermite
    interpolation between the two samples around it (with the stream's own rates when it sends them, else finite
    differences), so 1 kHz, 500 Hz or slower streams all give a smooth, once-per-cycle setpoint. Past the newest
    sample it is extrapolated with its rate. ``None`` once the newest sample *arrived* more than ``horizon`` s
    ago: from then on the envelope's watchdog runs (shortened by ``horizon``, so it trips ``watchdog_s`` after
    the last arrival).
    """

    delay: float
    horizon: float
    dt: float
    resync: float = 0.1
    hold: bool = False
    """Play the newest sample as it is (no delay, no interpolation): the wheel's torque, where latency matters
    more than smoothness (torque_step slew-limits it)."""
    count: int = -1
    tau: float | None = None
    err: float = 0.0
    """Low-passed (newest sample time − delay) − tau: what the slow correction removes."""
    arrived: float | None = None
    samples: int = 0
    resyncs: int = 0
    has_rate: bool = False
    buf: collections.deque[tuple[float, float, float]] = field(default_factory=lambda: collections.deque(maxlen=64))
    stamps: collections.deque[int] = field(default_factory=lambda: collections.deque(maxlen=64))
    segment_start: float | None = None
    """Arrival time of the first sample of the current segment (since the last stale gap or restart)."""
    """``input_stamp_ns`` of each sample in ``buf`` (same length)."""

    def push(self, count: int, t: float, value: float | None, rate: float, now: float, stamp: int = 0) -> None:
        """Take the mailbox's newest message (``count`` changes with every new one); ``stamp``: its
        ``input_stamp_ns``."""
        if value is None or count == self.count:
            return
        self.count = count
        buf = self.buf
        if buf and t <= buf[-1][0]:
            if t > buf[-1][0] - self.resync:
                return                    # a repeated or reordered sample
            buf.clear()                   # the publisher's clock went back (restarted): start again
            self.stamps.clear()
        if self.arrived is not None and now - self.arrived > self.horizon:
            buf.clear()                   # after a stale gap: a new segment, no interpolation across the gap
            self.stamps.clear()
        if not buf:
            self.segment_start = now
        if rate != 0.0:
            self.has_rate = True
        buf.append((t, value, rate))
        self.stamps.append(stamp)
        self.arrived = now
        self.samples += 1

    def play(self, now: float, cycles: int = 1) -> float | None:
        """Advance the playback clock by ``cycles`` periods (more than 1 after skipped deadlines); the setpoint for
        this cycle (None: stale or none yet)."""
        buf = self.buf
        if not buf:
            return None
        if self.hold:
            return buf[-1][1] if self.fresh(now) else None
        target = buf[-1][0] - self.delay
        stale = self.arrived is None or now - self.arrived > self.horizon
        if stale and self.tau is not None:
            self.tau += cycles * self.dt      # the clock runs on; nothing to lock to
            return None
        if self.tau is None or abs(target - self.tau) > self.resync:
            self.tau, self.err = target, 0.0
            self.resyncs += 1
        else:
            # the error is a sawtooth (it jumps at every arrival): low-pass it over ~0.5 s, then correct by at most
            # 5 % of the rate, so the played setpoint's third difference (what the envelope's jerk limit sees)
            # changes by nanometres per cycle, not by the arrival jitter
            self.err += 0.002 * ((target - self.tau) - self.err)
            corr = min(max(0.01 * self.err, -0.05 * self.dt), 0.05 * self.dt)
            self.tau += cycles * self.dt + corr
        return None if stale else self.value_at(self.tau)

    def value_at(self, tau: float) -> float:
        buf = self.buf
        t1, x1, v1 = buf[-1]
        if tau >= t1 or len(buf) == 1:
            return x1 + (v1 if self.has_rate else self._slope(len(buf) - 1)) * max(tau - t1, 0.0)
        i = len(buf) - 2
        while i > 0 and buf[i][0] > tau:
            i -= 1
        t0, x0, v0 = buf[i]
        t1, x1, v1 = buf[i + 1]
        if tau <= t0:
            return x0
        if not self.has_rate:
            v0, v1 = self._slope(i), self._slope(i + 1)
        h = t1 - t0
        u = (tau - t0) / h
        u2, u3 = u * u, u * u * u
        return ((2 * u3 - 3 * u2 + 1) * x0 + (u3 - 2 * u2 + u) * h * v0 + (3 * u2 - 2 * u3) * x1
                + (u3 - u2) * h * v1)

    def steady_s(self, now: float) -> float:
        """How long the stream has arrived without a stale gap (0 when it is stale or has no sample)."""
        if self.segment_start is None or not self.fresh(now):
            return 0.0
        return now - self.segment_start

    def effect_stamp(self) -> int:
        """``input_stamp_ns`` of the newest sample the value played at ``tau`` depends on: the right end of the
        interpolated segment (the newest sample when extrapolating or holding); 0 when none."""
        buf = self.buf
        if not buf:
            return 0
        tau = self.tau
        if self.hold or tau is None or tau >= buf[-1][0]:
            return self.stamps[-1]
        i = len(buf) - 1
        while i > 0 and buf[i - 1][0] > tau:
            i -= 1
        return self.stamps[i]

    def _slope(self, i: int) -> float:
        buf = self.buf
        lo, hi = buf[max(i - 1, 0)], buf[min(i + 1, len(buf) - 1)]
        return (hi[1] - lo[1]) / (hi[0] - lo[0]) if hi[0] > lo[0] else 0.0

    def fresh(self, now: float) -> bool:
        return self.arrived is not None and now - self.arrived <= self.horizon


@dataclass
class Axis:
    """Per-axis runtime state of the gateway."""

    name: str
    link: AxisLink
    kp: kalman.KalmanParams
    lim: safety.AxisLimits | None = None
    tlim: safety.TorqueLimits | None = None
    inp: SetpointInput = field(default_factory=lambda: SetpointInput(0.005, 0.010, 0.001))
    env: safety.EnvelopeState = field(default_factory=safety.initial_state)
    tq: safety.TorqueState = field(default_factory=safety.TorqueState)
    kf: kalman.AxisKalman | None = None
    est: Any = None
    fb_cycle: int = -1
    was_enabled: bool = False
    armed: bool = False
    target: float = 0.0
    effect_stamp: int = 0
    """Newest driver-input stamp a target of this axis has carried."""

    @property
    def fault(self) -> str:
        return self.link.fault or self.link.control.fault


class Gateway:
    """The gateway's logic without Zenoh: give it setpoints, commands and e-stops, call :meth:`step` per cycle."""

    def __init__(self, master: Master, limits: tuple[safety.AxisLimits, safety.AxisLimits, safety.TorqueLimits],
                 opts: GatewayOptions | None = None,
                 platform: tuple[plant.RailParams, plant.SeatParams, plant.WheelParams] | None = None) -> None:
        self.opts = o = opts or GatewayOptions()
        if not 0 <= o.horizon < min(limits[0].watchdog_s, limits[1].watchdog_s):
            raise ValueError("the setpoint extrapolation (and 1.5 SYNC periods) must be shorter than the watchdog")
        self.master = master
        params: tuple[plant.RailParams, plant.SeatParams, plant.WheelParams] = platform or (
            plant.RailParams(), plant.SeatParams(), plant.WheelParams())
        # the envelope's watchdog counts from the last setpoint it was given; extrapolated ones come for at most
        # `horizon` s after the last received one, so the envelope's own timeout is shortened by that much
        rail_lim = dataclasses.replace(limits[0], watchdog_s=limits[0].watchdog_s - o.horizon)
        seat_lim = dataclasses.replace(limits[1], watchdog_s=limits[1].watchdog_s - o.horizon)
        self.neutral = {"rail": limits[0].neutral, "seat": limits[1].neutral}
        self.axes: dict[str, Axis] = {}
        by_axis: dict[str, plant.PlantParams] = dict(zip(ob.AXES, params, strict=True))
        for name, p in by_axis.items():
            if name not in master.links:
                continue
            link = master.links[name]
            kp = kalman.KalmanParams(dt=o.dt, position_resolution=link.scale.per_increment,
                                     torque_sigma=TORQUE_MODEL_SIGMA[name], accel_per_torque=plant.torque_to_accel(p))
            ax = Axis(name, link, kp, inp=SetpointInput(o.setpoint_delay, o.horizon, o.dt))
            if name == "rail":
                ax.lim = rail_lim
            elif name == "seat":
                ax.lim = seat_lim
            else:
                ax.tlim = limits[2]
                ax.inp.hold = True
            self.axes[name] = ax
        self.mode = "idle"
        self.fault = ""
        self.mode_periods: dict[str, int] = {}
        """SYNC periods spent in each mode (skipped deadlines included): the run's verdict."""
        self.effects: list[tuple[str, int]] = []
        """This cycle's (axis, input_stamp_ns) of driver inputs whose effect a target carries for the first time."""
        self.faults_seen: list[str] = []
        """Every fault entered, in order (repeats of the same one once)."""
        self.watchdog_trips = 0
        self.running_after: int | None = None
        """SYNC periods from the first cycle to the first ``running``."""
        self.estop = False
        self.estop_active = False
        self.estop_reason = ""
        self.command_seq = 0
        self.command_refused = ""
        """Why the command ``command_seq`` was not carried out; empty when it was (drives/state carries it)."""
        self.estop_seq = 0
        self.estop_refused = ""
        self.refused_senders = 0
        self._last_said: tuple[str, str, str] = ("", "", "")
        self._repeats = 0
        """E-stop releases and commands refused because their sender is not an operator."""
        self.last_command = ""
        self.note = ""
        self._done: collections.deque[int] = collections.deque(maxlen=256)
        self._queue: collections.deque[EStop | GatewayCommand] = collections.deque()
        self._commands_queued = 0
        self._cmd_lock = threading.Lock()
        self.commands_dropped = 0
        self._booting: threading.Thread | None = None
        self.bus_fault = ""
        """Why the bus is judged failing (module docstring: bus fault); empty when it is not."""
        self.send_errors = 0
        """Frames :meth:`transmit` could not send."""
        self._error_frames_seen = 0
        self._boot_errors: dict[str, str] = {}
        self.cycles = 0
        self.taus = np.zeros(256)
        """Simulation time (see _clock) of the last 256 SYNCs, by SYNC number modulo 256."""
        self.log: Callable[[str], None] = lambda _msg: None
        """Where the gateway says what it does (the node: its logger's INFO)."""
        self.warn: Callable[[str], None] | None = None
        """Safety events (watchdog, e-stop, refused commands, a boot retried); None: ``log``."""
        self.error: Callable[[str], None] | None = None
        """Faults; None: ``warn``."""

    def _warn(self, msg: str) -> None:
        (self.warn or self.log)(msg)

    def _error(self, msg: str) -> None:
        (self.error or self.warn or self.log)(msg)

    # --- inputs (any thread) ---

    def put(self, msg: EStop | GatewayCommand) -> None:
        """Queue an e-stop or a command (taken at the start of the next cycle). E-stops always; commands at most
        :data:`MAX_COMMANDS_QUEUED` waiting (a flood of 20 000 ``hold`` in 0.2 s was once carried out one by one
        while the SYNC loop missed 548 deadlines): the excess is dropped and counted (``commands_dropped``), and
        senders repeat a command until its ``seq`` is acknowledged anyway."""
        if isinstance(msg, GatewayCommand):
            with self._cmd_lock:
                if self._commands_queued >= MAX_COMMANDS_QUEUED:
                    self.commands_dropped += 1
                    return
                self._commands_queued += 1
        self._queue.append(msg)

    # --- boot ---

    @property
    def booting(self) -> bool:
        """The boot-up worker is still configuring drives."""
        t = self._booting
        return t is not None and t.is_alive()

    def boot(self, names: list[str] | None = None) -> None:
        """Configure ``names`` (default all) in a worker thread. The SYNC waits for the first boot (no drive
        configured yet: each gets 0x1019 before its first SYNC); a re-boot's SYNC goes on for the others."""
        todo = list(self.axes) if names is None else names
        self._boot_errors = {}
        self.mode = "idle"
        m = self.master
        m.sync_hold = not any(link.configured for link in m.links.values())

        def work() -> None:
            try:
                configure()
            finally:
                m.sync_hold = False

        def configure() -> None:
            for n in todo:
                for attempt in range(BOOT_ATTEMPTS):  # nothing is enabled yet: a failed boot step may be retried
                    try:
                        m.configure(n, self.opts.boot_timeout)
                        break
                    except MasterError as exc:
                        if attempt + 1 < BOOT_ATTEMPTS and "SDO failure" in str(exc):
                            self._warn(f"boot of {n} failed ({exc}); trying again")
                            continue
                        self._boot_errors[n] = str(exc)
                        m.links[n].fault = str(exc)     # needs_boot stays True: a reset tries again
                        break

        t = threading.Thread(target=work, name="gateway-boot", daemon=True)
        self._booting = t
        t.start()

    # --- the cycle ---

    def step(self, now: float, setpoints: Mapping[str, tuple[int, float, float | None, float]],
             frames: Iterable[can.Message] = (), cycles: int = 1,
             stamps: Mapping[str, int] | None = None) -> list[can.Message]:
        """One cycle at time ``now`` [s] (the master's clock); ``setpoints[axis] = (mailbox count, t, value or None,
        rate)``; ``frames`` received since the last cycle; ``cycles`` periods since the previous step (more than 1
        after skipped deadlines); ``stamps[axis]``: the newest setpoint's ``input_stamp_ns``. Returns the frames to
        send, in order (the last is the SYNC number ``master.sync_count``). ``effects`` then lists the axes whose
        target carries a driver input for the first time, with that input's stamp (the driver → CAN latency)."""
        self.cycles += 1
        self._take_inputs()
        m = self.master
        m.feed(frames)
        if m.error_frames != self._error_frames_seen:
            if not self._error_frames_seen:
                self._warn("CAN error frame received (counted; a burst faults the gateway)")
            self._error_frames_seen = m.error_frames
            n = m.error_burst(self.opts.error_window)
            if n > self.opts.error_frames_max and not self.bus_fault:
                self._bus_failed(f"CAN bus: {n} error frames within {self.opts.error_window * 1e3:g} ms "
                                 f"(> {self.opts.error_frames_max})")
        m.check_heartbeats(now)
        if self._booting is not None and not self._booting.is_alive():
            self._booting = None
            if self._boot_errors:
                self._enter_fault("; ".join(self._boot_errors.values()))
            elif self.mode == "idle":
                self.bus_fault = ""            # the boot talked to every node: the bus is back
                self._enter_homing()
        faults = [f"{a.name}: {a.fault}" for a in self.axes.values() if a.fault]
        if faults and self.mode not in ("fault", "quick_stop", "idle"):
            self._enter_fault("; ".join(faults))
        dt = self.opts.dt
        for a in self.axes.values():
            self._feedback(a)
        if self.mode == "homing":
            self._homing_check()
        commands: dict[str, tuple[int, float]] = {}
        self.effects.clear()
        for a in self.axes.values():
            count, t, value, rate = setpoints.get(a.name, (-1, 0.0, None, 0.0))
            a.inp.push(count, t, value, rate, now, stamps.get(a.name, 0) if stamps is not None else 0)
            sp = a.inp.play(now, cycles)
            commands[a.name] = self._axis(a, sp, dt, now)
            if sp is not None and self.mode == "running":
                e = a.inp.effect_stamp()
                if e > a.effect_stamp:
                    a.effect_stamp = e
                    self.effects.append((a.name, e))
        self.taus[m.sync_count + 1 & 255] = self._clock()
        # an envelope that left track (watchdog, non-finite setpoint) is the gateway's mode too: an axis already at
        # neutral goes straight to hold, which once left drives/state saying running
        if self.mode == "running" and any(a.env.mode in ("neutral", "hold") for a in self._csp() if not a.armed):
            self.mode = "neutral"
            self.watchdog_trips += 1
            self.note = "watchdog: setpoint stale or non-finite"
            self._warn("watchdog tripped: return to neutral, then hold")
        if self.mode == "neutral" and all(a.env.mode == "hold" for a in self._csp()):
            self.mode = "hold"
        if self.mode == "fault" and not self.bus_fault:
            self._fault_progress()
        mp = self.mode_periods
        mp[self.mode] = mp.get(self.mode, 0) + cycles
        if self.running_after is None and self.mode == "running":
            self.running_after = sum(mp.values())
        return m.cycle(commands)

    def transmit(self, send: Callable[[can.Message], None], frames: Iterable[can.Message]) -> int:
        """Send ``frames`` (those :meth:`step` returned) with ``send`` (the bus's); a frame that cannot be sent
        (``can.CanError``, OSError) is a bus fault (module docstring), never an exception out of the loop. The
        other frames are still tried. Returns how many failed."""
        failed = 0
        first: BaseException | None = None
        for f in frames:
            try:
                send(f)
            except (can.CanError, OSError) as exc:
                failed += 1
                first = first or exc
        if failed:
            self.send_errors += failed
            if not self.bus_fault:
                self._bus_failed(f"CAN bus: send failed ({type(first).__name__}: {first})")
        return failed

    def _bus_failed(self, text: str) -> None:
        self.bus_fault = text
        for a in self.axes.values():
            a.link.needs_boot = True           # its NMT state is unknown after the loss: re-booted by reset
        self._enter_fault(text)

    def _csp(self) -> list[Axis]:
        return [a for a in self.axes.values() if a.lim is not None]

    def _feedback(self, a: Axis) -> None:
        """One Kalman step per TPDO sample received (each is one cycle period of drive time, even when late)."""
        samples = a.link.take_samples()
        if not samples:
            return
        if a.kf is None:
            a.kf = kalman.AxisKalman(a.kp, samples[0][0])
        for pos, vel, torque in samples[-50:]:
            a.est = a.kf.step(pos, vel, torque)
        a.fb_cycle = a.link.feedback_sync

    def _clock(self) -> float:
        """Simulation time of this cycle: the rail setpoint's playback clock, else the gateway's own."""
        rail = self.axes.get("rail")
        if rail is not None and rail.inp.tau is not None:
            return rail.inp.tau
        return self.cycles * self.opts.dt

    def _axis(self, a: Axis, sp: float | None, dt: float, now: float) -> tuple[int, float]:
        """Controlword and target of one axis this cycle."""
        ctl = a.link.control
        fb = a.link.feedback()
        mode = self.mode
        healthy = not a.fault or self._silent(a)
        stop = mode == "quick_stop" or (mode == "fault" and bool(self.bus_fault))
        if stop:
            ctl.set_goal("quick_stop")
        elif mode in ("homing", "running", "neutral", "hold"):
            ctl.set_goal("enabled")
        elif mode == "fault":
            # healthy axes stay enabled until at neutral (CSP) / torque 0 (wheel): see _fault_progress
            if not healthy:
                ctl.set_goal("disabled")
        else:
            ctl.set_goal("disabled")
        # the neutral check: never enable an axis that is moving. Judged on the newest statusword: on the one before
        # (ctl.enabled), a drive that had just become enabled was switched off again when its velocity noise
        # crossed the rest threshold, and then re-enabled in running without the check
        newest = state_of_statusword(fb.statusword) if fb is not None else None
        if mode == "homing" and newest is not State.OPERATION_ENABLED and ctl.goal == "enabled" \
                and not self._at_rest(a):
            ctl.set_goal("disabled")
        cw = ctl.step(fb.statusword if fb is not None else None, now)
        enabled = ctl.enabled
        actual = fb.position if fb is not None else 0.0
        if a.tlim is not None:                # the wheel: torque, ramped to 0 unless running
            demand = sp if mode == "running" and enabled else None
            if not enabled:
                a.tq = safety.TorqueState()
                a.target = 0.0
            else:
                a.tq, a.target = safety.torque_step(a.tq, demand, dt, a.tlim)
            a.was_enabled = enabled
            return cw, a.target
        assert a.lim is not None
        if not enabled:
            a.env = safety.initial_state(actual, 0.0, mode="hold")
            a.was_enabled = False
            a.target = actual
            return cw, actual
        command: str | None = None
        if not a.was_enabled:                 # just enabled: start from where it is
            a.env = safety.initial_state(actual, 0.0, mode="neutral" if mode in ("homing", "neutral", "fault")
                                         else "hold")
            a.was_enabled = True
        if stop:
            command = "quick_stop" if a.env.mode != "quick_stop" else None
        elif mode in ("homing", "neutral", "fault"):
            command = "neutral" if a.env.mode not in ("neutral", "hold") else None
        elif mode == "hold":
            command = "hold" if a.env.mode != "hold" else None
        elif mode == "running" and a.armed and sp is not None and a.inp.steady_s(now) >= ARM_STEADY_S:
            # arm on a stream that has been steady for ARM_STEADY_S, not on its first sample: a publisher that has
            # just started is jittery (its first 50 ms once tripped the watchdog right after arming)
            command = "track"
            a.armed = False
        a.env, a.target = safety.step(a.env, sp, dt, a.lim, command)
        return cw, a.target

    def _at_rest(self, a: Axis) -> bool:
        fb = a.link.feedback()
        if fb is None:
            return False
        if a.lim is None:
            return True
        return abs(fb.velocity) < self.opts.rest_velocity.get(a.name, math.inf)

    def _homing_check(self) -> None:
        for a in self.axes.values():
            if not a.link.configured or not a.link.control.enabled:
                return
            if a.lim is None:
                continue
            est = a.est
            if a.env.mode != "hold" or est is None:
                return
            tol = self.opts.home_tolerance.get(a.name, math.inf)
            if abs(est.position - self.neutral[a.name]) > tol or \
                    abs(est.velocity) > self.opts.rest_velocity.get(a.name, math.inf):
                return
        self.mode = "running"
        self.note = ""
        for a in self._csp():
            a.armed = True
        self.log("homing done: every axis at neutral; running")

    def _silent(self, a: Axis) -> bool:
        """The axis's only fault is a lost heartbeat: it may be alive but silent (a stalled process, lost
        frames), so it is led to neutral like a healthy one; a dead drive hears nothing of it."""
        return a.link.fault.startswith("heartbeat lost") and not a.link.control.fault

    def _fault_progress(self) -> None:
        """Fault mode: disable each healthy (or only silent) axis once it is at neutral (CSP) or its torque is 0
        (wheel)."""
        for a in self.axes.values():
            if a.fault and not self._silent(a):
                continue
            ctl = a.link.control
            if ctl.goal == "disabled":
                continue
            at_rest = (a.lim is not None and a.env.mode == "hold") or (a.tlim is not None and a.tq.torque == 0.0)
            if not ctl.enabled or at_rest:
                ctl.set_goal("disabled")

    # --- modes ---

    def _enter_fault(self, text: str) -> None:
        if self.mode != "fault":
            self._error(f"fault: {text}")
        self.mode = "fault"
        self.fault = text
        if not self.faults_seen or self.faults_seen[-1] != text:
            self.faults_seen.append(text)
            del self.faults_seen[:-20]
        for a in self.axes.values():
            if not a.fault:
                a.link.control.set_goal("enabled")   # stays as it is until at neutral (see _fault_progress)

    def _enter_homing(self) -> None:
        self.mode = "homing"
        self.fault = ""
        for a in self.axes.values():
            a.was_enabled = False
            a.armed = False
            a.link.control.set_goal("enabled")

    def _take_inputs(self) -> None:
        q = self._queue
        while q:
            msg = q.popleft()
            if isinstance(msg, EStop):
                self._on_estop(msg)
            else:
                with self._cmd_lock:
                    self._commands_queued -= 1
                self._on_command(msg)

    def _not_operator(self, sender: str, what: str) -> str:
        """The refusal of ``what`` from ``sender``, or "" when ``sender`` is an operator. Logged the first time
        and every 100th (a peer repeating it would otherwise fill the log; ``refused_senders`` counts them all)."""
        if sender in self.opts.operators:
            return ""
        why = f"{what} refused: {sender or 'an anonymous sender'} is not an operator ({', '.join(self.opts.operators)})"
        if self.refused_senders % 100 == 0:
            self._warn(f"{why} ({self.refused_senders + 1} refused so far)")
        self.refused_senders += 1
        return why

    def _on_estop(self, e: EStop) -> None:
        if e.seq:
            self.estop_seq = e.seq
        self.estop_refused = ""
        if not e.active and self.estop_active:
            self.estop_refused = self._not_operator(e.sender, "e-stop release")
            if self.estop_refused:
                return
        if e.active:
            self.estop_active = True
            if not self.estop:
                self._warn(f"e-stop: {e.reason or 'no reason given'}: quick stop on every drive")
                self.estop_reason = e.reason
            self.estop = True
            self.mode = "quick_stop"
        elif self.estop_active:
            self.estop_active = False
            self._warn("e-stop released (latched until a reset command)")

    def _on_command(self, c: GatewayCommand) -> None:
        if c.seq in self._done:
            return
        self._done.append(c.seq)
        self.command_seq = c.seq
        self.command_refused = ""
        self.last_command = f"{c.command} (seq {c.seq}{': ' + c.reason if c.reason else ''})"
        if c.command in ("reset", "resume"):
            refused = self._not_operator(c.sender, c.command)
            if refused:
                self.note = self.command_refused = refused
                return
        # logged when it differs from the one before, and every 100th repeat (a flood of unique seqs cannot fill
        # the log: 8 commands per cycle are taken at most)
        said = (c.command, c.sender, self.mode)
        self._repeats = self._repeats + 1 if said == self._last_said else 0
        self._last_said = said
        if self._repeats % 100 == 0:
            self.log(f"command {self.last_command} from {c.sender or 'an anonymous sender'} in mode {self.mode}"
                     + (f" ({self._repeats} repeats)" if self._repeats else ""))
        if c.command == "reset":
            if self.estop_active:
                self.note = self.command_refused = "reset refused: the e-stop is still active"
                return
            self.estop = False
            self.note = ""
            self._reset()
        elif c.command in ("neutral", "hold"):
            if self.mode in ("running", "neutral", "hold"):
                self.mode = c.command
                for a in self._csp():
                    a.armed = False
            else:
                self.note = self.command_refused = f"{c.command} refused in mode {self.mode}"
        elif c.command == "resume":
            if self.mode in ("neutral", "hold"):
                self.mode = "running"
                for a in self._csp():
                    a.armed = True
            else:
                self.note = self.command_refused = f"resume refused in mode {self.mode}"

    def _reset(self) -> None:
        reboot = []
        for a in self.axes.values():
            link = a.link
            if link.needs_boot:
                reboot.append(a.name)
            link.fault = ""
            link.control.reset()
            a.kf = None
        self.fault = ""
        if reboot:
            self.boot(reboot)
        else:
            self._enter_homing()

    # --- outputs ---

    def state_time(self) -> float:
        """``drives/state.t``: the simulation time of the rail setpoint the drives executed at the SYNC whose
        feedback is the newest (the playback clock then); the gateway's own clock before any feedback."""
        rail = self.axes.get("rail") or next(iter(self.axes.values()), None)
        c = rail.fb_cycle if rail is not None else -1
        return float(self.taus[c & 255]) if c >= 0 else self._clock()

    def axis_state(self, name: str) -> AxisState | None:
        """One axis as ``drives/state`` reports it (None: no such axis)."""
        a = self.axes.get(name)
        if a is None:
            return None
        fb = a.link.feedback()
        est = a.est
        return AxisState(
            name=a.name, node_id=a.link.node_id,
            position=est.position if est is not None else 0.0,
            velocity=est.velocity if est is not None else 0.0,
            acceleration=est.acceleration if est is not None else 0.0,
            torque=fb.torque if fb is not None else 0.0,
            raw_position=fb.position if fb is not None else 0.0,
            raw_velocity=fb.velocity if fb is not None else 0.0,
            state=state_name(a.link.control.state) if a.link.configured else "offline",
            fault=a.fault)

    def feedback_lag(self, name: str) -> int:
        """SYNC cycles since the axis's newest feedback (-1: none yet or no such axis)."""
        a = self.axes.get(name)
        return self.master.sync_count - a.fb_cycle if a is not None and a.fb_cycle >= 0 else -1

    def drives_state(self, t: float, missed: int, stamp_ns: int = 0) -> DrivesState:
        axes = [s for s in (self.axis_state(n) for n in self.axes) if s is not None]
        rail = self.axes.get("rail")
        sync = rail.fb_cycle if rail is not None and rail.fb_cycle >= 0 else self.master.sync_count
        return DrivesState(t=t, stamp_ns=stamp_ns, axes=axes, mode=self.mode, fault=self.fault,
                           sync_count=sync, missed_syncs=missed, estop=self.estop,
                           command_seq=self.command_seq, command_refused=self.command_refused,
                           estop_seq=self.estop_seq, estop_refused=self.estop_refused)

    def figures(self) -> dict[str, float | int | str | bool]:
        out: dict[str, float | int | str | bool] = {
            "mode": self.mode, "fault": self.fault, "estop": self.estop, "estop_active": self.estop_active,
            "command_seq": self.command_seq, "last_command": self.last_command, "note": self.note,
            "sync_count": self.master.sync_count,
            "faults_seen": " | ".join(self.faults_seen), "watchdog_trips": self.watchdog_trips,
            "commands_dropped": self.commands_dropped, "estop_seq": self.estop_seq, "estop_refused": self.estop_refused,
            "refused_senders": self.refused_senders,
            "bus_fault": self.bus_fault, "can_error_frames": self.master.error_frames,
            "can_send_errors": self.send_errors,
            "running_after_s": round(self.running_after * self.opts.dt, 3) if self.running_after is not None else -1.0,
        }
        for mode, periods in self.mode_periods.items():
            out[f"mode_s_{mode}"] = round(periods * self.opts.dt, 3)
        emcy = malformed = 0
        for a in self.axes.values():
            n = a.name
            out[f"{n}_state"] = state_name(a.link.control.state) if a.link.configured else "offline"
            out[f"{n}_fault"] = a.fault
            out[f"{n}_feedback_lag"] = self.master.sync_count - a.fb_cycle if a.fb_cycle >= 0 else -1
            if a.est is not None:
                out[f"{n}_position"] = round(a.est.position, 6)
            out[f"{n}_kalman_rejected"] = int(getattr(a.kf, "rejected", 0)) if a.kf is not None else 0
            if a.lim is not None:
                out[f"{n}_envelope"] = a.env.mode
                out[f"{n}_clamped"] = a.env.clamped
                out[f"{n}_nonfinite"] = a.env.nonfinite
                out[f"{n}_watchdog_trips"] = a.env.watchdog_trips
            else:
                out[f"{n}_clamped"] = a.tq.clamped
                out[f"{n}_nonfinite"] = a.tq.nonfinite
                out[f"{n}_watchdog_trips"] = a.tq.watchdog_trips
            emcy += a.link.emcy_count
            malformed += a.link.malformed
        out["emcy_count"] = emcy
        out["malformed_frames"] = malformed + self.master.malformed_rx
        return out
