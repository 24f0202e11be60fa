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

from services.common import rates
from services.common.bus import Node
from services.common.keys import WORLD_TRAFFIC
from services.common.loop import RateLoop
from services.common.messages import DriverInput, PlatformSetpoint, VehicleState, WorldTraffic
from services.driver.runner import DriverRunner


def run_node(node: Node, runner: DriverRunner, rate_hz: float) -> int:
    vehicle = node.latest(node.keys.vehicle_state, VehicleState)
    traffic = node.latest(WORLD_TRAFFIC, WorldTraffic)
    cues = node.latest(node.keys.platform_setpoint, PlatformSetpoint) if runner.params.perception_coupling else None
    pub = node.publisher(node.keys.driver_input, DriverInput, nominal_hz=rate_hz)
    loop = node.loop = RateLoop(rate_hz, phase_s=rates.DRIVER_PHASE_S)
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


__all__ = ['DriverRunner', 'run_node']
