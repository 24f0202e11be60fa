"""The seat node: vehicle state (and the rail's setpoint) in, seat setpoint out, one seat step per new sample.

Event-driven like the cueing node (DESIGN.md, Timing): the newest ``vehicle/state`` wins (RingChannel(1)); each
new sample steps the seat cueing as many times as simulated time advanced (at most MAX_CATCH_UP), then publishes
``seat/setpoint``. The input is the specific force at the driver's head, x component (``head_specific_force[0]``,
as for the rail); the newest ``cueing/platform_setpoint`` gives the rail's acceleration for the combined cue of
Fig. 16 (0 when none arrived, it is older than ``stale_s``, or the condition has the rail off).

Status (``minisim status``): part, condition, the washout gain, running maxima of |angle| and |rate|, the running
RMS of the combined cue's error against the car (rms_bust_accel_error_mps2), held non-finite inputs, envelope
interventions.
"""

from __future__ import annotations

import threading

from services.common.bus import Node
from services.common.loop import go_realtime
from services.common.messages import PlatformSetpoint, SeatSetpoint, VehicleState
from services.seat.runner import MAX_CATCH_UP, SeatRunner


def run_node(node: Node, runner: SeatRunner, stale_s: float = 0.5, realtime: int = 0) -> int:
    """Loop until ``node.stop_event``: wait for a new vehicle state, step, publish."""
    wake = threading.Event()
    inbox = node.latest(node.keys.vehicle_state, VehicleState, wake=wake)
    rail = node.latest(node.keys.platform_setpoint, PlatformSetpoint)
    pub = node.publisher(node.keys.seat_setpoint, SeatSetpoint, nominal_hz=1.0 / runner.dt)   # as cueing's
    node.status_extra = runner.figures
    node.ready()
    go_realtime(realtime, node.log)    # this thread computes and publishes each setpoint
    last_count = 0
    while not node.stop_event.is_set():
        vs = inbox.wait_newer(wake, last_count, stale_s)
        if vs is None:
            continue
        last_count = inbox.count
        sp_rail = rail.get()
        fresh = sp_rail is not None and rail.age_s() <= stale_s
        a_p, tilt, tilt_rate = ((sp_rail.acceleration, sp_rail.tilt, sp_rail.tilt_rate) if fresh and sp_rail
                                else (0.0, 0.0, 0.0))
        try:
            sp = runner.feed(vs.t, vs.head_specific_force[0], a_p, tilt, tilt_rate)
        except Exception as exc:        # one sample the core cannot take must not stop the node
            if inbox.reject(f"seat step failed: {type(exc).__name__}: {exc}"):
                node.log.warning("dropping a vehicle/state the seat cannot step: %s: %s", type(exc).__name__, exc)
            continue
        if sp is not None:
            sp.input_stamp_ns = vs.input_stamp_ns
            pub.put(sp)
    return 0


__all__ = ['MAX_CATCH_UP', 'SeatRunner', 'run_node']
