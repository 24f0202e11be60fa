"""The report renders in a real headless Chromium from the run folder (``file://``, no server): the verdict is the
first thing on the screen, in its colour, and every figure is decoded and drawn.

Needs ``chromium`` and Playwright (``make test`` installs both where it can); elsewhere skipped with the reason —
never in CI, where a missing browser is a failure."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from services.audio_visual.page import HEADLESS_CHROMIUM_ARGS
from services.launcher.report import write_report
from tests.browser import CHROMIUM, browser_missing, require_browser
from tests.launcher.test_report import synthetic_drive

require_browser("the report's browser test", browser_missing())

from playwright.sync_api import sync_playwright  # noqa: E402

OK_GREEN = (0xE8, 0xF5, 0xE9)       # .verdict.ok background (report.STYLE)
NOT_OK_RED = (0xFF, 0xEB, 0xEE)     # .verdict.notok background


def _run(tmp_path: Path, ok: bool) -> Path:
    run = tmp_path / ("ok" if ok else "bad")
    run.mkdir()
    synthetic_drive(run / "recording.mcap", seconds=20.0)
    up = {"ok": ok, "reasons": [] if ok else ["gateway_can: in mode fault (heartbeat lost) at the end"],
          "cabin": "cab0", "scenario": "platoon", "condition": "full", "algorithm": "classical", "duration_s": 20.0,
          "services": [], "verdict": {"drive_chain": {"answered": True, "mode": "running", "running_after_s": 1.0,
                                                      "faults": [], "watchdog_trips": 0, "missed_syncs": 1,
                                                      "late_syncs": 0}}}
    (run / "up.json").write_text(json.dumps(up))
    return write_report(run / "recording.mcap", run, up)


@pytest.mark.parametrize("ok", [True, False], ids=["ok", "not-ok"])
def test_the_first_screen_shows_the_verdict_and_the_figures_render(tmp_path: Path, ok: bool) -> None:
    from PIL import Image

    report = _run(tmp_path, ok)
    shot = tmp_path / "first_screen.png"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=list(HEADLESS_CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            page.goto(report.resolve().as_uri())
            page.wait_for_function("Array.from(document.images).every(i => i.complete)", timeout=60_000)
            verdict = page.locator("#verdict")
            box = verdict.bounding_box()
            text = verdict.inner_text()
            sizes = page.evaluate("Array.from(document.images).map(i => [i.naturalWidth, i.naturalHeight])")
            page.screenshot(path=str(shot))
        finally:
            browser.close()
    assert ("The drive worked" in text) if ok else ("did not work" in text)
    assert box is not None and box["y"] < 200 and box["height"] > 20          # at the top of the first screen
    assert len(sizes) >= 3 and all(w > 300 and h > 100 for w, h in sizes)   # every figure decoded
    img = np.asarray(Image.open(io.BytesIO(shot.read_bytes())).convert("RGB"))
    y, x = int(box["y"] + box["height"] / 2), int(box["x"] + 8)
    assert tuple(int(c) for c in img[y, x]) == (OK_GREEN if ok else NOT_OK_RED)
    # below the verdict, the first screen holds a figure or the at-a-glance table: not an empty page
    assert float(np.std(img[int(box["y"] + box["height"]) + 10:, :])) > 10
