"""``minisim-av`` / ``python -m services.audio_visual``: the remote audio-visual client's server.

A Zenoh node (so it runs on any lab machine: ``--connect tcp/<router>:7447``) and an HTTP + WebSocket server
(``--http-host``, ``--http-port``) serving the driver's view, dashboard and engine sound to any number of browsers.
It subscribes to ``vehicle/state``, ``world/traffic`` and ``driver/input`` only while a browser is connected (no
cost to the cabin's budget otherwise) and asks ``world/road`` until the traffic answers. ``--driver-input`` (desk
mode): the browsers' keyboard and gamepad drive, published as ``driver/input`` (source ``browser``).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from services.audio_visual.page import DIST_DIR, check_dist
from services.audio_visual.server import AvServer
from services.audio_visual.view import FOV_DEG, SIDE_YAW_DEG, Eye, ProjectorView, ViewState, projector_views
from services.common.bus import Node, Subscription, query_one
from services.common.cli import Parser, UsageError, add_bus_arguments, port_number, positive_float, run_service
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC
from services.common.messages import DriverInput, RoadGeometry, VehicleState, WorldTraffic
from services.vehicle.params import load_vehicle_params

ROAD_RETRY_S = 2.0  # [s] between questions to world/road until the traffic answers
ROAD_REFRESH_S = 10.0  # [s] between questions once it did (one small query)


def parser(prog: str = "minisim-av") -> Parser:
    p = Parser(prog=prog, description="Remote audio-visual client: the driver's view, dashboard and engine sound "
                                      "in any browser (HTTP + WebSocket).")
    p.add_argument("--http-host", default="0.0.0.0", help="address the page is served on (default: every interface)")
    p.add_argument("--http-port", type=port_number, default=8080,
                   help="port of the page (default 8080; 0: any free port)")
    p.add_argument("--push-hz", type=positive_float, default=60.0, metavar="HZ",
                   help="states pushed per second to each browser, at most (default 60: the display's rate)")
    p.add_argument("--side-yaw-deg", type=float, default=SIDE_YAW_DEG, metavar="DEG",
                   help=f"how far the left and right screens look to the side ({SIDE_YAW_DEG:g}°)")
    p.add_argument("--fov-deg", type=float, default=FOV_DEG, metavar="DEG",
                   help=f"vertical field of view of every screen ({FOV_DEG:g}°)")
    p.add_argument("--condition", default="",
                   help="the condition shown on the dashboard (the cueing's and the seat's --condition)")
    p.add_argument("--page-dir", default=str(DIST_DIR), metavar="DIR",
                   help="the built page to serve (default: the package's, built by `make web`)")
    p.add_argument("--driver-input", action="store_true",
                   help="desk mode: the browsers' keyboard and gamepad publish driver/input")
    add_bus_arguments(p)
    return p


class _Bus:
    """The node's subscriptions, declared while at least one browser is connected."""

    def __init__(self, node: Node, view: ViewState) -> None:
        self.node, self.view = node, view
        self.subs: list[Subscription] = []
        self.lock = threading.Lock()
        self.road_wake = threading.Event()

    def clients(self, n: int) -> None:
        with self.lock:
            if n > 0 and not self.subs:
                k = self.node.keys
                self.subs = [self.node.subscriber(k.vehicle_state, VehicleState, self.view.on_vehicle),
                             self.node.subscriber(WORLD_TRAFFIC, WorldTraffic, self.view.on_traffic),
                             self.node.subscriber(k.driver_input, DriverInput, self.view.on_input)]
                self.road_wake.set()
            elif n == 0 and self.subs:
                for s in self.subs:
                    s.undeclare()
                self.subs = []

    def ask_road(self) -> None:
        """Ask world/road until the traffic answers (at once when a browser connects), then now and then: a
        traffic restarted with another scenario gives the browsers its road."""
        last: RoadGeometry | None = None
        while not self.node.stop_event.is_set():
            road = query_one(self.node.session, WORLD_ROAD, RoadGeometry, timeout=1.0)
            if road is not None and road != last:
                self.view.on_road(road)
                last = road
            self.road_wake.wait(ROAD_RETRY_S if last is None else ROAD_REFRESH_S)
            self.road_wake.clear()


async def _serve(args: argparse.Namespace, node: Node, views: dict[str, ProjectorView]) -> int:
    view = ViewState(cabin=node.opts.cabin, condition=args.condition, driver_input=args.driver_input,
                     eye=Eye.of_vehicle(load_vehicle_params().body.head), views=views)
    bus = _Bus(node, view)
    pub = node.publisher(node.keys.driver_input, DriverInput) if args.driver_input else None
    server = AvServer(view, dist=Path(args.page_dir), push_hz=args.push_hz,
                      on_input=pub.put if pub is not None else None, on_clients=bus.clients, log=node.log)
    try:
        port = await server.start(args.http_host, args.http_port)
    except OSError as exc:
        raise UsageError(f"cannot serve the page on {args.http_host}:{args.http_port}: {exc.strerror}") from None
    node.status_extra = lambda: {"http_port": port, "browsers": server.counters.clients,
                                 "connections": server.counters.connections,
                                 "frames_sent": server.counters.frames_sent, "desk_inputs": server.counters.inputs,
                                 "bad_desk_inputs": server.counters.bad_inputs,
                                 "road": view.road_seq > 0, "driver_input": args.driver_input}
    host = "127.0.0.1" if args.http_host in ("0.0.0.0", "::") else args.http_host
    node.log.info("the page: http://%s:%d/ (?view=left|center|right)%s", host, port,
                  "; desk mode: browsers drive" if args.driver_input else "")
    threading.Thread(target=bus.ask_road, name="road", daemon=True).start()
    node.ready()
    try:
        while not node.stop_event.is_set():
            await asyncio.sleep(0.2)
    finally:
        await server.stop()
        bus.clients(0)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    def body(args: argparse.Namespace, node: Node) -> int:
        try:
            views = projector_views(args.side_yaw_deg, args.fov_deg)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        check_dist(Path(args.page_dir))
        return asyncio.run(_serve(args, node, views))

    return run_service("minisim-av", "audio_visual", parser(), argv, body)


if __name__ == "__main__":
    sys.exit(main())
