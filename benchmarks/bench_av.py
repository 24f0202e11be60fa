"""minisim-av: states pushed per second to each browser, the delay from a ``vehicle/state`` publish to a browser
receiving it (p50/p99), its CPU with no browser and with three, and the frames per second headless Chromium
renders the page at (software GL: a floor, not a display's figure).

The server is a child process; this process publishes ``vehicle/state`` at 250 Hz and ``world/traffic`` at
100 Hz (their rates in ``make run``) and is the browsers: three WebSocket clients, then one headless Chromium
page (Debian's, through Playwright) when both are there.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
import threading
import time
import urllib.request
from typing import Any

import aiohttp
import numpy as np

from benchmarks.common import Report, Row, free_port, no_report
from services.audio_visual.page import HEADLESS_CHROMIUM_ARGS, page_built
from services.common.bus import BusOptions, Node
from services.common.keys import WORLD_TRAFFIC
from services.common.loop import RateLoop
from services.common.messages import EgoHeadway, TrafficVehicle, VehicleState, WorldTraffic
from services.launcher.verdict import cpu_seconds

NAME = "av"
BROWSERS = 3


def _publish(node: Node, stop: threading.Event) -> None:
    vpub = node.publisher(node.keys.vehicle_state, VehicleState)
    tpub = node.publisher(WORLD_TRAFFIC, WorldTraffic)
    loop = RateLoop(250.0)
    k = 0
    while not stop.is_set():
        vpub.put(VehicleState(t=k * 0.004, x=20.0 * k * 0.004, speed=20.0, engine_rpm=2400.0, gear=3))
        if k % 5 == 0:   # 50 vehicles: a busy road
            cars = [TrafficVehicle(id=f"v{i}", x=20.0 * k * 0.004 + 15.0 * i, y=3.2 * (i % 2), speed=20.0)
                    for i in range(50)]
            tpub.put(WorldTraffic(t=k * 0.004, vehicles=cars,
                                  egos=[EgoHeadway(cabin="cab0", vehicle_id="v0", time_headway=1.2)]))
        k += 1
        loop.wait()


async def _browsers(url: str, seconds: float) -> tuple[list[int], list[float]]:
    """(states received by each client, delays publish → receipt [ms])."""
    counts = [0] * BROWSERS
    delays: list[float] = []

    async def one(i: int, http: aiohttp.ClientSession) -> None:
        async with http.ws_connect(url) as ws:
            end = time.monotonic() + seconds
            warm = time.monotonic() + 1.0      # the server subscribes on the first connection
            while time.monotonic() < end:
                try:
                    msg = await asyncio.wait_for(ws.receive_str(), timeout=max(0.01, end - time.monotonic()))
                except TimeoutError:
                    break
                now = time.time_ns()
                d = json.loads(msg)
                if d.get("type") == "state" and time.monotonic() > warm:
                    counts[i] += 1
                    stamp = d.get("ego", {}).get("stamp_ns") or 0
                    if stamp:
                        delays.append((now - stamp) / 1e6)

    async with aiohttp.ClientSession() as http:
        await asyncio.gather(*(one(i, http) for i in range(BROWSERS)))
    return counts, delays


def _fps(url: str, seconds: float) -> float | None:
    chromium = shutil.which("chromium")
    if chromium is None:
        return None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, headless=True, args=list(HEADLESS_CHROMIUM_ARGS))
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.goto(url)
        page.wait_for_function("() => window.minisim && window.minisim.debug().frames > 5", timeout=60_000)
        f0: Any = page.evaluate("window.minisim.debug().frames")
        t0 = time.monotonic()
        page.wait_for_timeout(seconds * 1000)
        f1: Any = page.evaluate("window.minisim.debug().frames")
        el = time.monotonic() - t0
        browser.close()
    return (int(f1) - int(f0)) / el


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    if not page_built():
        return [Row(NAME, "minisim-av", "not built", "", "make web")]
    seconds = 3.0 if quick else 10.0
    bus_port, http_port = free_port(), free_port()
    rows: list[Row] = []
    stop = threading.Event()
    with Node("bench", BusOptions(listen=(f"tcp/127.0.0.1:{bus_port}",), connect=())) as node:
        pub = threading.Thread(target=_publish, args=(node, stop), daemon=True)
        pub.start()
        proc = subprocess.Popen([sys.executable, "-m", "services.audio_visual", "--connect",
                                 f"tcp/127.0.0.1:{bus_port}", "--http-host", "127.0.0.1", "--http-port",
                                 str(http_port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            base = f"http://127.0.0.1:{http_port}"
            report("minisim-av: waiting for the page")
            deadline = time.monotonic() + 30
            while True:
                try:
                    urllib.request.urlopen(base + "/", timeout=1).close()
                    break
                except OSError:
                    if time.monotonic() > deadline or proc.poll() is not None:
                        return [Row(NAME, "minisim-av", "error", "", "did not serve the page")]
                    time.sleep(0.2)
            report("minisim-av: idle CPU")
            c0, t0 = cpu_seconds(proc.pid), time.monotonic()
            time.sleep(seconds)
            c1, t1 = cpu_seconds(proc.pid), time.monotonic()
            if c0 is not None and c1 is not None:
                rows.append(Row(NAME, "CPU, no browser", round(100 * (c1 - c0) / (t1 - t0), 1), "% of a core",
                                "subscribes to nothing while no browser is connected"))
            report(f"minisim-av: {BROWSERS} browsers")
            c0, t0 = cpu_seconds(proc.pid), time.monotonic()
            counts, delays = asyncio.run(_browsers(base.replace("http", "ws") + "/ws", seconds))
            c1, t1 = cpu_seconds(proc.pid), time.monotonic()
            rate = [c / (seconds - 1.0) for c in counts]
            rows.append(Row(NAME, "states pushed per browser", round(float(np.mean(rate)), 1), "/s",
                            f"{BROWSERS} browsers, --push-hz 60, vehicle/state 250 Hz, 50 vehicles"))
            if delays:
                p50, p99 = np.percentile(delays, [50, 99])
                rows.append(Row(NAME, "vehicle/state → browser p50", round(float(p50), 2), "ms", ""))
                rows.append(Row(NAME, "vehicle/state → browser p99", round(float(p99), 2), "ms",
                                "age of the newest sample on arrival (one every 4 ms)"))
            if c0 is not None and c1 is not None:
                rows.append(Row(NAME, f"CPU, {BROWSERS} browsers", round(100 * (c1 - c0) / (t1 - t0), 1),
                                "% of a core", ""))
            report("minisim-av: headless Chromium")
            fps = _fps(base + "/?view=center", seconds)
            rows.append(Row(NAME, "frames/s, headless Chromium", "no chromium" if fps is None else round(fps, 1),
                            "" if fps is None else "/s", "1280×720, software GL (SwiftShader)"))
        finally:
            stop.set()
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
            pub.join(5)
    return rows
