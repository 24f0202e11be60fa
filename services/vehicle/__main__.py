"""``minisim-vehicle`` / ``python -m services.vehicle``: the vehicle dynamics node (1 kHz master clock)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from services.common import rates
from services.common.bus import Node, query_one
from services.common.cli import (
    Parser,
    UsageError,
    add_bus_arguments,
    add_realtime_argument,
    non_negative_float,
    positive_float,
    rate_hz,
    run_service,
)
from services.common.keys import WORLD_ROAD
from services.common.messages import RoadGeometry
from services.vehicle.model import load_vehicle_params
from services.vehicle.node import VehicleRunner, run_node


def _spawn(text: str) -> tuple[float, float, float]:
    try:
        x, y, yaw_deg = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,YAW_DEG (m, m, degrees), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw_deg)):
        raise argparse.ArgumentTypeError(f"spawn values must be finite, got {text!r}")
    return x, y, math.radians(yaw_deg)


def parser(prog: str = "minisim-vehicle") -> Parser:
    p = Parser(prog=prog, description="Vehicle dynamics node: driver/input → vehicle/state "
                                      "(integrates at 1 kHz, publishes at 250 Hz).")
    p.add_argument("--params", default=None, metavar="FILE.toml", help="vehicle parameters (config/vehicle.toml)")
    p.add_argument("--transmission", choices=("automatic", "manual"), default="automatic")
    p.add_argument("--spawn", type=_spawn, default=None, metavar="X,Y,YAW_DEG",
                   help="initial pose in the world frame: metres, metres, degrees counter-clockwise from east "
                   "(default: the traffic scenario's spawn from minisim/world/road, else 0,0,0)")
    p.add_argument("--road-timeout", type=positive_float, default=3.0, metavar="S",
                   help="wait up to S s for the traffic service's road (3)")
    p.add_argument("--initial-speed", type=non_negative_float, default=0.0, metavar="MPS")
    p.add_argument("--rate", type=rate_hz, default=rates.VEHICLE_HZ, metavar="HZ",
                   help=f"integration rate ({rates.VEHICLE_HZ:g})")
    p.add_argument("--publish-rate", type=rate_hz, default=rates.VEHICLE_PUBLISH_HZ, metavar="HZ",
                   help="loop and vehicle/state rate, a divisor of --rate: the loop integrates rate/publish-rate "
                        f"steps per wake-up ({rates.VEHICLE_PUBLISH_HZ:g})")
    add_realtime_argument(p)
    p.add_argument("--stale", type=positive_float, default=0.1, metavar="S",
                   help="driver input older than S s is stale")
    add_bus_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    def body(args: argparse.Namespace, node: Node) -> int:
        if not (args.rate > 0 and args.initial_speed >= 0 and args.stale > 0):
            raise UsageError("--rate and --stale must be positive and --initial-speed >= 0")
        every = args.rate / args.publish_rate if args.publish_rate > 0 else 0.0
        if every < 1 or abs(every - round(every)) > 1e-9:
            raise UsageError(f"--publish-rate must divide --rate ({args.rate:g} Hz), got {args.publish_rate:g}")
        runner = VehicleRunner(load_vehicle_params(args.params), dt=1.0 / args.rate,
                               automatic=args.transmission == "automatic")
        node.params["vehicle"] = runner.params
        if args.spawn is not None:
            x, y, yaw = args.spawn
        else:
            road = query_one(node.session, WORLD_ROAD, RoadGeometry, args.road_timeout)
            if road is not None:
                x, y, yaw = road.spawn_x, road.spawn_y, road.spawn_yaw
                node.log.info("spawn from scenario %s: lane %s at (%.1f, %.1f)", road.scenario, road.spawn_lane, x, y)
            else:
                x, y, yaw = 0.0, 0.0, 0.0
                node.log.info("no traffic road answered within %.1f s: spawn at the origin", args.road_timeout)
        runner.reset(x, y, yaw, speed=args.initial_speed)
        return run_node(node, runner, args.publish_rate, args.stale, steps_per_tick=round(every),
                        realtime=args.realtime)

    return run_service("minisim-vehicle", "vehicle", parser(), argv, body)


if __name__ == "__main__":
    sys.exit(main())
