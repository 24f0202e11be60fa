"""The page's HTTP + WebSocket server (aiohttp): serves the built page and pushes :class:`ViewState` frames to every
browser at the display rate.

Each browser has its own sender task that wakes at ``push_hz`` and sends the *newest* state if it changed since its
last send, so a slow browser only skips states — its socket's back-pressure never reaches the other browsers or the
bus callbacks, which only fold messages into the ViewState. Frames are encoded once per state for all browsers.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from aiohttp import WSMsgType, web

from services.audio_visual.page import DIST_DIR
from services.audio_visual.view import InputError, ViewState, driver_input
from services.common.messages import DriverInput


@dataclass
class Counters:
    clients: int = 0
    connections: int = 0
    frames_sent: int = 0
    inputs: int = 0
    bad_inputs: int = 0
    last_bad_input: str = ""


class AvServer:
    """The server of one ViewState. ``on_input`` receives each valid desk input (desk mode only); ``on_clients``
    the number of connected browsers whenever it changes (the node subscribes to the bus only while one is)."""

    def __init__(self, view: ViewState, *, dist: Path = DIST_DIR, push_hz: float = 60.0,
                 on_input: Callable[[DriverInput], None] | None = None,
                 on_clients: Callable[[int], None] | None = None, log: logging.Logger | None = None) -> None:
        if not push_hz > 0:
            raise ValueError(f"push_hz must be > 0, got {push_hz!r}")
        self.view = view
        self.dist = dist
        self.period = 1.0 / push_hz
        self.on_input = on_input
        self.on_clients = on_clients
        self.log = log or logging.getLogger("minisim.audio_visual")
        self.counters = Counters()
        self._t0 = time.monotonic()
        self._sockets: set[web.WebSocketResponse] = set()
        self.app = web.Application()
        self.app.router.add_get("/ws", self._ws)
        self.app.router.add_get("/", self._index)
        self.app.router.add_static("/", dist, show_index=False)
        self._runner: web.AppRunner | None = None

    async def _index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(self.dist / "index.html")

    def _clients_changed(self, delta: int) -> None:
        self.counters.clients += delta
        if self.on_clients is not None:
            self.on_clients(self.counters.clients)

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=1 << 16)
        await ws.prepare(request)
        self.counters.connections += 1
        self._sockets.add(ws)
        self._clients_changed(+1)
        sender = asyncio.create_task(self._send_loop(ws))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._input(msg.data)
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            sender.cancel()
            await asyncio.gather(sender, return_exceptions=True)
            self._sockets.discard(ws)
            self._clients_changed(-1)
        return ws

    def _input(self, text: str) -> None:
        if not self.view.driver_input or self.on_input is None:
            return  # not a desk: a browser's input is ignored (and never published)
        try:
            msg = driver_input(text, time.monotonic() - self._t0)
        except InputError as exc:
            self.counters.bad_inputs += 1
            self.counters.last_bad_input = str(exc)
            if self.counters.bad_inputs == 1 or self.counters.bad_inputs % 1000 == 0:
                self.log.warning("dropping a desk input: %s (%d so far)", exc, self.counters.bad_inputs)
            return
        self.counters.inputs += 1
        self.on_input(msg)

    async def _send_loop(self, ws: web.WebSocketResponse) -> None:
        """Hello, then the road when it changes and the newest state when it changed, at most once per period."""
        await ws.send_str(self.view.hello())
        road_seen, state_seen = -1, -1
        while not ws.closed:
            road_seq, road = self.view.road()
            if road is not None and road_seq != road_seen:
                await ws.send_str(road)
                road_seen = road_seq
            seq, state = self.view.state()
            if state is not None and seq != state_seen:
                await ws.send_str(state)
                state_seen = seq
                self.counters.frames_sent += 1
            await asyncio.sleep(self.period)

    async def start(self, host: str, port: int) -> int:
        """Listen; returns the port (the one the system chose when ``port`` is 0). The socket is bound here, so an
        address in use is an OSError before anything else starts."""
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        self._runner = web.AppRunner(self.app, access_log=None, handle_signals=False)
        await self._runner.setup()
        await web.SockSite(self._runner, sock).start()
        return int(sock.getsockname()[1])

    async def stop(self) -> None:
        for ws in list(self._sockets):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()
