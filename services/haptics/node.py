"""The haptics node: drives/state (wheel axis) + vehicle/state in, haptics/torque out, at 1 kHz on its own loop.

Each tick of a :class:`~services.common.loop.RateLoop` takes the newest ``drives/state`` and ``vehicle/state``
(RingChannel(1) mailboxes: newest sample wins) and steps the bilateral controller once with the wheel axis'
Kalman-filtered angle and velocity, the aligning moment and the speed; the torque goes out on ``haptics/torque``
with the passivity controller's injected damping.

Stale feedback. When the wheel feedback is older than ``stale_s`` (or absent, or the axis reports a fault, or
the gateway is not running) the controller is not stepped: the torque ramps to 0 at ``ramp_rate`` and
``feedback_stale`` is set in the status; when fresh feedback returns the virtual linkage restarts from rest at the
wheel's angle (from the last torque, so there is no jump). A stale vehicle state gives M = 0 and v = 0
(``vehicle_stale``): the wheel keeps its friction and damping but no aligning moment.

Status extras: observed energy, its minimum, injected damping, dissipated energy, samples with the passivity
controller active, staleness flags, step time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from services.common.bus import Node
from services.common.loop import RateLoop
from services.common.messages import AxisState, DrivesState, HapticsTorque, VehicleState
from services.haptics import controller as ctl
from services.haptics.controller import HapticsParams

WHEEL_AXIS = "wheel"
WHEEL_NODE_ID = 3
RUNNING_MODES = ("running",)


def wheel_axis(ds: DrivesState, node_id: int = WHEEL_NODE_ID) -> AxisState | None:
    """The wheel axis of a drives state: by name, else by CANopen node id."""
    for a in ds.axes:
        if a.name == WHEEL_AXIS:
            return a
    for a in ds.axes:
        if a.node_id == node_id:
            return a
    return None


@dataclass
class HapticsRunner:
    """The node's numeric part, without Zenoh: feed it the newest feedback each tick, get the torque message."""

    params: HapticsParams
    ramp_rate: float = 40.0  # [N·m/s] torque ramp to 0 on stale feedback (8 N·m in 0.2 s)
    state: ctl.ControllerState | None = None
    torque: float = 0.0
    ticks: int = 0
    stale_ticks: int = 0
    feedback_stale: bool = True
    vehicle_stale: bool = True
    reason: str = "no wheel feedback yet"
    step_us: float = 0.0
    max_step_us: float = 0.0
    _last: ctl.Output | None = field(default=None, repr=False)

    def tick(self, axis: AxisState | None, axis_fresh: bool, vehicle: VehicleState | None,
             vehicle_fresh: bool, t: float) -> HapticsTorque:
        self.ticks += 1
        self.vehicle_stale = not (vehicle is not None and vehicle_fresh)
        m, v = (vehicle.aligning_torque, vehicle.speed) if vehicle is not None and vehicle_fresh else (0.0, 0.0)
        usable = axis is not None and axis_fresh and not axis.fault
        if not usable:
            if not axis_fresh:
                self.reason = "wheel feedback stale"
            elif axis is None:
                self.reason = "no wheel axis in drives/state"
            else:
                self.reason = f"wheel axis fault: {axis.fault}"
            self.feedback_stale = True
            self.stale_ticks += 1
            self.state = None
            d = self.ramp_rate * self.params.controller.dt
            self.torque = max(self.torque - d, 0.0) if self.torque > 0 else min(self.torque + d, 0.0)
            return HapticsTorque(t=t, torque=self.torque, injected_damping=0.0)
        assert axis is not None
        self.feedback_stale = False
        self.reason = ""
        if self.state is None:
            self.state = ctl.initial_state(self.params, axis.position, 0.0, torque=self.torque)
        t0 = time.perf_counter()
        self.state, out = ctl.step(self.state, axis.position, axis.velocity, m, v, self.params)
        us = (time.perf_counter() - t0) * 1e6
        self.step_us = us
        self.max_step_us = max(self.max_step_us, us)
        self._last = out
        self.torque = out.torque
        return HapticsTorque(t=t, torque=out.torque, injected_damping=out.injected_damping)

    def figures(self) -> dict[str, float | int | str | bool]:
        po = self.state.po if self.state is not None else None
        return {
            "feedback_stale": self.feedback_stale,
            "vehicle_stale": self.vehicle_stale,
            "stale_reason": self.reason,
            "stale_ticks": self.stale_ticks,
            "torque_nm": round(self.torque, 4),
            "energy_j": po.energy if po is not None else 0.0,
            "min_energy_j": po.min_energy if po is not None else 0.0,
            "injected_damping": po.alpha if po is not None else 0.0,
            "dissipated_j": po.dissipated if po is not None else 0.0,
            "passivity_active_ticks": po.active if po is not None else 0,
            "saturated": bool(self._last.saturated) if self._last is not None else False,
            "step_us": round(self.step_us, 2),
            "max_step_us": round(self.max_step_us, 2),
        }


def run_node(node: Node, runner: HapticsRunner, rate_hz: float = 1000.0, stale_s: float = 0.02,
             vehicle_stale_s: float = 0.1) -> int:
    """Loop until ``node.stop_event``: newest feedback → controller → haptics/torque, every tick."""
    drives = node.latest(node.keys.drives_state, DrivesState)
    vehicle = node.latest(node.keys.vehicle_state, VehicleState)
    pub = node.publisher(node.keys.haptics_torque, HapticsTorque)
    loop = node.loop = RateLoop(rate_hz)
    node.status_extra = runner.figures
    node.ready()
    was_stale = True
    while not node.stop_event.is_set():
        k = loop.wait()
        ds = drives.get()
        vs = vehicle.get()
        axis = wheel_axis(ds) if ds is not None else None
        fresh = ds is not None and drives.age_s() <= stale_s and ds.mode in RUNNING_MODES
        msg = runner.tick(axis, fresh, vs, vs is not None and vehicle.age_s() <= vehicle_stale_s,
                          ds.t if ds is not None else k / rate_hz)
        if runner.feedback_stale != was_stale:
            was_stale = runner.feedback_stale
            if was_stale:
                node.log.warning("%s: torque ramps to 0", runner.reason)
            else:
                node.log.info("wheel feedback fresh: rendering the linkage")
        pub.put(msg)
    return 0
