"""The page in a real headless Chromium (Debian's, driven by Playwright), against minisim-av fed over real Zenoh by
this test: the lead car is drawn where it is, its brake lights light, the engine sound follows the rpm, the keyboard
drives in desk mode, three browsers at once, a server that goes away and comes back.

Needs the built page (``make web``) and ``chromium`` (``make test`` installs both where it can); elsewhere the tests
are skipped with the reason — never in CI, where a missing browser is a failure."""

from __future__ import annotations

import io
import json
import os
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import zenoh

from services.audio_visual.page import DIST_DIR, HEADLESS_CHROMIUM_ARGS, page_built
from services.common.bus import BusOptions, Node
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC
from services.common.loop import RateLoop
from services.common.messages import (
    DriverInput,
    EgoHeadway,
    LaneShape,
    RoadGeometry,
    TrafficVehicle,
    VehicleState,
    WorldTraffic,
    encode,
)
from tests.browser import CHROMIUM, browser_missing, require_browser
from tests.conftest import Proc, free_port

WAIT_MS = 60_000  # a loaded CI machine renders WebGL in software
CHROMIUM_ARGS = list(HEADLESS_CHROMIUM_ARGS)
W, H = 640, 360
LEAD_GAP_M = 20.0


require_browser("the page's browser tests",
                ("" if page_built() else f"the page is not built in {DIST_DIR} (make web)") or browser_missing())

from playwright.sync_api import Browser, Page, sync_playwright  # noqa: E402


@dataclass
class World:
    """What the test publishes at 50 Hz: the ego at x = 0 heading +x, and a lead car ``LEAD_GAP_M`` ahead."""

    rpm: float = 2400.0
    lead: bool = True
    brake: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def set(self, **kw: Any) -> None:
        with self.lock:
            for k, v in kw.items():
                setattr(self, k, v)

    def messages(self, t: float) -> tuple[VehicleState, WorldTraffic]:
        with self.lock:
            rpm, lead, brake = self.rpm, self.lead, self.brake
        vs = VehicleState(t=t, x=0.0, y=0.0, z=0.55, speed=20.0, vx=20.0, engine_rpm=rpm, gear=3)
        cars = [TrafficVehicle(id="ego_cab0", x=0.0, y=0.0, speed=20.0)]
        if lead:
            cars.append(TrafficVehicle(id="lead", x=LEAD_GAP_M + 4.5, y=0.0, speed=20.0, brake_light=brake))
        tr = WorldTraffic(t=t, vehicles=cars, egos=[EgoHeadway(cabin="cab0", vehicle_id="ego_cab0",
                                                               leader_id="lead" if lead else "",
                                                               time_headway=1.0 if lead else None)])
        return vs, tr


ROAD = RoadGeometry(scenario="test", lanes=[LaneShape(id="e_0", xs=[-100.0, 900.0], ys=[0.0, 0.0]),
                                            LaneShape(id="e_1", xs=[-100.0, 900.0], ys=[3.2, 3.2])])


@dataclass
class Stack:
    node: Node
    world: World
    url: str
    av: Proc
    argv: list[str]
    inputs: list[DriverInput]


@pytest.fixture
def stack(procs: list[Proc]) -> Iterator[Stack]:
    bus_port, http_port = free_port(), free_port()
    argv = [sys.executable, "-m", "services.audio_visual", "--connect", f"tcp/127.0.0.1:{bus_port}",
            "--http-host", "127.0.0.1", "--http-port", str(http_port), "--driver-input", "--condition", "S-On"]
    with Node("test", BusOptions(listen=(f"tcp/127.0.0.1:{bus_port}",), connect=())) as node:
        road = encode(ROAD)

        def on_road(query: zenoh.Query) -> None:
            query.reply(WORLD_ROAD, road, encoding=zenoh.Encoding.APPLICATION_JSON)

        queryable = node.session.declare_queryable(WORLD_ROAD, on_road)
        inputs: list[DriverInput] = []
        node.subscriber(node.keys.driver_input, DriverInput, inputs.append)
        vpub = node.publisher(node.keys.vehicle_state, VehicleState)
        tpub = node.publisher(WORLD_TRAFFIC, WorldTraffic)
        world = World()
        stop = threading.Event()

        def publish() -> None:
            loop = RateLoop(50.0)      # pacing only: the page shows the newest state whatever the rate
            k = 0
            while not stop.is_set():
                vs, tr = world.messages(k * 0.02)
                vpub.put(vs)
                tpub.put(tr)
                k += 1
                loop.wait()

        th = threading.Thread(target=publish, daemon=True)
        th.start()
        av = Proc(argv)
        procs.append(av)
        url = f"http://127.0.0.1:{http_port}"
        _serving(url, av)
        try:
            yield Stack(node, world, url, av, argv, inputs)
        finally:
            stop.set()
            th.join(5)
            queryable.undeclare()


def _serving(url: str, proc: Proc) -> None:
    """Until minisim-av answers HTTP (it binds its port after its bus session is up); fails if it exits."""
    deadline = time.monotonic() + WAIT_MS / 1000
    while True:
        try:
            urllib.request.urlopen(url + "/", timeout=1).close()
            return
        except OSError:
            assert proc.p.poll() is None, proc.p.stderr.read().decode() if proc.p.stderr else "exited"
            assert time.monotonic() < deadline, "minisim-av does not serve the page"
            time.sleep(0.05)   # polling interval of a readiness check, not a synchronisation


def _debug(page: Page) -> dict[str, Any]:
    out: dict[str, Any] = page.evaluate("window.minisim.debug()")
    return out


def _wait(page: Page, js: str) -> None:
    page.wait_for_function(f"() => {{ const d = window.minisim && window.minisim.debug(); return d && ({js}); }}",
                           timeout=WAIT_MS)


def _open(browser: Browser, url: str) -> Page:
    page = browser.new_page(viewport={"width": W, "height": H})
    page.goto(url + "/?view=center")
    _wait(page, "d.connected && d.frames > 2")
    return page


def _pixels(page: Page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=np.int16)


def _centre(img: np.ndarray) -> np.ndarray:
    """Where a car 20 m ahead on the ego's lane is drawn: the middle fifth across, around the horizon."""
    return img[int(H * 0.35):int(H * 0.75), int(W * 0.4):int(W * 0.6)]


def _red(img: np.ndarray) -> int:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.count_nonzero((r > 180) & (g < 90) & (b < 90)))


def test_the_view_shows_the_lead_car_ahead_and_its_brake_lights(stack: Stack) -> None:
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = _open(browser, stack.url)
        _wait(page, "d.vehicles === 1 && d.speed_kmh_shown === 72 && d.brake_lights_on === 0")
        with_lead = _pixels(page)
        if os.environ.get("MINISIM_SCREENSHOT"):     # the README's picture: MINISIM_SCREENSHOT=FILE.png
            page.set_viewport_size({"width": 1280, "height": 720})
            page.wait_for_timeout(500)
            page.screenshot(path=os.environ["MINISIM_SCREENSHOT"])
            page.set_viewport_size({"width": W, "height": H})
            page.wait_for_timeout(500)
            with_lead = _pixels(page)
        stack.world.set(lead=False)
        _wait(page, "d.vehicles === 0")
        page.wait_for_timeout(200)    # the frame after the state: requestAnimationFrame has drawn it
        without = _pixels(page)
        changed = np.abs(_centre(with_lead) - _centre(without)).sum(axis=2) > 60
        assert changed.mean() > 0.03, changed.mean()          # the car covers part of the centre of the view
        # ... and only there: the rest of the view is the same road and sky (the dashboard below it changes: no
        # leader, no headway)
        view = slice(0, int(H * 0.8))
        whole = np.abs(with_lead[view] - without[view]).sum(axis=2) > 60
        assert whole.sum() <= 1.05 * changed.sum() + 50, (whole.sum(), changed.sum())
        stack.world.set(lead=True, brake=True)
        _wait(page, "d.vehicles === 1 && d.brake_lights_on === 1")
        page.wait_for_timeout(200)
        braking = _pixels(page)
        assert _red(_centre(braking)) > _red(_centre(with_lead)) + 10
        browser.close()


def test_the_engine_sound_follows_the_rpm(stack: Stack) -> None:
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = _open(browser, stack.url)
        page.click("#sound")                                   # a user gesture starts the AudioContext
        _wait(page, "d.audio_running")
        for rpm in (3000.0, 1500.0):
            stack.world.set(rpm=rpm)
            f = rpm / 60.0 * 4 / 2                             # four-stroke, four cylinders: firing frequency
            _wait(page, f"Math.abs(d.engine_hz - {f}) <= 0.02 * {f}")
        browser.close()


def test_the_keyboard_drives_in_desk_mode(stack: Stack) -> None:
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = _open(browser, stack.url)
        page.keyboard.down("ArrowUp")
        deadline = time.monotonic() + WAIT_MS / 1000
        while not any(m.throttle >= 0.5 and m.source == "browser" for m in stack.inputs):
            assert time.monotonic() < deadline, [m.throttle for m in stack.inputs[-5:]]
            page.wait_for_timeout(50)
        page.keyboard.up("ArrowUp")
        page.keyboard.down("ArrowDown")
        n = len(stack.inputs)
        while not any(m.brake >= 0.5 and m.throttle == 0.0 for m in stack.inputs[n:]):
            assert time.monotonic() < deadline
            page.wait_for_timeout(50)
        page.keyboard.up("ArrowDown")
        assert _debug(page)["inputs_sent"] >= len(stack.inputs) > 0
        browser.close()


def test_three_browsers_at_once_and_a_server_that_comes_back(stack: Stack, procs: list[Proc]) -> None:
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        pages = [_open(browser, stack.url) for _ in range(3)]
        for p in pages:
            seq = _debug(p)["last_seq"] or 0
            _wait(p, f"d.last_seq > {seq}")
        stack.av.end()
        for p in pages:
            _wait(p, "!d.connected")
        before = [_debug(p)["messages"] for p in pages]
        again = Proc(stack.argv)
        procs.append(again)
        for p, n in zip(pages, before, strict=True):
            _wait(p, f"d.connected && d.messages > {n + 2} && d.vehicles === 1")
        assert json.loads(pages[0].text_content("#minisim-debug") or "{}")["view"] == "center"
        browser.close()
