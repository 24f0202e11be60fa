"""``minisim record`` and ``minisim recover``: MCAP recordings of the bus."""

from __future__ import annotations

import logging
import socket
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh
from rich.console import Console
from rich.table import Table

from services.common import foxglove, keys
from services.common.build import build_info
from services.common.bus import Node, query_one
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
from services.common.messages import RoadGeometry, encode
from services.common.record import MCAP_MAGIC, McapSink, Recorder, recover


def record_parser(prog: str = "minisim record") -> Parser:
    p = Parser(prog=prog, description="Record bus traffic into an MCAP file (one channel per key).")
    p.add_argument("output", metavar="OUT.mcap", help="file to write (replaced if it exists)")
    p.add_argument("--keys", type=key_expr, default=keys.ALL, help=f"key expression to record (default: {keys.ALL})")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--flush", type=positive_float, default=0.25, metavar="S",
                   help="close and flush a chunk at least every S seconds: what a SIGKILL can lose (0.25)")
    p.add_argument("--name", default="recorder", help="service name for liveliness/status (recorder)")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                   help="add to the recording's 'minisim' metadata (scenario, condition, algorithm, …; repeatable)")
    p.add_argument("--attach", action="append", default=[], metavar="PATH",
                   help="attach this file, or every file in this folder, to the recording when it is finished (read "
                        "then: files a run writes can be attached; a missing one is logged and skipped; repeatable)")
    p.add_argument("--no-viz", action="store_true",
                   help="do not write the derived Foxglove channels (viz/<cabin>/tf, viz/world/scene, viz/log)")
    p.add_argument("--quiet", "-q", action="store_true", help="do not print the per-channel counts")
    add_bus_arguments(p)
    return p


def record_main(argv: Sequence[str] | None = None, prog: str = "minisim record") -> int:
    args = parse(record_parser(prog), argv)

    def body() -> int:
        if args.duration is not None and not args.duration > 0:
            raise UsageError(f"--duration must be positive, got {args.duration}")
        if not 0 < args.flush <= 10:
            raise UsageError(f"--flush must be in (0, 10] s, got {args.flush}")
        out = Path(args.output)
        if not out.parent.is_dir():
            raise UsageError(f"cannot write {out}: folder {out.parent} does not exist")
        if out.is_dir():
            raise UsageError(f"cannot write {out}: it is a folder")
        setup_logging()
        opts = bus_options(args)
        node = Node(args.name, opts)
        try:
            fh = out.open("wb")
        except OSError as exc:
            node.close()
            raise UsageError(f"cannot write {out}: {exc.strerror}") from None
        extra: dict[str, str] = {}
        for kv in args.meta:
            k, sep, v = kv.partition("=")
            if not sep or not k:
                raise UsageError(f"--meta expects KEY=VALUE, got {kv!r}")
            extra[k] = v
        meta = {"cabin": opts.cabin, "keys": args.keys, "host": socket.gethostname(),
                "started_ns": str(time.time_ns()), "command": " ".join(sys.argv), **build_info(), **extra}
        sink = McapSink(fh, flush_s=args.flush, metadata=meta,
                        derive=None if args.no_viz else foxglove.Derive(head=_head_point()))
        rec = Recorder(node.session, args.keys, sink)
        if zenoh.KeyExpr(args.keys).intersects(zenoh.KeyExpr(keys.WORLD_ROAD)):
            threading.Thread(target=_record_road, args=(node, rec), name="road", daemon=True).start()
        node.status_extra = lambda: {"received": rec.received, "written": rec.written, "backlog": rec.backlog,
                                     "overflow": rec.overflow, "write_errors": rec.errors}
        stop_on_signals(node.stop_event)
        node.ready()
        t0 = time.monotonic()
        try:
            node.stop_event.wait(args.duration)
        finally:
            rec.close(before_finish=lambda: _attach(sink, args.attach))
            fh.close()
            node.close()
        if not args.quiet:
            print_counts(sink, out, time.monotonic() - t0)
        return 0

    return run_cli(prog, body)


def _head_point() -> tuple[float, float, float]:
    """The driver's head in the car's body frame, from the vehicle's parameters (where the 3D view draws the cabin)."""
    try:
        from services.vehicle.params import load_vehicle_params

        x, y, z = load_vehicle_params().body.head
        return float(x), float(y), float(z)
    except Exception:           # a recorder on a machine without the vehicle's configuration: the car's centre
        log.warning("no vehicle parameters here: the 3D view draws the cabin at the car's centre")
        return 0.0, 0.0, 0.0


def _attach(sink: McapSink, paths: list[str]) -> None:
    files: list[tuple[Path, str]] = []
    for name in paths:
        root = Path(name)
        if root.is_dir():
            files += [(f, f.relative_to(root.parent).as_posix()) for f in sorted(root.rglob("*")) if f.is_file()]
        else:
            files.append((root, root.name))
    for path, label in files:
        try:
            data = path.read_bytes()
        except OSError as exc:
            log.warning("not attached: %s (%s)", path, exc.strerror)
            continue
        sink.attach(label, data, _MEDIA.get(path.suffix, "application/octet-stream"))


_MEDIA = {".toml": "application/toml", ".json": "application/json", ".xml": "application/xml",
          ".dbc": "text/plain", ".eds": "text/plain", ".json5": "application/json5"}


log = logging.getLogger("minisim.recorder")
ROAD_RETRY_S = 2.0  # [s] between questions to world/road until the traffic answers


def _record_road(node: Node, rec: Recorder) -> None:
    """The road is a queryable, not a stream: ask it until the traffic answers and write the answer once, so a
    recording shows its road (minisim replay serves it again)."""
    while not node.stop_event.is_set():
        road = query_one(node.session, keys.WORLD_ROAD, RoadGeometry, timeout=1.0)
        if road is not None:
            rec.add(keys.WORLD_ROAD, encode(road), "application/json")
            return
        node.stop_event.wait(ROAD_RETRY_S)


def print_counts(sink: McapSink, out: Path, elapsed: float) -> None:
    console = Console(stderr=False, highlight=False)
    if not console.is_terminal:  # logs and pipes: one plain line per channel, never truncated
        print(f"{out}: {sink.total} messages in {elapsed:.1f} s")
        for c in sorted(sink.counts.values(), key=lambda c: c.key):
            print(f"  {c.key}  {c.schema}  messages={c.messages} bytes={c.bytes} malformed={c.malformed}")
        return
    table = Table(title=f"{out} — {sink.total} messages in {elapsed:.1f} s")
    for col in ("key", "schema", "messages", "bytes", "malformed"):
        table.add_column(col, justify="right" if col in ("messages", "bytes", "malformed") else "left")
    for c in sorted(sink.counts.values(), key=lambda c: c.key):
        table.add_row(c.key, c.schema, str(c.messages), str(c.bytes), str(c.malformed))
    console.print(table)


def recover_parser(prog: str = "minisim recover") -> Parser:
    p = Parser(prog=prog, description="Salvage an MCAP file whose writer was killed into a valid one.")
    p.add_argument("input", metavar="IN.mcap")
    p.add_argument("output", metavar="OUT.mcap")
    return p


def recover_main(argv: Sequence[str] | None = None, prog: str = "minisim recover") -> int:
    args = parse(recover_parser(prog), argv)

    def body() -> int:
        src, dst = Path(args.input), Path(args.output)
        with src.open("rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise UsageError(f"{src} is not an MCAP file (no MCAP magic)")
        if src.resolve() == dst.resolve() if dst.exists() else False:
            raise UsageError("input and output must be different files")
        if not dst.parent.is_dir():
            raise UsageError(f"cannot write {dst}: folder {dst.parent} does not exist")
        res = recover(src, dst)
        how = "input was complete" if res.complete else f"damaged tail dropped ({res.error or 'no footer'})"
        print(f"recovered {res.messages} messages in {res.channels} channels into {dst}; {how}")
        for topic, n in sorted(res.per_channel.items()):
            print(f"  {topic}: {n}")
        return 0

    return run_cli(prog, body)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(record_main())
