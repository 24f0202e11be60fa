"""The haptic wheel loop beside the CAN master (``minisim-gateway-can --haptics``, the default of ``minisim up``).

A force-feedback wheel's controller closes its loop next to the motor, not across a network: here the bilateral
controller of :mod:`services.haptics.controller` runs in the gateway's SYNC loop. Each SYNC it takes the wheel
axis's newest Kalman-filtered angle and velocity (the feedback of the previous SYNC) and the newest
``vehicle/state`` (aligning moment, speed), steps the controller over one SYNC period in steps of its own period
(1 ms: two per SYNC at 500 Hz, the angle advanced by the velocity for the later ones), and the torque goes into
this SYNC's RPDO. No transport inside the loop, so the passivity observer watches the loop it guards; across two
processes over Zenoh the loop carried both hops' latency, which the observer cannot see.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import msgspec

from services.common.messages import AxisState, HapticsTorque, VehicleState
from services.haptics.runner import RUNNING_MODES, WHEEL_AXIS, HapticsRunner

MAX_FEEDBACK_LAG = 2
"""[SYNC cycles] older wheel feedback is stale: the torque ramps to 0 (as the node's 20 ms at 1 kHz)."""


class GatewayView(Protocol):
    """What the loop reads of the gateway (``services.gateway_can.gateway.Gateway`` has it)."""

    mode: str

    def axis_state(self, name: str) -> AxisState | None: ...

    def feedback_lag(self, name: str) -> int: ...


@dataclasses.dataclass
class WheelLoop:
    runner: HapticsRunner
    sync_hz: float
    count: int = 0
    last: HapticsTorque | None = None

    @property
    def steps(self) -> int:
        """Controller steps per SYNC period (at least one)."""
        return max(1, round(1.0 / (self.runner.params.controller.dt * self.sync_hz)))

    def cycle(self, gw: GatewayView, vehicle: VehicleState | None, vehicle_fresh: bool,
              t: float) -> tuple[int, float, float | None, float]:
        """This SYNC's wheel torque, as :meth:`Gateway.step` takes a setpoint: (count, t, torque, 0)."""
        axis = gw.axis_state(WHEEL_AXIS)
        lag = gw.feedback_lag(WHEEL_AXIS)
        fresh = axis is not None and 0 <= lag <= MAX_FEEDBACK_LAG and gw.mode in RUNNING_MODES
        dt = self.runner.params.controller.dt
        msg = None
        for i in range(self.steps):
            a = axis
            if a is not None and i > 0:
                a = msgspec.structs.replace(a, position=a.position + a.velocity * dt * i)
            msg = self.runner.tick(a, fresh, vehicle, vehicle_fresh, t + i * dt)
        assert msg is not None
        if vehicle is not None:
            msg.input_stamp_ns = vehicle.input_stamp_ns
        self.last = msg
        self.count += 1
        return (self.count, t, msg.torque, 0.0)
