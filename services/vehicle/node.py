"""The vehicle node: the cabin's master clock. A loop at the publication rate (250 Hz) integrates the model
``steps_per_tick`` times (1 ms steps) with the newest driver input and publishes ``vehicle/state``.

* Simulated time is the loop's tick index × steps_per_tick × dt, so it stays locked to the wall clock; ticks the
  loop had to skip (overruns, see services.common.loop) are stepped with the same input before the next
  publication, up to ``MAX_CATCH_UP`` steps.
* A driver input older than ``--stale`` seconds is held (the last one keeps acting) and reported in the status
  (``input_stale``), as a real cabin would keep its pedals where they are when the acquisition board goes silent.
* The start button (``DriverInput.buttons`` bit 1) restarts a stalled engine.
"""

from __future__ import annotations

from services.common import rates
from services.common.bus import Node
from services.common.loop import RateLoop, go_realtime
from services.common.messages import DriverInput, VehicleState
from services.vehicle.runner import MAX_CATCH_UP, START_BUTTON, VehicleRunner, to_message


def run_node(node: Node, runner: VehicleRunner, rate_hz: float, stale_s: float, steps_per_tick: int = 1,
             realtime: int = 0) -> int:
    """Loop at ``rate_hz`` (the publication rate), ``steps_per_tick`` integration steps per tick; ``realtime`` > 0:
    the process at that SCHED_FIFO priority."""
    inputs = node.latest(node.keys.driver_input, DriverInput)
    pub = node.publisher(node.keys.vehicle_state, VehicleState, nominal_hz=rate_hz)
    loop = node.loop = RateLoop(rate_hz, phase_s=rates.VEHICLE_PHASE_S)
    stale = {"stale": True, "stale_events": 0}

    def figures() -> dict[str, float | int | str | bool]:
        s = runner.state
        return {"t_s": round(runner.t, 3), "steps": runner.steps, "input_stale": bool(stale["stale"]),
                "input_stale_events": int(stale["stale_events"]), "automatic": runner.automatic,
                "stalled": bool(getattr(s, "stalled", False))}

    node.status_extra = figures
    node.ready()
    go_realtime(realtime, node.log)
    last_tick = -1
    while not node.stop_event.is_set():
        k = loop.wait()
        n = min((k - last_tick) * steps_per_tick, MAX_CATCH_UP) if last_tick >= 0 else steps_per_tick
        last_tick = k
        u = inputs.get()
        is_stale = inputs.age_s() > stale_s
        if is_stale and not stale["stale"]:
            stale["stale_events"] = int(stale["stale_events"]) + 1
            node.log.warning("driver input stale (older than %.2f s): holding the last one", stale_s)
        stale["stale"] = is_stale
        pub.put(runner.advance(u, n))
    return 0


__all__ = ['MAX_CATCH_UP', 'START_BUTTON', 'VehicleRunner', 'run_node', 'to_message']
