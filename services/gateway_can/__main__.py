"""``minisim-gateway-can`` / ``python -m services.gateway_can``: the CANopen gateway to the platform's drives."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import can

from services.common import canbus, rates
from services.common.bus import Node
from services.common.cli import (
    Parser,
    UsageError,
    add_bus_arguments,
    add_realtime_argument,
    positive_float,
    run_service,
)
from services.common.params import ConfigError
from services.drives import objects as ob
from services.drives.axes import make_axes, parse_axes
from services.drives.bus import DriveBus
from services.gateway_can import safety
from services.gateway_can.cabin import CabinDecoder, load_dbc
from services.gateway_can.gateway import Gateway, GatewayOptions
from services.gateway_can.master import Master, MasterConfig
from services.gateway_can.node import run_node
from services.haptics.controller import load_haptics_params
from services.haptics.runner import HapticsRunner
from services.haptics.wheel_loop import WheelLoop
from services.platform import plant


def parser(prog: str = "minisim-gateway-can") -> Parser:
    p = Parser(prog=prog, description="CANopen CiA 402 gateway: cueing/platform_setpoint, seat/setpoint and "
               "haptics/torque through the safety envelope to the drives at the SYNC rate; drives/state from "
               "Kalman-filtered feedback; safety/estop → quick stop; gateway_can/command (reset, neutral, resume, "
               "hold).")
    canbus.add_can_arguments(p)
    p.add_argument("--eds-dir", default=None, metavar="DIR",
                   help="folder with rail.eds, seat.eds, wheel.eds (default config/drives)")
    p.add_argument("--limits", default=None, metavar="TOML", help="safety envelope (default config/gateway.toml)")
    p.add_argument("--platform", default=None, metavar="TOML",
                   help="plant parameters for the Kalman filters' torque model (default config/platform.toml)")
    go = GatewayOptions()
    p.add_argument("--sync-hz", type=positive_float, default=go.sync_hz, metavar="HZ",
                   help=f"SYNC rate ({go.sync_hz:g})")
    p.add_argument("--state-rate", type=positive_float, default=go.sync_hz / go.state_every, metavar="HZ",
                   help=f"drives/state rate, a divisor of the SYNC rate ({go.sync_hz / go.state_every:g})")
    p.add_argument("--cabin-input", action="store_true",
                   help="decode the cabin board's frames (--dbc) into driver/input at the driver rate "
                        f"({rates.DRIVER_HZ:g} Hz)")
    p.add_argument("--dbc", default=None, metavar="FILE",
                   help="the cabin board's DBC: its frames' ids, lengths and scales (default config/cabin.dbc; "
                        "it needs the messages CabinPedals, CabinLever, CabinButtons and their signals)")
    p.add_argument("--boot-timeout", type=positive_float, default=go.boot_timeout, metavar="S",
                   help=f"wait this long for each drive's boot-up or heartbeat ({go.boot_timeout:g})")
    mc = MasterConfig()
    p.add_argument("--heartbeat-ms", type=int, default=mc.heartbeat_ms, metavar="MS",
                   help=f"producer heartbeat written to the drives (0x1017); {mc.heartbeat_factor:g} periods of "
                        f"silence = fault ({mc.heartbeat_ms} ms: {mc.heartbeat_timeout * 1e3:g} ms)")
    add_realtime_argument(p, "the SYNC loop")
    p.add_argument("--sync-catch-up", type=int, default=None, metavar="N",
                   help="after a stall of the loop, send up to N overdue SYNCs at once instead of skipping them "
                        "(default: 50 on the emulated buses, whose drives advance one period per SYNC; 0 on "
                        "socketcan: a real drive would run the burst's targets at burst speed)")
    p.add_argument("--axes", default="rail,seat,wheel", metavar="A,B", help="axes to drive (rail,seat,wheel)")
    p.add_argument("--emulate-drives", action="store_true",
                   help="run the emulated drives in this process, on an in-process bus (one machine without "
                        "drives: no minisim-drives, no udp_multicast; the --can-* options are not used)")
    p.add_argument("--seed", type=int, default=0, help="with --emulate-drives: seed of the sensor noise (0)")
    p.add_argument("--haptics", action="store_true",
                   help="close the haptic wheel loop here, at every SYNC (services/haptics beside the CAN master; "
                        "vehicle/state in, haptics/torque published with drives/state), instead of taking "
                        "haptics/torque from minisim-haptics")
    p.add_argument("--haptics-params", default=None, metavar="FILE.toml",
                   help="with --haptics: haptics parameters (default config/haptics.toml)")
    p.add_argument("--can-log", default=None, metavar="FILE",
                   help="write every CAN frame the gateway sends and receives to FILE (overwritten), in the format "
                        f"of its suffix ({', '.join(canbus.CAN_LOG_SUFFIXES)}: python-can's can.Logger; .csv has "
                        "no direction); complete when the gateway stops (SIGINT/SIGTERM). Default: off")
    p.add_argument("--verbose", "-v", action="store_true")
    add_bus_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    def body(args: argparse.Namespace, node: Node) -> int:
        if args.sync_hz > 2000:
            raise UsageError(f"--sync-hz must be at most 2000, got {args.sync_hz:g}")
        every = args.sync_hz / args.state_rate
        if every < 1 or abs(every - round(every)) > 1e-9:
            raise UsageError(f"--state-rate must divide --sync-hz ({args.sync_hz:g}), got {args.state_rate:g}")
        if not 1 <= args.heartbeat_ms <= 1000:
            raise UsageError(f"--heartbeat-ms must be 1..1000, got {args.heartbeat_ms}")
        try:
            names = parse_axes(args.axes)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if args.eds_dir is not None and not Path(args.eds_dir).is_dir():
            raise UsageError(f"--eds-dir {args.eds_dir}: not a directory")
        for a in names:
            if not ob.eds_path(a, args.eds_dir).is_file():
                raise UsageError(f"EDS file not found: {ob.eds_path(a, args.eds_dir)}")
        wheel = None
        if args.haptics:
            if "wheel" not in names:
                raise UsageError("--haptics needs the wheel axis in --axes")
            try:
                wheel = WheelLoop(HapticsRunner(load_haptics_params(args.haptics_params)), args.sync_hz)
            except ConfigError as exc:
                raise UsageError(str(exc)) from None
        limits = safety.load_limits(args.limits)
        platform = plant.load_platform(args.platform)
        if args.seed < 0:
            raise UsageError(f"--seed must be >= 0, got {args.seed}")
        catch_up = args.sync_catch_up
        if catch_up is None:
            catch_up = 0 if args.can_interface == "socketcan" else 50
        if catch_up < 0:
            raise UsageError(f"--sync-catch-up must be >= 0, got {catch_up}")
        try:
            opts = canbus.can_options(args)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if args.can_log is not None:
            try:
                canbus.check_log_path(args.can_log)
            except ValueError as exc:
                raise UsageError(f"--can-log {exc}") from None
        gopts = GatewayOptions(sync_hz=args.sync_hz, state_every=round(every), boot_timeout=args.boot_timeout,
                               cabin_every=max(1, round(args.sync_hz / rates.DRIVER_HZ)), catch_up=catch_up)
        try:
            dbc = load_dbc(args.dbc) if args.cabin_input or args.dbc is not None else None
        except ConfigError as exc:
            raise UsageError(f"--dbc {exc}") from None
        decoder = CabinDecoder(dbc) if args.cabin_input else None
        drives: DriveBus | None = None
        bus: can.BusABC
        if args.emulate_drives:
            if not args.verbose:   # canopen's SDO server logs every transfer at INFO
                logging.getLogger("canopen").setLevel(logging.WARNING)
            if args.cabin_input:
                raise UsageError("--cabin-input needs the cabin board's frames: run minisim-drives --cabin-trace")
            try:
                axes = make_axes(names, args.platform, args.eds_dir, args.seed)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            bus, drives_bus = canbus.LockstepBus.pair("gateway")
            drives = DriveBus(drives_bus, axes)
            drives.boot()
            where = "emulated drives in this process"
        else:
            try:
                bus = canbus.open_bus(opts)
            except (can.CanError, OSError, ValueError) as exc:
                raise UsageError(f"cannot open CAN bus {opts.interface} {opts.channel}: {exc}") from None
            where = f"{opts.interface} {opts.channel} port {opts.port}"
        trace: canbus.CanTrace | None = None
        try:
            if args.can_log is not None:
                # every frame in and out passes the bus object (the loop's drain and sends, canopen's SDO): wrap it;
                # its shutdown below then closes the trace too. udp_multicast loops our own frames back: not logged
                try:
                    trace = canbus.CanTrace(args.can_log, channel=opts.channel if drives is None else "emulated",
                                            log=node.log)
                except OSError as exc:
                    raise UsageError(f"--can-log {args.can_log}: cannot write: {exc.strerror or exc}") from None
                bus = canbus.TracedBus(bus, trace, echoes=drives is None and opts.interface == "udp_multicast")
                node.log.info("CAN trace to %s", trace.path)
            listeners = [_CabinListener(decoder)] if decoder is not None else []
            master = Master(bus, MasterConfig(axes=tuple(names), eds_dir=args.eds_dir,
                                              cycle_us=round(1e6 / args.sync_hz),
                                              heartbeat_ms=args.heartbeat_ms), listeners=listeners)
            try:
                gw = Gateway(master, limits, gopts, platform)
                node.params.update(limits=dict(zip(("rail", "seat", "wheel"), limits, strict=True)),
                                   gateway=gopts, master=master.cfg)
                node.log.info("gateway on %s: SYNC %g Hz, drives/state %g Hz, axes %s%s", where, args.sync_hz,
                              args.state_rate, ",".join(names),
                              f", haptic wheel loop here ({wheel.steps} controller steps per SYNC)" if wheel else "")
                return run_node(node, gw, bitrate=opts.bitrate, cabin_decoder=decoder, realtime=args.realtime,
                                drives=drives, wheel=wheel, can_log=trace)
            finally:
                master.close()
        finally:
            bus.shutdown()              # with --can-log: stops the trace first (the file complete)
            if trace is not None:
                node.log.info("CAN trace: %d frames written to %s%s", trace.frames, trace.path,
                              f" ({trace.errors} write error, {trace.dropped} frames dropped)"
                              if trace.errors or trace.dropped else "")
            if drives is not None:
                drives.bus.shutdown()

    return run_service("minisim-gateway-can", "gateway_can", parser(), argv, body)


class _CabinListener(can.Listener):
    """Feeds every frame to the cabin decoder (notifier thread; the decoder never raises)."""

    def __init__(self, decoder: CabinDecoder) -> None:
        self.decoder = decoder

    def on_message_received(self, msg: can.Message) -> None:
        self.decoder.feed(msg, time.monotonic())


if __name__ == "__main__":
    sys.exit(main())
