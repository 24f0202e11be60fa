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

from services.common.bus import Node
from services.common.loop import RateLoop
from services.common.messages import DrivesState, HapticsTorque, VehicleState
from services.haptics.runner import RUNNING_MODES, WHEEL_AXIS, WHEEL_NODE_ID, HapticsRunner, wheel_axis


def run_node(node: Node, runner: HapticsRunner, rate_hz: float = 1000.0, stale_s: float = 0.02,
             vehicle_stale_s: float = 0.1) -> int:
    """Loop until ``node.stop_event``: newest feedback → controller → haptics/torque, every tick."""
    drives = node.latest(node.keys.drives_state, DrivesState)
    vehicle = node.latest(node.keys.vehicle_state, VehicleState)
    pub = node.publisher(node.keys.haptics_torque, HapticsTorque, nominal_hz=rate_hz)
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
        if vs is not None:
            msg.input_stamp_ns = vs.input_stamp_ns
        pub.put(msg)
    return 0


__all__ = ['RUNNING_MODES', 'WHEEL_AXIS', 'WHEEL_NODE_ID', 'HapticsRunner', 'run_node', 'wheel_axis']
