"""``minisim replay``: republish a recording with its original timing."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh
from rich.progress import Progress

from services.common import keys
from services.common.bus import Node, publisher_matched
from services.common.cli import (
    Parser,
    UsageError,
    add_bus_arguments,
    bus_options,
    key_expr,
    parse,
    positive_float,
    run_cli,
    setup_logging,
    stop_on_signals,
)
from services.common.loop import SystemClock
from services.common.record import MCAP_MAGIC, read_messages


def replay_parser(prog: str = "minisim replay") -> Parser:
    p = Parser(prog=prog, description="Republish an MCAP recording on the bus with its original timing.")
    p.add_argument("input", metavar="IN.mcap")
    p.add_argument("--speed", type=positive_float, default=1.0, metavar="X", help="time scale: 2 = twice as fast (1)")
    p.add_argument("--keys", type=key_expr, default=keys.ALL, help=f"only keys matching this expression ({keys.ALL})")
    p.add_argument("--wait-subscribers", type=positive_float, default=2.0, metavar="S",
                   help="wait up to S seconds for a subscriber before starting (2)")
    add_bus_arguments(p)
    return p


def replay_main(argv: Sequence[str] | None = None, prog: str = "minisim replay") -> int:
    args = parse(replay_parser(prog), argv)

    def body() -> int:
        if not args.speed > 0:
            raise UsageError(f"--speed must be positive, got {args.speed}")
        src = Path(args.input)
        with src.open("rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise UsageError(f"{src} is not an MCAP file (no MCAP magic)")
        try:
            selector = zenoh.KeyExpr(args.keys)
        except Exception as exc:
            raise UsageError(f"invalid key expression {args.keys!r}: {exc}") from None
        records = [r for r in read_messages(src) if selector.intersects(zenoh.KeyExpr(r.topic))]
        # the road was a queryable's answer: it is served again as one, not published as a stream
        roads = [r for r in records if r.topic == keys.WORLD_ROAD]
        records = [r for r in records if r.topic != keys.WORLD_ROAD]
        setup_logging()
        node = Node("replay", bus_options(args))
        stop_on_signals(node.stop_event)
        if roads:
            road = roads[-1].data

            def on_road(query: zenoh.Query) -> None:
                query.reply(keys.WORLD_ROAD, road, encoding=zenoh.Encoding.APPLICATION_JSON)

            node.session.declare_queryable(keys.WORLD_ROAD, on_road)
        pubs: dict[str, zenoh.Publisher] = {}
        sent = 0
        node.status_extra = lambda: {"sent": sent, "total": len(records)}
        try:
            for r in records:
                if r.topic not in pubs:
                    enc = zenoh.Encoding.APPLICATION_JSON if r.message_encoding == "json" else None
                    pubs[r.topic] = node.session.declare_publisher(
                        r.topic, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)
            node.ready()
            if pubs and args.wait_subscribers > 0:
                _wait_matching(list(pubs.values()), args.wait_subscribers, node)
            clock = SystemClock(spin_us=50)
            if records:
                t_first = records[0].log_time
                start = clock.now_ns()
                with Progress(disable=not sys.stdout.isatty()) as progress:
                    task = progress.add_task(f"replaying {src.name}", total=len(records))
                    for r in records:
                        if node.stop_event.is_set():
                            break
                        clock.sleep_until_ns(start + int((r.log_time - t_first) / args.speed))
                        pubs[r.topic].put(r.data)
                        sent += 1
                        if sent % 256 == 0:
                            progress.update(task, completed=sent)
                    progress.update(task, completed=sent)
        finally:
            node.close()
        print(f"replayed {sent} of {len(records)} messages on {len(pubs)} keys")
        return 0

    return run_cli(prog, body)


def _wait_matching(pubs: list[zenoh.Publisher], timeout: float, node: Node) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not node.stop_event.is_set():
        if any(publisher_matched(p) for p in pubs):
            return
        node.stop_event.wait(0.02)
