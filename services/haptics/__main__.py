"""``minisim-haptics`` / ``python -m services.haptics``: the force-feedback steering-wheel node (1 kHz)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from services.common.bus import Node
from services.common.cli import Parser, UsageError, add_bus_arguments, fail, parse, run_service
from services.common.params import ConfigError
from services.haptics.controller import HapticsParams, load_haptics_params
from services.haptics.node import HapticsRunner, run_node


def parser(prog: str = "minisim-haptics") -> Parser:
    p = Parser(prog=prog, description="Force-feedback steering wheel: drives/state + vehicle/state → haptics/torque "
                                      "at 1 kHz (bilateral controller, passivity observer).")
    p.add_argument("--params", default=None, metavar="FILE.toml",
                   help="haptics parameters (default config/haptics.toml: [linkage], [controller], [passivity])")
    p.add_argument("--stale", type=float, default=0.02, metavar="S",
                   help="wheel feedback older than S s is stale: the torque ramps to 0 (0.02)")
    p.add_argument("--vehicle-stale", type=float, default=0.1, metavar="S",
                   help="vehicle state older than S s is stale: no aligning moment (0.1)")
    p.add_argument("--ramp", type=float, default=40.0, metavar="NM_PER_S",
                   help="torque ramp to 0 on stale feedback [N·m/s] (40)")
    add_bus_arguments(p)
    return p


def _checked(args: argparse.Namespace) -> HapticsParams:
    for name in ("stale", "vehicle_stale", "ramp"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be finite and > 0, got {v!r}")
    return load_haptics_params(args.params)


def main(argv: Sequence[str] | None = None) -> int:
    prog = "minisim-haptics"
    args = parse(parser(prog), argv)
    # validate before opening a Zenoh session: bad input is one line and exit status 2, nothing else
    try:
        params = _checked(args)
    except (UsageError, ConfigError) as exc:
        return fail(prog, str(exc))

    def body(a: argparse.Namespace, node: Node) -> int:
        runner = HapticsRunner(params, ramp_rate=a.ramp)
        node.params["haptics"] = params
        return run_node(node, runner, 1.0 / params.controller.dt, a.stale, a.vehicle_stale)

    return run_service(prog, "haptics", parser(prog), argv, body)


if __name__ == "__main__":
    sys.exit(main())
