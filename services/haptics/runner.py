"""The haptics node's numeric part (no Zenoh): wheel feedback and vehicle state in, ``haptics/torque`` out;
the node (node.py) and ``minisim cosim`` step it."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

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
        self.state, out = ctl.step(self.state, ctl.HapticsInput(axis.position, axis.velocity, m, v), self.params)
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
