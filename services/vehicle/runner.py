"""The vehicle node's numeric part (no Zenoh): driver controls in, ``vehicle/state`` messages out; the node
(node.py) and ``minisim cosim`` step it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.common.messages import DriverInput, VehicleState
from services.vehicle import model

MAX_CATCH_UP = 20
START_BUTTON = 1 << 1


@dataclass
class VehicleRunner:
    """The node's numeric part (no Zenoh): controls in, VehicleState messages out."""

    params: Any
    dt: float = 0.001
    automatic: bool = True
    state: Any = None
    t: float = 0.0
    steps: int = 0

    def reset(self, x: float, y: float, yaw: float, speed: float = 0.0) -> None:
        self.state = model.initial_state(self.params, x=x, y=y, yaw=yaw, speed=speed, automatic=self.automatic)

    def advance(self, u: DriverInput | None, n: int = 1) -> VehicleState:
        c = (model.Controls(u.throttle, u.brake, u.clutch, u.gear, u.steer, bool(u.buttons & START_BUTTON))
             if u is not None else model.Controls(0.0, 0.0, 0.0, 0, 0.0))
        if self.automatic and u is None:
            c = c._replace(brake=0.0)
        n = max(1, n)
        self.state, out = model.advance(self.state, c, self.params, self.dt, n, automatic=self.automatic)
        for _ in range(n):  # the clock summed step by step, as the messages always carried it
            self.t += self.dt
        self.steps += n
        msg = to_message(out, self.t)
        if u is not None:
            msg.input_stamp_ns = u.stamp_ns
        return msg


def to_message(o: Any, t: float) -> VehicleState:
    return VehicleState(
        t=t, x=o.x, y=o.y, z=o.z, yaw=o.yaw, pitch=o.pitch, roll=o.roll, vx=o.vx, vy=o.vy, yaw_rate=o.yaw_rate,
        pitch_rate=o.pitch_rate, roll_rate=o.roll_rate, ax=o.ax, ay=o.ay, speed=max(o.speed, 0.0),
        head_specific_force=list(o.head_specific_force), head_angular_velocity=list(o.head_angular_velocity),
        engine_rpm=max(o.engine_rpm, 0.0), gear=o.gear, clutch_state=o.clutch_state, stalled=o.stalled,
        wheel_speeds=list(o.wheel_speeds), aligning_torque=o.aligning_torque, steer=o.steer,
        road_wheel_angle=o.road_wheel_angle,
    )
