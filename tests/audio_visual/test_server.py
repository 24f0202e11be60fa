"""minisim-av's server: the page, the pushed frames, many and slow browsers, desk input — in-process on 127.0.0.1,
then as a process fed over real Zenoh."""

from __future__ import annotations

import asyncio
import json
import sys
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from services.audio_visual.page import PageMissing, check_dist
from services.audio_visual.server import AvServer
from services.audio_visual.view import ViewState
from services.common.bus import BusOptions, Node
from services.common.messages import DriverInput, VehicleState, WorldTraffic
from tests.conftest import Proc, free_port

WAIT = 30.0  # [s] generous: a loaded CI machine


def _dist(tmp: Path) -> Path:
    d = tmp / "dist"
    d.mkdir()
    (d / "index.html").write_text("<!doctype html><title>minisim</title><script src='app.js'></script>")
    (d / "app.js").write_text("// the test's page\n")
    return d


async def _until(ws: aiohttp.ClientWebSocketResponse, pred: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
    async with asyncio.timeout(WAIT):
        while True:
            msg: dict[str, Any] = json.loads(await ws.receive_str())
            if pred(msg):
                return msg


async def _server(tmp: Path, view: ViewState, **kw: Any) -> AsyncIterator[tuple[AvServer, str]]:
    server = AvServer(view, dist=_dist(tmp), push_hz=200.0, **kw)
    port = await server.start("127.0.0.1", 0)
    try:
        yield server, f"http://127.0.0.1:{port}"
    finally:
        await server.stop()


def test_the_page_missing_is_one_line_that_says_how_to_build_it(tmp_path: Path) -> None:
    with pytest.raises(PageMissing, match="make web"):
        check_dist(tmp_path)


def test_browsers_get_the_page_hello_road_and_the_newest_state(tmp_path: Path) -> None:
    async def body() -> None:
        view = ViewState(condition="S-On")
        counts: list[int] = []
        async for server, url in _server(tmp_path, view, on_clients=counts.append):
            async with aiohttp.ClientSession() as http:
                async with http.get(url + "/") as r:
                    assert r.status == 200 and "minisim" in await r.text()
                async with http.get(url + "/app.js") as r:
                    assert r.status == 200
                socks = [await http.ws_connect(url + "/ws") for _ in range(3)]    # three browsers at once
                for ws in socks:
                    assert (await _until(ws, lambda m: True))["type"] == "hello"
                assert counts[-1] == 3
                view.on_vehicle(VehicleState(t=1.0, speed=25.0, engine_rpm=2000.0, gear=4))
                for ws in socks:
                    s = await _until(ws, lambda m: m["type"] == "state")
                    assert s["dash"]["speed_kmh"] == pytest.approx(90.0) and s["dash"]["condition"] == "S-On"
                # a browser that does not read only skips states; the others get the newest, at once
                slow = socks[0]
                for k in range(2000):
                    view.on_vehicle(VehicleState(t=1.0 + k * 0.004, speed=10.0 + k * 0.001))
                for ws in socks[1:]:
                    s = await _until(ws, lambda m: m["type"] == "state" and m["seq"] == view.seq)
                    assert s["ego"]["speed"] == pytest.approx(10.0 + 1999 * 0.001)
                last = await _until(slow, lambda m: m["type"] == "state" and m["seq"] == view.seq)
                assert last["seq"] == view.seq
                # one disconnects and comes back: it resumes
                await socks[1].close()
                again = await http.ws_connect(url + "/ws")
                assert (await _until(again, lambda m: True))["type"] == "hello"
                first = await _until(again, lambda m: m["type"] == "state")      # the newest state at once
                assert first["seq"] == view.seq
                view.on_vehicle(VehicleState(t=20.0, speed=1.0))
                assert (await _until(again, lambda m: m["type"] == "state"))["t"] == 20.0
                for ws in (socks[0], socks[2], again):
                    await ws.close()
            assert server.counters.connections == 4
        assert counts[-1] == 0

    asyncio.run(body())


def test_desk_inputs_are_checked_and_only_a_desk_publishes_them(tmp_path: Path) -> None:
    async def run(desk: bool) -> tuple[list[DriverInput], AvServer]:
        got: list[DriverInput] = []
        async for server, url in _server(tmp_path / str(desk), ViewState(driver_input=desk), on_input=got.append):
            async with aiohttp.ClientSession() as http, http.ws_connect(url + "/ws") as ws:
                hello = await _until(ws, lambda m: True)
                assert hello["driver_input"] is desk
                await ws.send_str(json.dumps({"type": "input", "throttle": 2.0}))         # refused, counted
                await ws.send_str(json.dumps({"type": "input", "throttle": 0.25, "gear": 1, "steer": 0.1}))
                await ws.send_str(json.dumps({"type": "ping"}))                          # refused, counted
                await ws.close()      # the close handshake comes after the three, in order
            await asyncio.sleep(0)
            return got, server
        raise AssertionError("no server")

    (tmp_path / "True").mkdir()
    (tmp_path / "False").mkdir()
    got, server = asyncio.run(run(True))
    assert [(m.throttle, m.steer, m.source) for m in got] == [(0.25, 0.1, "browser")]
    assert server.counters.bad_inputs == 2 and "type 'input'" in server.counters.last_bad_input
    got, server = asyncio.run(run(False))
    assert got == [] and server.counters.inputs == 0


def test_minisim_av_serves_the_bus_to_a_browser_and_a_desk_drives(tmp_path: Path, procs: list[Proc]) -> None:
    """As a process on real Zenoh (127.0.0.1): vehicle/state and world/traffic published by the test reach a
    WebSocket client; the desk's input comes back on driver/input."""
    bus_port, http_port = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{bus_port}"
    p = Proc([sys.executable, "-m", "services.audio_visual", "--listen", ep, "--connect",
              "tcp/127.0.0.1:1", "--http-host", "127.0.0.1", "--http-port", str(http_port),
              "--page-dir", str(_dist(tmp_path)), "--driver-input", "--condition", "L-On"])
    procs.append(p)
    with Node("test", BusOptions(connect=(ep,))) as node:
        inputs: list[DriverInput] = []
        node.subscriber(node.keys.driver_input, DriverInput, inputs.append)
        vpub = node.publisher(node.keys.vehicle_state, VehicleState)
        tpub = node.publisher("minisim/world/traffic", WorldTraffic)

        async def body() -> dict[str, Any]:
            async with aiohttp.ClientSession() as http:
                async with asyncio.timeout(WAIT):
                    while True:       # the server is up when it answers
                        try:
                            ws = await http.ws_connect(f"http://127.0.0.1:{http_port}/ws")
                            break
                        except aiohttp.ClientError:
                            if p.p.poll() is not None:
                                raise AssertionError(p.p.stderr.read().decode() if p.p.stderr else "exited") from None
                            await asyncio.sleep(0.1)
                assert (await _until(ws, lambda m: True))["driver_input"] is True
                async with asyncio.timeout(WAIT):
                    while True:   # publish until the subscriptions it declared on connect deliver
                        vpub.put(VehicleState(t=3.0, speed=15.0, engine_rpm=1800.0, gear=3))
                        tpub.put(WorldTraffic(t=3.0))
                        try:
                            async with asyncio.timeout(0.2):
                                s = await _until(ws, lambda m: m["type"] == "state" and m["ego"].get("rpm"))
                            break
                        except TimeoutError:
                            continue
                while not inputs:
                    await ws.send_str(json.dumps({"type": "input", "throttle": 0.6, "brake": 0.0, "gear": 1}))
                    await asyncio.sleep(0.05)
                await ws.close()
                return s

        s = asyncio.run(body())
    assert s["dash"]["rpm"] == 1800.0 and s["dash"]["condition"] == "L-On"
    assert inputs[0].throttle == 0.6 and inputs[0].source == "browser"
