"""Where the built web page is, and whether it is (no aiohttp: ``minisim up`` asks before starting minisim-av)."""

from __future__ import annotations

from pathlib import Path

from services.common.cli import UsageError

WEB_DIR = Path(__file__).resolve().parent / "web"
DIST_DIR = WEB_DIR / "dist"
"""The built page (``npm ci && npm run build`` in WEB_DIR; ``make web``)."""


class PageMissing(UsageError):
    """The page was not built: the one line says how to build it."""


def page_built(dist: Path = DIST_DIR) -> bool:
    return (dist / "index.html").is_file() and (dist / "app.js").is_file()


def check_dist(dist: Path) -> None:
    if not page_built(dist):
        raise PageMissing(f"the page is not built in {dist}: run `make web` (needs node and npm: apt-get install "
                          "nodejs npm)")


HEADLESS_CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                          "--disable-background-networking", "--disable-component-update", "--disable-sync",
                          "--no-first-run", "--autoplay-policy=no-user-gesture-required")
"""Debian's Chromium headless on a machine without a screen or a network beyond the lab (the page's tests and
``make bench``): software WebGL, no background connections, sound without a click."""

__all__ = ["DIST_DIR", "HEADLESS_CHROMIUM_ARGS", "WEB_DIR", "PageMissing", "check_dist", "page_built"]
