"""``minisim-seat`` / ``python -m services.seat``: the seat cueing node."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from services.common import rates
from services.common.bus import Node
from services.common.cli import Parser, add_bus_arguments, add_realtime_argument, positive_float, run_service
from services.common.params import ConfigError
from services.cueing.base import load_conditions
from services.seat import cueing as seat
from services.seat.bust import PARTS
from services.seat.node import SeatRunner, run_node


def _condition(value: str) -> str:
    try:
        known = load_conditions()
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if value not in known:
        raise argparse.ArgumentTypeError(f"unknown condition {value!r} (known: {', '.join(known)})")
    return value


def parser(prog: str = "minisim-seat") -> Parser:
    p = Parser(prog=prog, description="Seat cueing node: vehicle/state (+ cueing/platform_setpoint) → seat/setpoint.")
    p.add_argument("--condition", type=_condition, default=None,
                   help="condition of config/conditions.toml (W-On, L-On, S-On move the seat; default: full)")
    p.add_argument("--part", choices=PARTS, default="seat",
                   help="what the actuator tilts (the paper's manual switch): the whole seat or its back")
    p.add_argument("--rate", type=positive_float, default=rates.SEAT_HZ, metavar="HZ",
                   help=f"seat cueing rate ({rates.SEAT_HZ:g}, vehicle/state's)")
    add_realtime_argument(p, "the seat's thread")
    p.add_argument("--config", default=None, metavar="FILE.toml", help="seat configuration (default config/seat.toml)")
    add_bus_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    def body(args: argparse.Namespace, node: Node) -> int:
        p = seat.params_for(args.part, args.condition, 1.0 / args.rate, seat_config=args.config)
        node.params["seat"] = p
        return run_node(node, SeatRunner(p, args.condition or "full"), realtime=args.realtime)

    return run_service("minisim-seat", "seat", parser(), argv, body)


if __name__ == "__main__":
    sys.exit(main())
