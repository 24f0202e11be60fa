"""``minisim status``: alive services and their status replies."""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections.abc import Sequence

import msgspec
from rich.console import Console
from rich.table import Table

from services.common.bus import alive_services, open_session, query_status
from services.common.cli import Parser, add_bus_arguments, bus_options, parse, positive_float, run_cli
from services.common.keys import CabinKeys, service_of_alive_key
from services.common.messages import Status


def status_parser(prog: str = "minisim status") -> Parser:
    p = Parser(prog=prog, description="List alive minisim services and their status (exit 1 if none answer).")
    p.add_argument("--timeout", type=positive_float, default=2.0, metavar="S", help="wait up to S seconds (2)")
    p.add_argument("--json", action="store_true", help="print the status replies as JSON")
    add_bus_arguments(p)
    return p


def collect(session: object, cabin: str, timeout: float) -> tuple[list[str], list[Status], list[str]]:
    """Alive tokens, status replies and bad replies of ``cabin``, waiting up to ``timeout`` seconds.

    A session that has just been opened may not know the routes yet (a query then returns at once, empty or
    partial), so the liveliness query is repeated until two answers in a row agree or the time is up, and
    services that are alive but have not answered their status are asked again individually.
    """
    k = CabinKeys(cabin)
    deadline = time.monotonic() + timeout
    pause = threading.Event()
    alive: list[str] = []
    previous: list[str] | None = None
    while True:  # until two answers in a row agree: right after open, routes arrive one by one
        remaining = deadline - time.monotonic()
        alive = sorted(set(alive) | set(alive_services(session, k.all_alive,  # type: ignore[arg-type]
                                                       max(0.05, min(0.5, remaining)))))
        if (alive and alive == previous) or remaining <= 0:
            break
        previous = alive
        pause.wait(min(0.05, max(remaining, 0.0)))
    statuses: dict[str, Status] = {}
    errors: list[str] = []
    selector = k.all_status
    while True:
        remaining = deadline - time.monotonic()
        for item in query_status(session, selector, max(0.05, min(1.0, remaining))):  # type: ignore[arg-type]
            if isinstance(item, Status):
                statuses[item.service] = item
            else:
                errors.append(item)
        wanted = {p[1] for a in alive if (p := service_of_alive_key(a))}
        missing = sorted(wanted - set(statuses))
        if not missing or deadline - time.monotonic() <= 0:
            break
        selector = k.status(missing[0]) if len(missing) == 1 else k.all_status
        pause.wait(0.05)
    return alive, sorted(statuses.values(), key=lambda s: s.service), errors


def status_table(alive: list[str], statuses: list[Status], title: str, caption: str | None = None) -> Table:
    by_name = {s.service: s for s in statuses}
    names = sorted({n for a in alive if (p := service_of_alive_key(a)) for n in [p[1]]} | set(by_name))
    table = Table(title=title, caption=caption)
    for col in ("service", "alive", "pid", "up s", "loop Hz", "jitter p99 µs", "overruns",
                "published", "received", "dropped", "last error"):
        table.add_column(col)
    alive_names = {p[1] for a in alive if (p := service_of_alive_key(a))}
    for name in names:
        s = by_name.get(name)
        if s is None:
            table.add_row(name, "yes" if name in alive_names else "no", *["-"] * 9)
            continue
        pub = sum(k.count for k in s.keys if k.direction == "pub")
        sub = sum(k.count for k in s.keys if k.direction == "sub")
        drop = sum(k.dropped for k in s.keys)
        lp = s.loop
        table.add_row(
            name, "yes" if name in alive_names else "no", str(s.pid), f"{s.uptime_s:.0f}",
            f"{lp.rate_hz:.0f}" if lp else "-", f"{lp.period_jitter_p99_us:.0f}" if lp else "-",
            str(lp.overruns) if lp else "-", str(pub), str(sub), str(drop), s.last_error[:60],
        )
    return table


def status_main(argv: Sequence[str] | None = None, prog: str = "minisim status") -> int:
    args = parse(status_parser(prog), argv)

    def body() -> int:
        opts = bus_options(args)
        if opts.secure and opts.identity is None:
            opts = dataclasses.replace(opts, identity="display")     # it only watches
        session = open_session(opts)
        try:
            alive, statuses, errors = collect(session, opts.cabin, args.timeout)
        finally:
            session.close()
        if args.json:
            print(json.dumps({"alive": alive, "status": [msgspec.to_builtins(s) for s in statuses],
                              "errors": errors}, indent=2))
        else:
            Console(highlight=False).print(status_table(alive, statuses, f"minisim services, cabin {opts.cabin}"))
            for e in errors:
                print(f"  bad reply: {e}")
        if not alive and not statuses:
            print(f"{prog}: no service answered within {args.timeout} s", flush=True)
            return 1
        return 0

    return run_cli(prog, body)
