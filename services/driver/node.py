"""The driver node: observes the cabin's vehicle and the traffic world, publishes ``driver/input``.

Sources: ``auto`` (the car-following + lane-keeping model of services.driver.models with a profile) or
``replay:FILE`` (inputs from a CSV with columns t, throttle, brake, clutch, gear, steer, played on the vehicle's
simulation time). The leader's gap and speed come from ``world/traffic`` (this cabin's ego entry); without
traffic the driver drives the free road at its desired speed.

Perception coupling (``--perception-coupling``): the driver's acceleration estimate blends the visual signal
(the vehicle's acceleration) with the vestibular one — the otolith response to the specific force the platform
actually produces (``cueing/platform_setpoint``: a + g·sin(tilt)), divided by the otolith's static gain so that
both are in m/s². It is a model of the driver, not a finding (services/driver/models.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from services.common.bus import Node
from services.common.keys import WORLD_TRAFFIC
from services.common.loop import RateLoop
from services.common.messages import DriverInput, PlatformSetpoint, VehicleState, WorldTraffic
from services.common.physics import G
from services.cueing.vestibular import Vestibular
from services.driver import models


@dataclass
class DriverRunner:
    """The node's numeric part: observations in, DriverInput out."""

    params: models.DriverParams
    dt: float
    manual: bool = False
    seed: int = 0
    replay: models.ReplayDriver | None = None
    cabin: str = "cab0"
    lane: Any = None
    state: Any = None
    steps: int = 0
    _ves: Vestibular | None = None
    _zv: tuple[float, ...] = field(default_factory=tuple)
    vestibular_accel: float | None = None

    def __post_init__(self) -> None:
        self.state = models.initial_state(self.params, self.seed, manual=self.manual)
        self._ves = Vestibular.at(self.dt)
        self._zv = self._ves.otolith_state()

    def feel(self, sp: PlatformSetpoint | None) -> None:
        """Update the vestibular estimate from the platform's commanded motion (perception coupling)."""
        if sp is None or self._ves is None:
            return
        f = sp.acceleration + G * math.sin(sp.tilt)
        y, self._zv = self._ves.step_force(self._zv, f)
        self.vestibular_accel = y / self._ves.params.otolith.K

    def command(self, vs: VehicleState, traffic: WorldTraffic | None) -> DriverInput:
        if self.replay is not None:
            c = self.replay(vs.t)
            return DriverInput(t=vs.t, throttle=c.throttle, brake=c.brake, clutch=c.clutch, gear=c.gear,
                               steer=c.steer, source="replay")
        gap = lead_speed = None
        if traffic is not None:
            ego = next((e for e in traffic.egos if e.cabin == self.cabin), None)
            if ego is not None and ego.leader_id and ego.gap is not None:
                gap = ego.gap
                lead = next((v for v in traffic.vehicles if v.id == ego.leader_id), None)
                lead_speed = lead.speed if lead is not None else None
        obs = models.Observation(t=vs.t, speed=vs.speed, accel=vs.ax, gap=gap, lead_speed=lead_speed, x=vs.x,
                                 y=vs.y, yaw=vs.yaw, engine_rpm=vs.engine_rpm, gear=vs.gear,
                                 vestibular_accel=self.vestibular_accel)
        self.state, c = models.step(self.state, obs, self.params, self.dt, self.lane)
        self.steps += 1
        return DriverInput(t=vs.t, throttle=c.throttle, brake=c.brake, clutch=c.clutch, gear=c.gear, steer=c.steer,
                           source="auto")


def run_node(node: Node, runner: DriverRunner, rate_hz: float) -> int:
    vehicle = node.latest(node.keys.vehicle_state, VehicleState)
    traffic = node.latest(WORLD_TRAFFIC, WorldTraffic)
    cues = node.latest(node.keys.platform_setpoint, PlatformSetpoint) if runner.params.perception_coupling else None
    pub = node.publisher(node.keys.driver_input, DriverInput)
    loop = node.loop = RateLoop(rate_hz)
    node.status_extra = lambda: {"steps": runner.steps, "source": "replay" if runner.replay else "auto",
                                 "has_traffic": traffic.count > 0, "has_vehicle": vehicle.count > 0}
    node.ready()
    while not node.stop_event.is_set():
        loop.wait()
        vs = vehicle.get()
        if cues is not None:
            runner.feel(cues.get())
        if vs is None:
            continue  # nothing to drive yet
        pub.put(runner.command(vs, traffic.get()))
    return 0
