"""``minisim gateway_can estop | command``: the operator's e-stop and commands to the CANopen gateway.

Both publish repeatedly (every 50 ms) until the gateway acknowledges on ``drives/state`` — a sample published
in the first milliseconds between two peers can be lost, so one put is not enough:

* ``estop`` — ``safety/estop`` active until ``drives/state.estop`` is True (the quick stop is latched);
  ``estop --release`` — inactive until the gateway's status shows the e-stop input released
  (``estop_active`` False; the latch itself stays until ``command reset``);
* ``command reset|neutral|resume|hold`` — ``gateway_can/command`` with a fresh ``seq`` (milliseconds since the
  epoch: increasing across invocations) until ``drives/state.command_seq`` equals it.

Exit 0 on the acknowledgement (the gateway's mode is printed), 1 on ``--timeout`` with a one-line reason,
2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable, Sequence

from services.common.bus import Node, query_one
from services.common.cli import Parser, add_bus_arguments, bus_options, dispatch, parse, run_cli, setup_logging
from services.common.messages import DrivesState, EStop, GatewayCommand, Status

REPEAT_S = 0.05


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


def _repeat_until(node: Node, send: Callable[[], None], acked: Callable[[DrivesState | None], bool],
                  timeout: float) -> DrivesState | None:
    """Send every REPEAT_S until ``acked(newest drives/state)``; returns that state, None on timeout."""
    newest: list[DrivesState] = []
    changed = threading.Event()

    def on_state(m: DrivesState) -> None:
        newest[:] = [m]
        changed.set()

    node.subscriber(node.keys.drives_state, DrivesState, on_state)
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
        m = newest[0] if newest else None
        if m is not None and acked(m):
            return m


def estop_main(argv: Sequence[str] | None, prog: str) -> int:
    p = _parser(prog, "Press (or with --release, release) the e-stop: safety/estop until the gateway acknowledges.")
    p.add_argument("--release", action="store_true", help="release the e-stop (then `command reset` re-enables)")
    args = parse(p, argv)

    def body() -> int:
        setup_logging(False)
        with Node("gateway_cli", bus_options(args)) as node:
            pub = node.publisher(node.keys.estop, EStop)
            msg = EStop(active=not args.release, reason=args.reason or ("cli release" if args.release else "cli"))
            status_key = node.keys.status("gateway_can")

            def acked(m: DrivesState | None) -> bool:
                if not args.release:
                    return m is not None and m.estop
                st = query_one(node.session, status_key, Status, 0.5)
                return st is not None and st.extra.get("estop_active") is False

            state = _repeat_until(node, lambda: pub.put(msg), acked, args.timeout)
            if state is None:
                what = "release" if args.release else "e-stop"
                print(f"{prog}: no acknowledgement of the {what} from the gateway within {args.timeout:g} s "
                      "(is minisim-gateway-can running on this cabin?)", file=sys.stderr)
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
        with Node("gateway_cli", bus_options(args)) as node:
            pub = node.publisher(node.keys.gateway_command, GatewayCommand)
            seq = time.time_ns() // 1_000_000
            msg = GatewayCommand(command=args.command, seq=seq, reason=args.reason or "cli")
            state = _repeat_until(node, lambda: pub.put(msg), lambda m: m is not None and m.command_seq == seq,
                                  args.timeout)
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
