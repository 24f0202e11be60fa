"""The traffic node: one SUMO world (libsumo, in this process), paced at 100 Hz, egos from the cabins.

Each tick: every cabin's newest ``vehicle/state`` places its ego (``World.set_ego``: CG pose → front bumper and
navigational angle, ``moveToXY(keepRoute=2)``); an ego whose state is older than ``--stale`` seconds is held where
it is (speed 0) and flagged in the status; then one ``simulationStep`` and ``world/traffic`` is published. The
road (lane centre lines, widths, the spawn pose) answers the ``world/road`` queryable.
"""

from __future__ import annotations

import time
from typing import Any

import zenoh

from services.common import messages
from services.common.bus import Node
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC, CabinKeys
from services.common.loop import RateLoop
from services.common.messages import VehicleState, WorldTraffic
from services.traffic.convert import road_message, traffic_message
from services.traffic.coupling import Pose


def run_node(node: Node, world: Any, cabins: list[str], scenario: str, rate_hz: float, stale_s: float) -> int:
    road = messages.encode(road_message(world.road(), scenario))

    def on_road(query: zenoh.Query) -> None:
        try:
            query.reply(WORLD_ROAD, road, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:  # never raise into Zenoh's thread
            node.last_error = f"road reply failed: {exc}"

    queryable = node.session.declare_queryable(WORLD_ROAD, on_road)
    boxes = {c: node.latest(CabinKeys(c).vehicle_state, VehicleState) for c in cabins}
    held: dict[str, VehicleState | None] = dict.fromkeys(cabins)
    stale = dict.fromkeys(cabins, True)
    pub = node.publisher(WORLD_TRAFFIC, WorldTraffic, nominal_hz=rate_hz)
    loop = node.loop = RateLoop(rate_hz)
    timing = {"step_ms": 0.0, "max_step_ms": 0.0}

    def figures() -> dict[str, float | int | str | bool]:
        out: dict[str, float | int | str | bool] = {"scenario": scenario, "sumo_errors": int(world.errors),
                                                    "step_ms": round(timing["step_ms"], 3),
                                                    "max_step_ms": round(timing["max_step_ms"], 3),
                                                    "step_errors": int(timing.get("step_errors", 0))}
        for c in cabins:
            out[f"ego_{c}_stale"] = bool(stale[c])
        return out

    node.status_extra = figures
    node.ready()
    try:
        while not node.stop_event.is_set():
            loop.wait()
            t0 = time.perf_counter()
            for c, box in boxes.items():
                vs = box.get()
                fresh = vs is not None and box.age_s() <= stale_s
                if fresh and vs is not None:
                    held[c] = vs
                    world.set_ego(c, Pose(vs.x, vs.y, vs.yaw), vs.speed)
                elif held[c] is not None:
                    h = held[c]
                    assert h is not None
                    world.set_ego(c, Pose(h.x, h.y, h.yaw), 0.0)   # stale: held where it is
                if stale[c] and fresh:
                    node.log.info("ego of %s is driven by its vehicle", c)
                elif fresh is False and not stale[c]:
                    node.log.warning("vehicle state of %s is stale: ego held in place", c)
                stale[c] = not fresh
            try:
                snap = world.step()
                pub.put(traffic_message(snap))
            except Exception as exc:  # one bad step must not stop the world: count it, say it once, go on
                timing["step_errors"] = timing.get("step_errors", 0) + 1
                if timing["step_errors"] == 1:
                    node.log.exception("traffic step failed (counted in status; the world goes on)")
                node.last_error = f"step failed: {type(exc).__name__}: {exc}"
                continue
            ms = (time.perf_counter() - t0) * 1000
            timing["step_ms"] = ms
            timing["max_step_ms"] = max(timing["max_step_ms"], ms)
    finally:
        queryable.undeclare()
    return 0
