"""The traffic world's snapshots and road as bus messages (no Zenoh: the node and ``minisim cosim`` use them)."""

from __future__ import annotations

import math
from typing import Any

from services.common.messages import EgoHeadway, LaneShape, RoadGeometry, TrafficVehicle, WorldTraffic


def road_message(road: Any, scenario: str) -> RoadGeometry:
    return RoadGeometry(
        scenario=scenario,
        lanes=[LaneShape(id=ln.id, width=ln.width, xs=[p[0] for p in ln.shape], ys=[p[1] for p in ln.shape])
               for ln in road.lanes],
        spawn_lane=road.spawn_lane, spawn_x=road.spawn.x, spawn_y=road.spawn.y, spawn_yaw=road.spawn.yaw,
    )


def _finite(v: float | None) -> float | None:
    """A quantity that SUMO left undefined (inf/NaN) is published as null, never as an invalid message."""
    return v if v is not None and math.isfinite(v) else None


def traffic_message(snap: Any) -> WorldTraffic:
    return WorldTraffic(
        t=snap.t,
        vehicles=[TrafficVehicle(id=v.id, type=v.type, x=v.x, y=v.y, z=v.z, yaw=v.yaw, speed=v.speed,
                                 acceleration=v.accel, length=v.length, width=v.width, lane=v.lane,
                                 brake_light=v.brake_light) for v in snap.vehicles],
        egos=[EgoHeadway(cabin=e.cabin, vehicle_id=e.vehicle_id, leader_id=e.leader_id, gap=_finite(e.gap),
                         time_headway=_finite(e.time_headway), ttc=_finite(e.ttc)) for e in snap.egos],
        collisions=snap.collisions,
    )
