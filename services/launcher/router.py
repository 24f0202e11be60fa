"""``minisim router``: the discovery router, alone (``minisim up`` hosts one itself)."""

from __future__ import annotations

import threading
from collections.abc import Sequence

from services.common.bus import DEFAULT_ROUTER_ENDPOINT, SECURE_ROUTER_ENDPOINT, check_endpoint, open_router
from services.common.cli import Parser, UsageError, parse, run_cli, stop_on_signals


def router_parser(prog: str = "minisim router") -> Parser:
    p = Parser(prog=prog, description="Run a Zenoh router (gossip on, multicast scouting off) for minisim peers.")
    p.add_argument("--listen", "-l", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default: {DEFAULT_ROUTER_ENDPOINT})")
    p.add_argument("--zenoh-config", metavar="FILE", default=None, help="Zenoh json5 configuration file")
    p.add_argument("--secure", metavar="DIR", default=None,
                   help=f"the lab's certificates (minisim certs): mutual TLS and access control as the router "
                        f"identity (default listen {SECURE_ROUTER_ENDPOINT})")
    return p


def router_main(argv: Sequence[str] | None = None, prog: str = "minisim router") -> int:
    args = parse(router_parser(prog), argv)

    def body() -> int:
        default = SECURE_ROUTER_ENDPOINT if args.secure else DEFAULT_ROUTER_ENDPOINT
        listen = tuple(check_endpoint(e) for e in (args.listen or [default]))
        stop = threading.Event()
        stop_on_signals(stop)
        try:
            session = open_router(listen, args.zenoh_config, args.secure)
        except Exception as exc:
            raise UsageError(str(exc)) from None
        print(f"minisim router {session.zid()} listening on {', '.join(listen)}", flush=True)
        try:
            stop.wait()
        finally:
            session.close()
        return 0

    return run_cli(prog, body)
