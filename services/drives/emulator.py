"""One emulated CiA 402 servo drive per axis (pure: no CAN, no files; the OD comes in as an object).

:class:`DriveAxis` = the CiA 402 state machine (:mod:`cia402`) + modes of operation (CSP 8 on rail and seat,
CST 10 on the wheel; any other mode is refused) + the drive's control cascade + sensors + fault monitoring,
driving the plant models of :mod:`plant` (which hold the current loop, eq. (1)–(22)).

Cascade (CSP), run at ``control_hz`` (2 kHz) whatever the SYNC period — ``n = dt·control_hz`` times per SYNC
(a drive's position/velocity loops run faster than the bus cycle and interpolate the cyclic targets linearly,
CiA 402-2 §12.1)::

    x_ref   = x_t[k−1] + (j/n)(x_t[k] − x_t[k−1])          linear interpolation of the targets
    v_ref   = (x_t[k] − x_t[k−1])/T  +  K_p (x_ref − x_enc)   velocity feed-forward from target differences + P
    a_ref   = ω_v (v_ref − v_tach) + ω_v ω_i ∫(v_ref − v_tach)  PI velocity loop (on the tachometer)
    i_dem   = J a_ref / k_t                                  J: the plant's reflected inertia (1/torque_to_accel)

clamped to the max torque 0x6072 (and by the plant to the peak / i²t current); conditional integration when
clamped. CST: i_dem = target torque (0x6071, ‰ of 0x6076) / k_t, clamped to 0x6072.

Sensors: the encoder reports increments (position rounded to 0x608F/0x6091/0x6092 resolution: 6.1 µm on the
rail), the tachometer the velocity with Gaussian noise, the torque sensor k_t·i with Gaussian noise; noise from a
``numpy.random.Generator`` seeded with (seed, node id), so a run is reproducible.

Not enabled (Switch on disabled, Ready to switch on, Switched on, Fault): rail and seat hold their actual position
on the holding brake (the plant is not stepped: the brake is ideal); the wheel is free (no brake on a steering
wheel) and follows the hand torque. On entering Operation enabled the target position is set to the actual
position (the drive never jumps to a stale target). Quick stop (11) and the fault reaction (13) ramp the velocity
to zero at 0x6085 (option codes 3, 4, 7, 8: at the current limit), then act per 0x605A (cia402.quick_stop_done)
or go to Fault (14).

Faults → EMCY records (code, error register 0x1001, 5 bytes): following error 0x8611 (|x_t − x_enc| over the
window 0x6065 for longer than 0x6066 ms; 0xFFFFFFFF switches it off), hard end stop 0x8612 (rail and seat; the
wheel's end of lock is counted, not a fault), continuous over-current 0x2310 (the i²t account has folded the
current limit all the way down to the continuous current), and any fault raised from outside (:meth:`fault`,
e.g. the heartbeat consumer, 0x8130). A fault reset sends the EMCY "error reset" (code 0x0000).

Software position limits 0x607D clamp the CSP target (statusword bit 11 "internal limit active" while they do);
min ≥ max switches them off.

Option codes (CiA 402-2 / IEC 61800-7-201 §6.2 "option codes"): the emulator implements the values below and
refuses every other one (SDO abort 0x06090030) — a value written is always one it acts on:

* 0x605A quick stop: 0 disable at once; 2 quick stop ramp 0x6085, 3 current limit, then Switch on disabled;
  6, 7 the same and stay in Quick stop active. (1/5 use the slow-down ramp 0x6084, 4/8 the voltage limit: not
  modelled.) Default 2: the gateway's e-stop relies on it (it writes 2 at boot).
* 0x605B shutdown and 0x605C disable operation: 0 only — the drive function is disabled at once and the holding
  brake holds the axis (the emulator's brake is ideal).
* 0x605D halt (controlword bit 8 in Operation enabled): 2 slow down on the quick stop ramp 0x6085, 3 at the
  current limit, then hold still, staying in Operation enabled; clearing the bit resumes the cyclic targets from
  where the axis stands. CST (the wheel): halt commands zero torque.
* 0x605E fault reaction: 0 disable at once (Fault at once, braked); 2 quick stop ramp 0x6085, 3 current limit,
  then Fault. Default 2.

0x60C2 interpolation time period (value · 10^index s, index −6..0): the CSP targets are interpolated over it from
each SYNC (the velocity feed-forward is the target difference over it); with 0x60C2 = 0x1006, as the gateway
writes it, the target is reached at the next SYNC. 0x1019 synchronous counter overflow: see bus.py (SYNC
consumer); the emulator checks the writes (CiA 301: 0 or 2..240, changed only while 0x1006 is 0).

0x1003 pre-defined error field: every EMCY sent (but the "error reset" 0x0000) is entered at sub-index 1, the
older ones move down (8 kept); sub-index 0 is their number, and writing 0 to it clears the list (CiA 301
§7.5.2.5); writing anything else to it is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from canopen import objectdictionary as cod
from numpy.typing import NDArray

from services.common.jit import kernel
from services.drives import cia402
from services.drives import objects as ob
from services.drives.cia402 import State
from services.platform import plant
from services.platform.plant import PlantParams, PlantState, WheelParams


@dataclass(frozen=True, slots=True)
class EmulatorParams:
    """Control and sensor parameters of one emulated drive (not in the OD)."""

    control_hz: float = 2000.0          # [Hz] position/velocity loop rate, whatever the SYNC period (ω_v·h = 0.25)
    plant_substeps: int = 5             # [-] plant (current-loop) substeps per control step (10 kHz)
    position_gain: float = 120.0        # [1/s] K_p of the position loop
    velocity_bandwidth: float = 500.0   # [rad/s] ω_v of the PI velocity loop
    velocity_integral: float = 60.0     # [rad/s] ω_i (PI zero)
    tach_sigma: float = 0.002           # [SI/s] tachometer noise (1σ)
    torque_sigma: float = 0.02          # [N·m] torque-sensor noise (1σ)
    target_window: int = 100            # [inc] |x_t − x| for "target reached" (CSP)
    torque_window: int = 20             # [‰] |τ_t − τ| for "target reached" (CST)
    stopped_velocity: float = 1e-3      # [SI/s] below this a ramp-down is complete
    end_stop_fault: bool = True         # a hard end stop is a fault (rail, seat)

    def __post_init__(self) -> None:
        if not self.control_hz > 0 or self.plant_substeps < 1:
            raise ValueError("control_hz must be > 0 and plant_substeps >= 1")
        for name in ("position_gain", "velocity_bandwidth", "velocity_integral"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not (self.tach_sigma >= 0 and self.torque_sigma >= 0):
            raise ValueError("sensor noise must be >= 0")


DEFAULT_PARAMS: dict[str, EmulatorParams] = {
    "rail": EmulatorParams(tach_sigma=0.002, torque_sigma=0.05),
    "seat": EmulatorParams(tach_sigma=0.001, torque_sigma=0.005),
    "wheel": EmulatorParams(tach_sigma=0.02, torque_sigma=0.02, end_stop_fault=False),
}


QUICK_STOP_OPTIONS = frozenset({0, 2, 3, 6, 7})
SHUTDOWN_OPTIONS = frozenset({0})
DISABLE_OPERATION_OPTIONS = frozenset({0})
HALT_OPTIONS = frozenset({2, 3})
FAULT_REACTION_OPTIONS = frozenset({0, 2, 3})
SUPPORTED_OPTIONS: dict[int, frozenset[int]] = {
    ob.QUICK_STOP_OPTION: QUICK_STOP_OPTIONS, ob.SHUTDOWN_OPTION: SHUTDOWN_OPTIONS,
    ob.DISABLE_OPERATION_OPTION: DISABLE_OPERATION_OPTIONS, ob.HALT_OPTION: HALT_OPTIONS,
    ob.FAULT_REACTION_OPTION: FAULT_REACTION_OPTIONS,
}
"""The option code values (0x605A–0x605E) the emulator implements (module docstring); others are refused."""


class WriteRefused(ValueError):
    """A write the drive refuses, with the SDO abort code it answers (value range by default)."""

    def __init__(self, message: str, abort: int = ob.ABORT_VALUE_RANGE) -> None:
        super().__init__(message)
        self.abort = abort


class EmcyRecord(NamedTuple):
    """One EMCY message to send (CiA 301 §7.2.7): code, error register, 5 manufacturer bytes, SYNC count."""

    code: int
    register: int
    data: bytes
    sync: int


# objects the emulator owns (read from it, not from the OD's stored values)
DYNAMIC: frozenset[int] = frozenset({
    ob.STATUSWORD, ob.CONTROLWORD, ob.MODES_OF_OPERATION, ob.MODES_DISPLAY, ob.POSITION_ACTUAL, ob.VELOCITY_ACTUAL,
    ob.TORQUE_ACTUAL, ob.CURRENT_ACTUAL, ob.TARGET_POSITION, ob.TARGET_TORQUE, ob.ERROR_CODE, ob.ERROR_REGISTER,
    ob.FOLLOWING_ERROR_ACTUAL, ob.HAND_TORQUE, ob.END_STOP_HITS, ob.SYNC_COUNT, ob.PRE_DEFINED_ERROR_FIELD,
})
# parameters the emulator caches from the OD (a write updates the cache)
PARAMETERS: tuple[tuple[int, int], ...] = (
    (ob.QUICK_STOP_OPTION, 0), (ob.FOLLOWING_ERROR_WINDOW, 0), (ob.FOLLOWING_ERROR_TIMEOUT, 0), (ob.MAX_TORQUE, 0),
    (ob.RATED_CURRENT, 0), (ob.RATED_TORQUE, 0), (ob.SOFTWARE_POSITION_LIMIT, 1), (ob.SOFTWARE_POSITION_LIMIT, 2),
    (ob.QUICK_STOP_DECELERATION, 0), (ob.ENCODER_RESOLUTION, 1), (ob.ENCODER_RESOLUTION, 2), (ob.GEAR_RATIO, 1),
    (ob.GEAR_RATIO, 2), (ob.FEED_CONSTANT, 1), (ob.FEED_CONSTANT, 2), (ob.COMM_CYCLE_PERIOD, 0),
    (ob.SHUTDOWN_OPTION, 0), (ob.DISABLE_OPERATION_OPTION, 0), (ob.HALT_OPTION, 0), (ob.FAULT_REACTION_OPTION, 0),
    (ob.INTERPOLATION_TIME_PERIOD, 1), (ob.INTERPOLATION_TIME_PERIOD, 2), (ob.SYNC_COUNTER_OVERFLOW, 0),
)
_NOISE_BLOCK = 4096
_I32 = (-(1 << 31), (1 << 31) - 1)


def _i32(v: int) -> int:
    return _I32[0] if v < _I32[0] else _I32[1] if v > _I32[1] else v


class DriveAxis:
    """One emulated drive: write objects (SDO or RPDO), call :meth:`sync` once per SYNC, read the actual values."""

    def __init__(self, axis: str, plant_params: PlantParams, od: cod.ObjectDictionary | None = None, *,
                 params: EmulatorParams | None = None, seed: int = 0, position: float = 0.0) -> None:
        if axis not in ob.NODE_IDS:
            raise ValueError(f"unknown axis {axis!r}")
        self.axis = axis
        self.node_id = ob.NODE_IDS[axis]
        self.mode = ob.AXIS_MODES[axis]                 # the one mode this drive supports
        self.p = plant_params
        self.ep = params if params is not None else DEFAULT_PARAMS[axis]
        self.od = od if od is not None else ob.load_od(axis)
        read = ob.od_reader(self.od)
        self.par: dict[tuple[int, int], int] = {k: read(*k) for k in PARAMETERS}
        self._rng = np.random.default_rng([seed, self.node_id])
        self._noise = self._rng.standard_normal(_NOISE_BLOCK)
        self._ni = 0
        self._vpar = np.zeros(VP_SIZE)
        self.state: PlantState = plant.initial_state(plant_params, position, plant.holding_current(plant_params,
                                                                                                     position))
        self.machine = cia402.initial()
        self.mode_selected = read(ob.MODES_OF_OPERATION, 0)
        if self.mode_selected != self.mode:
            self.mode_selected = ob.MODE_NONE
        self.controlword = 0
        self.target_position = 0                          # [inc] 0x607A as written
        self.target_torque = 0                            # [‰] 0x6071 as written
        self.hand_torque = 0.0                            # [N·m] driver's hand on the wheel (plant load)
        self.safe_torque_off = False
        """The STO input is open: the power stage cannot be energised, so Switch on and Enable operation are
        refused (the state stays, counted in ``machine.refused``), as a real drive does."""
        self.syncs = 0
        self.end_stop_hits = 0
        self.error_code = 0
        self.error_register = 0
        self.emcy: list[EmcyRecord] = []
        self.error_history: list[int] = []
        """0x1003 sub-indexes 1.. (newest first): the EMCY codes sent (bits 16–31, manufacturer info, are 0)."""
        self.faults: dict[int, int] = {}                  # EMCY code → count
        self._halted = False
        self._fe_cycles = 0                               # SYNC periods with the following error over the window
        self._integ = 0.0                                 # velocity-loop integral [SI/s²]
        self._x_prev = position                           # previous interpolation end point [SI]
        self._ramp_v = 0.0                                # ramp-down velocity reference [SI/s]
        self._hold: float | None = None                   # position held after a ramp-down [SI]
        self._was_hit = False
        self._limited = False
        self._target_used = 0                             # [inc] the target after the software limits
        self._update_derived()
        self._measure()
        # compute the plant's discretisation now (scipy's expm; cached), not in the first SYNC
        plant.step(self.state, 0.0, self.dt / self.control_steps, self.p, 0.0, self.ep.plant_substeps)

    # --- configuration -------------------------------------------------------------------------------

    def reset_application(self) -> None:
        """NMT "reset node": parameters back to the OD's, state machine to Switch on disabled, errors cleared.
        The mechanics (plant state) are where they are; the axis is held (brake) until enabled again."""
        read = ob.od_reader(self.od)
        self.par = {k: read(*k) for k in PARAMETERS}
        self._update_derived()
        self.machine = cia402.initial()
        self.mode_selected = read(ob.MODES_OF_OPERATION, 0)
        if self.mode_selected != self.mode:
            self.mode_selected = ob.MODE_NONE
        self.controlword = 0
        self.target_position = round(self.state.position / self.q)
        self.target_torque = 0
        self.error_code = 0
        self.error_register = 0
        self.error_history.clear()
        self._fe_cycles = 0
        self._integ = 0.0
        self._hold = None
        self._halted = False
        self._measure()

    def _update_derived(self) -> None:
        g = self.par.get
        self.scale = ob.AxisScale(
            increments=g((ob.ENCODER_RESOLUTION, 1), 4096) or 4096, motor_revs=g((ob.ENCODER_RESOLUTION, 2), 1) or 1,
            gear_motor_revs=g((ob.GEAR_RATIO, 1), 1) or 1, gear_shaft_revs=g((ob.GEAR_RATIO, 2), 1) or 1,
            feed=g((ob.FEED_CONSTANT, 1), 1) or 1, feed_shaft_revs=g((ob.FEED_CONSTANT, 2), 1) or 1,
            rated_current=max(g((ob.RATED_CURRENT, 0), 1000), 1) / 1000.0,
            rated_torque=max(g((ob.RATED_TORQUE, 0), 1000), 1) / 1000.0)
        self.q = self.scale.per_increment
        period_us = g((ob.COMM_CYCLE_PERIOD, 0), 1000) or 1000
        self.dt = period_us * 1e-6
        self.control_steps = max(1, round(self.dt * self.ep.control_hz))
        """Position/velocity loop updates per SYNC (2 at 1 ms, 8 at 4 ms)."""
        self.inertia = 1.0 / plant.torque_to_accel(self.p)
        self.max_torque = g((ob.MAX_TORQUE, 0), 1000) / 1000.0 * self.scale.rated_torque
        self.qs_decel = max(g((ob.QUICK_STOP_DECELERATION, 0), 0), 1) * self.q
        lo, hi = g((ob.SOFTWARE_POSITION_LIMIT, 1), 0), g((ob.SOFTWARE_POSITION_LIMIT, 2), 0)
        self.soft_limits = (lo, hi) if lo < hi else None
        self.fe_window = g((ob.FOLLOWING_ERROR_WINDOW, 0), 0xFFFFFFFF)
        self.fe_cycles_max = max(1, round(g((ob.FOLLOWING_ERROR_TIMEOUT, 0), 10) * 1e-3 / self.dt))
        self.qs_option = g((ob.QUICK_STOP_OPTION, 0), 2)
        self.halt_option = g((ob.HALT_OPTION, 0), 2)
        self.fault_option = g((ob.FAULT_REACTION_OPTION, 0), 2)
        ip = g((ob.INTERPOLATION_TIME_PERIOD, 1), 0)
        self.ip_period = ob.interpolation_seconds(ip, g((ob.INTERPOLATION_TIME_PERIOD, 2), -3)) if ip else self.dt
        """[s] 0x60C2: the CSP targets are interpolated over this (0: the SYNC period 0x1006)."""

    def read(self, index: int, subindex: int = 0) -> int | None:
        """The value of an object the emulator owns (statusword, actual values, targets, …); None otherwise."""
        if index == ob.STATUSWORD:
            return self.statusword
        if index == ob.POSITION_ACTUAL:
            return self.position_actual
        if index == ob.VELOCITY_ACTUAL:
            return self.velocity_actual
        if index == ob.TORQUE_ACTUAL:
            return self.torque_actual
        if index == ob.CURRENT_ACTUAL:
            return self.current_actual
        if index == ob.CONTROLWORD:
            return self.controlword
        if index == ob.MODES_OF_OPERATION:
            return self.mode_selected
        if index == ob.MODES_DISPLAY:
            return self.mode_display
        if index == ob.TARGET_POSITION:
            return self.target_position
        if index == ob.TARGET_TORQUE:
            return self.target_torque
        if index == ob.ERROR_CODE:
            return self.error_code
        if index == ob.ERROR_REGISTER:
            return self.error_register
        if index == ob.FOLLOWING_ERROR_ACTUAL:
            return self.following_error
        if index == ob.HAND_TORQUE:
            return round(self.hand_torque * 1000.0)
        if index == ob.END_STOP_HITS:
            return self.end_stop_hits
        if index == ob.SYNC_COUNT:
            return self.syncs & 0xFFFFFFFF
        if index == ob.PRE_DEFINED_ERROR_FIELD:
            h = self.error_history
            return len(h) if subindex == 0 else h[subindex - 1] if subindex <= len(h) else 0
        if (index, subindex) in self.par:
            return self.par[(index, subindex)]
        return None

    def write(self, index: int, subindex: int, value: int) -> None:
        """Write an object, exactly as an SDO download or an RPDO would. Refused values raise ValueError."""
        if index == ob.CONTROLWORD:
            self.set_controlword(value)
        elif index == ob.TARGET_POSITION:
            self.target_position = int(value)
        elif index == ob.TARGET_TORQUE:
            self.target_torque = int(value)
        elif index == ob.MODES_OF_OPERATION:
            if value != self.mode:
                raise ValueError(f"mode of operation {value} not supported by the {self.axis} drive "
                                 f"(supported: {self.mode})")
            self.mode_selected = int(value)
        elif index == ob.HAND_TORQUE:
            self.hand_torque = value / 1000.0
        elif index == ob.PRE_DEFINED_ERROR_FIELD and subindex == 0:
            if value != 0:          # CiA 301 §7.5.2.5: only 0 may be written (it deletes the whole history)
                raise WriteRefused(f"0x1003:0 = {value}: only 0 (clear the error history) may be written")
            self.error_history.clear()
        elif index in (ob.STATUSWORD, ob.MODES_DISPLAY, ob.POSITION_ACTUAL, ob.VELOCITY_ACTUAL, ob.TORQUE_ACTUAL,
                       ob.CURRENT_ACTUAL, ob.ERROR_CODE, ob.ERROR_REGISTER, ob.FOLLOWING_ERROR_ACTUAL,
                       ob.END_STOP_HITS, ob.SYNC_COUNT, ob.PRE_DEFINED_ERROR_FIELD):
            raise WriteRefused(f"0x{index:04X}:{subindex} is read-only", ob.ABORT_READ_ONLY)
        elif (index, subindex) in self.par:
            supported = SUPPORTED_OPTIONS.get(index)
            if supported is not None and value not in supported:
                raise WriteRefused(f"option code 0x{index:04X} = {value} not implemented (supported: "
                                   f"{', '.join(map(str, sorted(supported)))})")
            if index == ob.SYNC_COUNTER_OVERFLOW:
                # CiA 301 §7.5.2.22 (object 1019h): 0 = SYNC without data, 2..240 = SYNC with a counter byte, 1 and
                # 241..255 reserved; a change while the communication cycle period 1006h is not 0 is answered with
                # abort 0800 0022h (as CANopenNode's OD_write_1019 does): write 0x1006 = 0 first
                if value == 1 or not 0 <= value <= 240:
                    raise WriteRefused(f"0x1019 = {value}: 0 or 2..240 (1 and 241..255 are reserved)")
                if self.par[(ob.COMM_CYCLE_PERIOD, 0)] != 0:
                    raise WriteRefused("0x1019 may only be changed while 0x1006 (communication cycle period) is 0",
                                       ob.ABORT_DEVICE_STATE)
            if index == ob.INTERPOLATION_TIME_PERIOD and (
                    (subindex == 1 and not 1 <= value <= 255) or (subindex == 2 and not -6 <= value <= 0)):
                raise WriteRefused(f"0x60C2:{subindex} = {value}: value 1..255, index -6..0 (1 µs .. 255 s)")
            if index in (ob.ENCODER_RESOLUTION, ob.GEAR_RATIO, ob.FEED_CONSTANT, ob.RATED_CURRENT,
                         ob.RATED_TORQUE) and value <= 0:
                raise ValueError(f"0x{index:04X}:{subindex} must be positive")
            self.par[(index, subindex)] = int(value)
            self._update_derived()

    def set_controlword(self, cw: int) -> None:
        """Apply a controlword now (the state machine acts at once, as the profile defines for SDO writes)."""
        before = self.machine.state
        cw &= 0xFFFF
        m = cia402.apply_controlword(self.machine, cw, self.qs_option)
        self.controlword = cw
        if self.safe_torque_off and m.state in (State.SWITCHED_ON, State.OPERATION_ENABLED) \
                and before not in (State.SWITCHED_ON, State.OPERATION_ENABLED):
            self.machine = self.machine._replace(refused=self.machine.refused + 1)
            return
        if before is State.FAULT and m.state is State.SWITCH_ON_DISABLED:      # 15: fault reset
            self.error_code = 0
            self.error_register = 0
            self._fe_cycles = 0
            self.emcy.append(EmcyRecord(ob.EMCY_NO_ERROR, 0, bytes(5), self.syncs))   # not an error: not in 0x1003
        if m.state is State.OPERATION_ENABLED and before is not State.OPERATION_ENABLED:
            self._on_enable()
        if m.state is State.QUICK_STOP_ACTIVE and before is not State.QUICK_STOP_ACTIVE:
            self._start_ramp()
        self.machine = m

    def _on_enable(self) -> None:
        # the target is the actual position: nothing jumps; the loops start from rest
        x = self.state.position
        self.target_position = self._target_used = round(x / self.q)
        self._x_prev = self.target_position * self.q
        self._integ = 0.0
        self._hold = None
        self._fe_cycles = 0
        self.target_torque = 0 if self.mode == ob.MODE_CST else self.target_torque

    def _start_ramp(self) -> None:
        self._ramp_v = self.state.velocity
        self._hold = None

    def fault(self, code: int, data: bytes = bytes(5)) -> None:
        """Raise a fault (transition 13) with EMCY ``code``, unless already in a fault state."""
        if self.machine.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self.error_code = code
        self.faults[code] = self.faults.get(code, 0) + 1
        self.signal(code, data)
        self.machine = cia402.fault(self.machine)
        self._start_ramp()
        if self.fault_option == 0:          # 0x605E = 0: the drive function is disabled at once (braked)
            self.machine = cia402.fault_reaction_done(self.machine)

    def signal(self, code: int, data: bytes = bytes(5)) -> None:
        """Send EMCY ``code`` (error register from the code) and enter it in 0x1003, without a CiA 402 fault
        (e.g. 0x8240 unexpected SYNC data length: a communication error, reported)."""
        self.error_register |= ob.EMCY_ERROR_REGISTER.get(code, ob.ERR_REG_GENERIC)
        self.emcy.append(EmcyRecord(code, self.error_register, (data + bytes(5))[:5], self.syncs))
        self.error_history.insert(0, code & 0xFFFF)
        del self.error_history[ob.ERROR_FIELD_SIZE:]

    def pop_emcy(self) -> list[EmcyRecord]:
        """The EMCY records raised since the last call (oldest first)."""
        out, self.emcy = self.emcy, []
        return out

    # --- values ----------------------------------------------------------------------------------------

    @property
    def mode_display(self) -> int:
        return self.mode_selected

    @property
    def statusword(self) -> int:
        s = self.machine.state
        csp_active = self.mode_selected == ob.MODE_CSP and s is State.OPERATION_ENABLED
        cst_active = self.mode_selected == ob.MODE_CST and s is State.OPERATION_ENABLED
        if self.mode_selected == ob.MODE_CSP:
            reached = abs(self.following_error) <= self.ep.target_window
        else:
            reached = abs(self.torque_actual - self.target_torque) <= self.ep.torque_window
        fe = self.mode_selected == ob.MODE_CSP and self._fe_cycles > 0
        warning = self.state.i2t > 1.0
        return cia402.statusword(s, warning=warning, target_reached=reached and s is State.OPERATION_ENABLED,
                                 internal_limit=self._limited or warning, oms12=csp_active or cst_active,
                                 oms13=fe)

    @property
    def state_name(self) -> str:
        return cia402.STATE_NAMES[self.machine.state]

    def _measure(self) -> None:
        st = self.state
        self.position_actual = _i32(round(st.position / self.q))
        self.velocity_actual = _i32(round((st.velocity + self.ep.tach_sigma * self._gauss()) / self.q))
        self.torque_actual = self.scale.torque_to_permille(st.torque + self.ep.torque_sigma * self._gauss())
        self.current_actual = self.scale.current_to_permille(st.current)
        self.following_error = _i32(self._target_used - self.position_actual) \
            if self.machine.state is State.OPERATION_ENABLED and self.mode_selected == ob.MODE_CSP else 0

    def _gauss(self) -> float:
        i = self._ni
        if i >= len(self._noise):
            self._noise = self._rng.standard_normal(_NOISE_BLOCK)
            i = 0
        self._ni = i + 1
        return float(self._noise[i])

    # --- the SYNC step ---------------------------------------------------------------------------------

    def sync(self, rail_accel: float = 0.0) -> None:
        """Advance one SYNC period (0x1006) with the targets written so far; update the actual values."""
        self.syncs += 1
        s = self.machine.state
        ep = self.ep
        n = self.control_steps
        h = self.dt / n
        braked = not isinstance(self.p, WheelParams)
        st = self.state
        hit = False
        self._limited = False
        halt = s is State.OPERATION_ENABLED and bool(self.controlword & ob.CW_HALT)
        if halt and not self._halted:
            self._start_ramp()
        self._halted = halt
        if halt and self.mode_selected == self.mode:
            # 0x605D: slow down (quick stop ramp, or the current limit) and hold, staying in Operation enabled
            if self.mode == ob.MODE_CST:
                st, hit = self._cst(st, n, h, 0.0, rail_accel)
            else:
                st, hit, _ = self._ramp(st, n, h, rail_accel, at_limit=self.halt_option == 3)
                self._target_used = round(st.position / self.q)   # halted: the target is not followed (no FE)
        elif s is State.OPERATION_ENABLED and self.mode_selected == self.mode:
            if self.mode == ob.MODE_CSP:
                st, hit = self._csp(st, n, h, rail_accel)
            else:
                st, hit = self._cst(st, n, h, self.scale.torque_from_permille(self.target_torque), rail_accel)
        elif s in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            if self.mode == ob.MODE_CST:
                st, hit = self._cst(st, n, h, 0.0, rail_accel)
                done = True
            else:
                at_limit = self.qs_option in (3, 7) if s is State.QUICK_STOP_ACTIVE else self.fault_option == 3
                st, hit, done = self._ramp(st, n, h, rail_accel, at_limit=at_limit)
            if done:
                if s is State.FAULT_REACTION_ACTIVE:
                    self.machine = cia402.fault_reaction_done(self.machine)
                else:
                    self.machine = cia402.quick_stop_done(self.machine, self.qs_option)
        elif s is State.OPERATION_ENABLED or not braked:
            # enabled without a valid mode (holds torque-free) or the wheel when disabled: free motion
            st, hit = self._free(st, n, h, rail_accel)
        else:
            st = st._replace(velocity=0.0, acceleration=0.0, current=0.0, torque=0.0, end_stop=False)
        self.state = st
        if hit and not self._was_hit:
            self.end_stop_hits += 1
        self._was_hit = hit
        if hit:
            self._limited = True
            if ep.end_stop_fault:
                self.fault(ob.EMCY_POSITION_LIMIT)
        if st.i2t >= 1.0 + plant.FOLDBACK_BAND and abs(st.current) >= self.p.current_continuous * 0.999:
            self.fault(ob.EMCY_OVER_CURRENT)
        self._measure()
        if self.machine.state is State.OPERATION_ENABLED and self.mode_selected == ob.MODE_CSP:
            if self.fe_window != 0xFFFFFFFF and abs(self.following_error) > self.fe_window:
                self._fe_cycles += 1
                if self._fe_cycles > self.fe_cycles_max:
                    self.fault(ob.EMCY_FOLLOWING_ERROR, self.following_error.to_bytes(4, "little", signed=True))
            else:
                self._fe_cycles = 0

    def _vp(self) -> NDArray[np.float64]:
        """The velocity loop's parameters for :func:`_velocity_step`, the wheel's hand torque as its load."""
        vp = self._vpar
        ep = self.ep
        vp[0], vp[1], vp[2] = ep.velocity_bandwidth, ep.velocity_integral, ep.tach_sigma
        vp[3], vp[4], vp[5] = self.inertia, self.max_torque, self.p.k_t
        vp[6] = self.hand_torque if isinstance(self.p, WheelParams) else 0.0
        return vp

    def _draws(self, n: int) -> tuple[NDArray[np.float64], int]:
        """The noise buffer and the index of its next draw, with ``n`` draws left in it: the same sequence as
        :meth:`_gauss`, block after block of the generator."""
        i = self._ni
        if i + n > len(self._noise):
            self._noise = np.concatenate((self._noise[i:], self._rng.standard_normal(max(_NOISE_BLOCK, n))))
            i = self._ni = 0
        return self._noise, i

    def _velocity_loop(self, st: PlantState, v_ref: float, h: float, rail_accel: float) -> PlantState:
        noise, i = self._draws(1)
        x = plant.to_array(st)
        self._integ, limited = _velocity_step(x, v_ref, noise[i], h, self.ep.plant_substeps, self._k(h),
                                              self._vp(), self._integ, rail_accel)
        self._ni = i + 1
        self._limited = self._limited or limited
        return plant.from_array(x)

    def _k(self, h: float) -> NDArray[np.float64]:
        return plant._coefficients(self.p, h, self.ep.plant_substeps)

    def _csp(self, st: PlantState, n: int, h: float, rail_accel: float) -> tuple[PlantState, bool]:
        q = self.q
        tgt = self.target_position
        lim = self.soft_limits
        if lim is not None and not lim[0] <= tgt <= lim[1]:
            tgt = lim[0] if tgt < lim[0] else lim[1]
            self._limited = True
        self._target_used = tgt
        x1 = tgt * q
        x0 = self._x_prev
        ip = self.ip_period                 # 0x60C2: the target is reached this long after the SYNC
        ratio = self.dt / ip
        noise, i = self._draws(n)
        x = plant.to_array(st)
        self._integ, hit, limited = _csp_steps(x, noise, i, n, h, self.ep.plant_substeps, self._k(h), self._vp(),
                                               self._integ, rail_accel, x0, x1, ratio, (x1 - x0) / ip, q,
                                               self.ep.position_gain)
        self._ni = i + n
        self._limited = self._limited or limited
        # the interpolator's reference at the SYNC: the target when 0x60C2 ≤ 0x1006, else part of the way to it
        self._x_prev = x1 if ratio >= 1.0 else x0 + (x1 - x0) * ratio
        return plant.from_array(x), hit

    def _cst(self, st: PlantState, n: int, h: float, torque: float, rail_accel: float) -> tuple[PlantState, bool]:
        tmax = self.max_torque
        if torque > tmax or torque < -tmax:
            torque = tmax if torque > 0 else -tmax
            self._limited = True
        x = plant.to_array(st)
        hit = _cst_steps(x, n, h, self.ep.plant_substeps, self._k(h), torque / self.p.k_t, self._vp()[6], rail_accel)
        return plant.from_array(x), hit

    def _free(self, st: PlantState, n: int, h: float, rail_accel: float) -> tuple[PlantState, bool]:
        return self._cst(st, n, h, 0.0, rail_accel)

    def _ramp(self, st: PlantState, n: int, h: float, rail_accel: float,
              at_limit: bool = False) -> tuple[PlantState, bool, bool]:
        """Quick stop / fault reaction / halt in CSP: velocity reference to zero at 0x6085 (``at_limit``: at once,
        the torque then limited by 0x6072 — the current limit), then hold the position reached."""
        hit = False
        q = self.q
        kp = self.ep.position_gain
        for _ in range(n):
            if self._hold is None:
                v = self._ramp_v
                dv = math.inf if at_limit else self.qs_decel * h
                v = 0.0 if abs(v) <= dv else v - math.copysign(dv, v)
                self._ramp_v = v
                st = self._velocity_loop(st, v, h, rail_accel)
                if v == 0.0 and abs(st.velocity) < self.ep.stopped_velocity:
                    self._hold = st.position
            else:
                x_enc = round(st.position / q) * q
                st = self._velocity_loop(st, kp * (self._hold - x_enc), h, rail_accel)
            hit = hit or st.end_stop
        self._x_prev = st.position
        return st, hit, self._hold is not None

    # --- conveniences for tests and the node ----------------------------------------------------------

    def enable(self) -> None:
        """The enable sequence 0x06, 0x07, 0x0F (as a master would send it)."""
        for cw in (0x06, 0x07, 0x0F):
            self.set_controlword(cw)

    def set_target(self, value: float) -> None:
        """CSP: target position [SI] → 0x607A increments; CST: target torque [N·m] → 0x6071 ‰."""
        if self.mode == ob.MODE_CSP:
            self.target_position = _i32(round(value / self.q))
        else:
            self.target_torque = self.scale.torque_to_permille(value)

    @property
    def position(self) -> float:
        """Measured position [SI] (encoder)."""
        return self.position_actual * self.q


# --- the compiled loops of a SYNC period (services/common/jit.py) ------------------------------------------------

VP_SIZE = 7
"""The velocity loop's parameters: bandwidth [1/s], integral gain [1/s], tach noise σ [SI/s], inertia [SI],
torque limit [N·m], k_t [N·m/A], load (the wheel's hand torque [N·m])."""


@kernel("Tuple((float64, boolean))(float64[::1], float64, float64, float64, int64, float64[::1], float64[::1], "
        "float64, float64)")
def _velocity_step(x: NDArray[np.float64], v_ref: float, noise: float, h: float, substeps: int,
                   k: NDArray[np.float64], vp: NDArray[np.float64], integ: float,
                   rail_accel: float) -> tuple[float, bool]:
    """One velocity-loop update (PI with a tach of noise σ·``noise``, torque limit with conditional integration)
    and the plant over ``h``; returns the new integral and whether the torque was limited."""
    wv, ki, sigma, inertia, tmax, kt, load = vp[0], vp[1], vp[2], vp[3], vp[4], vp[5], vp[6]
    err = v_ref - (x[1] + sigma * noise)
    tau = inertia * (wv * (err + integ))
    limited = False
    if tau > tmax:
        tau = tmax
        limited = True
        if err < 0.0:
            integ += ki * err * h
    elif tau < -tmax:
        tau = -tmax
        limited = True
        if err > 0.0:
            integ += ki * err * h
    else:
        integ += ki * err * h
    plant.advance_current(x, tau / kt, h, substeps, k, load, rail_accel)
    return integ, limited


@kernel("Tuple((float64, boolean, boolean))(float64[::1], float64[::1], int64, int64, float64, int64, "
        "float64[::1], float64[::1], float64, float64, float64, float64, float64, float64, float64, float64)")
def _csp_steps(x: NDArray[np.float64], noise: NDArray[np.float64], i: int, n: int, h: float, substeps: int,
               k: NDArray[np.float64], vp: NDArray[np.float64], integ: float, rail_accel: float, x0: float,
               x1: float, ratio: float, v_ff: float, q: float, kp: float) -> tuple[float, bool, bool]:
    """CSP over one SYNC: ``n`` control steps interpolating from ``x0`` to ``x1`` (reached at ``ratio`` of the
    period ≥ 1: 0x60C2), velocity feed-forward ``v_ff`` and the position gain ``kp`` on the encoder's position
    (resolution ``q``); draws ``noise[i:i+n]``. Returns the integral, end stop touched, torque limited."""
    hit = False
    limited = False
    for j in range(1, n + 1):
        frac = j / n * ratio
        x_ref = x0 + (x1 - x0) * min(frac, 1.0)
        x_enc = np.rint(x[0] / q) * q
        v = v_ff if frac <= 1.0 + 1e-9 else 0.0
        integ, lim = _velocity_step(x, v + kp * (x_ref - x_enc), noise[i + j - 1], h, substeps, k, vp, integ,
                                    rail_accel)
        limited = limited or lim
        hit = hit or x[6] != 0.0
    return integ, hit, limited


@kernel("boolean(float64[::1], int64, float64, int64, float64[::1], float64, float64, float64)")
def _cst_steps(x: NDArray[np.float64], n: int, h: float, substeps: int, k: NDArray[np.float64], current: float,
               load: float, rail_accel: float) -> bool:
    """``n`` control steps with the current demand ``current`` [A]; returns whether an end stop was touched."""
    hit = False
    for _ in range(n):
        plant.advance_current(x, current, h, substeps, k, load, rail_accel)
        hit = hit or x[6] != 0.0
    return hit


def with_params(axis: str, **changes: float | int | bool) -> EmulatorParams:
    """The default emulator parameters of ``axis`` with ``changes``."""
    return replace(DEFAULT_PARAMS[axis], **changes)  # type: ignore[arg-type]
