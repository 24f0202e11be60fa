"""``minisim gateway_can estop | command``: the operator's e-stop and commands to the CANopen gateway.

Both publish repeatedly (every 50 ms) until the gateway acknowledges on ``drives/state`` — a sample published
in the first milliseconds between two peers can be lost, so one put is not enough:

* ``estop`` — ``safety/estop`` active, with a fresh ``seq``, until the gateway's ``drives/state.estop_seq`` echoes
  it with the quick stop latched; ``estop --release`` — inactive until echoed (the latch itself stays until
  ``command reset``); a release the gateway refused exits 1 with its reason;
* ``command reset|neutral|resume|hold`` — ``gateway_can/command`` with a fresh ``seq`` (increasing across
  invocations) until ``drives/state.command_seq`` equals it.

Both send as the ``operator`` identity and believe only the ``drives/state`` of the gateway (the first
``gateway_can`` source, services.common.bus.SourceLock) echoing their own request.

Exit 0 on the acknowledgement (the gateway's mode is printed), 1 on ``--timeout`` with a one-line reason,
2 on bad input.
"""

from __future__ import annotations

import argparse
import logging
import secrets
import sys
import threading
import time
from collections.abc import Callable, Sequence

from services.common.bus import Node, SourceLock
from services.common.cli import Parser, add_bus_arguments, bus_options, dispatch, parse, run_cli, setup_logging
from services.common.messages import DrivesState, EStop, GatewayCommand

REPEAT_S = 0.05
OPERATOR = "operator"
"""This CLI's identity: its node's name (the certificate it uses with --secure) and the ``sender`` of what it sends,
one of the gateway's ``operators``."""


def _timeout(value: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {value!r}") from None
    if not 0 < v <= 3600:
        raise argparse.ArgumentTypeError(f"must be in (0, 3600] s, got {value!r}")
    return v


def _parser(prog: str, description: str) -> Parser:
    p = Parser(prog=prog, description=description)
    p.add_argument("--timeout", type=_timeout, default=5.0, metavar="S",
                   help="give up after S seconds without an acknowledgement (5)")
    p.add_argument("--reason", default="", help="who asks and why (logged by the gateway)")
    add_bus_arguments(p)
    return p


def _repeat_until(node: Node, send: Callable[[], None], acked: Callable[[DrivesState], bool],
                  timeout: float) -> DrivesState | None:
    """Send every REPEAT_S until ``acked(newest drives/state)``; returns that state, None on timeout. Only the
    gateway's own states count: the first ``gateway_can`` source is locked on to (a fake ``drives/state`` once
    made ``estop`` report a latched e-stop with no gateway running), and ``acked`` looks for the echo of this
    request's own ``seq``, which no earlier state can carry."""
    changed = threading.Event()
    box = node.latest(node.keys.drives_state, DrivesState, wake=changed, lock=SourceLock("gateway_can"))
    deadline = time.monotonic() + timeout
    next_send = 0.0
    while True:
        now = time.monotonic()
        if now >= deadline:
            return None
        if now >= next_send:
            send()
            next_send = now + REPEAT_S
        changed.wait(max(0.0, min(next_send, deadline) - now))
        changed.clear()
        m = box.get()
        if m is not None and acked(m):
            return m


def _fresh_seq() -> int:
    """Increasing across invocations (milliseconds since the epoch) and unguessable in its low bits."""
    return (time.time_ns() // 1_000_000) * 1024 + secrets.randbelow(1024)


def estop_main(argv: Sequence[str] | None, prog: str) -> int:
    p = _parser(prog, "Press (or with --release, release) the e-stop: safety/estop until the gateway acknowledges.")
    p.add_argument("--release", action="store_true", help="release the e-stop (then `command reset` re-enables)")
    args = parse(p, argv)

    def body() -> int:
        setup_logging(False)
        logging.getLogger("minisim").setLevel(logging.WARNING)    # the answer is the one line printed
        with Node(OPERATOR, bus_options(args)) as node:
            pub = node.publisher(node.keys.estop, EStop)
            seq = _fresh_seq()
            msg = EStop(active=not args.release, reason=args.reason or ("cli release" if args.release else "cli"),
                        seq=seq, sender=OPERATOR)
            state = _repeat_until(node, lambda: pub.put(msg), lambda m: m.estop_seq == seq, args.timeout)
            what = "release" if args.release else "e-stop"
            if state is None:
                print(f"{prog}: no acknowledgement of the {what} from the gateway within {args.timeout:g} s "
                      "(is minisim-gateway-can running on this cabin?)", file=sys.stderr)
                return 1
            if state.estop_refused:
                print(f"{prog}: {state.estop_refused}", file=sys.stderr)
                return 1
            if not args.release and not state.estop:
                print(f"{prog}: the gateway took the e-stop but reports it not latched (mode {state.mode})",
                      file=sys.stderr)
                return 1
            print(f"gateway mode {state.mode}, e-stop latched: {state.estop}"
                  + (" (send `command reset` to re-enable)" if args.release and state.estop else ""))
            return 0

    return run_cli(prog, body)


def command_main(argv: Sequence[str] | None, prog: str) -> int:
    p = _parser(prog, "Send a command to the gateway until drives/state acknowledges it.")
    p.add_argument("command", choices=("reset", "neutral", "resume", "hold"))
    args = parse(p, argv)

    def body() -> int:
        setup_logging(False)
        logging.getLogger("minisim").setLevel(logging.WARNING)    # the answer is the one line printed
        with Node(OPERATOR, bus_options(args)) as node:
            pub = node.publisher(node.keys.gateway_command, GatewayCommand)
            seq = _fresh_seq()
            msg = GatewayCommand(command=args.command, seq=seq, reason=args.reason or "cli", sender=OPERATOR)
            state = _repeat_until(node, lambda: pub.put(msg), lambda m: m.command_seq == seq, args.timeout)
            if state is None:
                print(f"{prog}: no acknowledgement of {args.command} (seq {seq}) from the gateway within "
                      f"{args.timeout:g} s (is minisim-gateway-can running on this cabin?)", file=sys.stderr)
                return 1
            if state.command_refused:
                print(f"{prog}: {args.command} (seq {seq}) refused by the gateway: {state.command_refused}",
                      file=sys.stderr)
                return 1
            print(f"{args.command} carried out (seq {seq}); gateway mode {state.mode}"
                  + (f", fault: {state.fault}" if state.fault else ""))
            return 0

    return run_cli(prog, body)


SUBCOMMANDS = {"estop": estop_main, "command": command_main}


def main(argv: Sequence[str] | None = None, prog: str = "minisim gateway_can") -> int:
    return dispatch(prog, SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], prog="python -m services.gateway_can.cli"))
