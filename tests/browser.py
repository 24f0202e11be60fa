"""Debian's headless Chromium driven by Playwright, for the tests of the pages (the driver's view, the report)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def browser_missing() -> str:
    """Why the browser cannot run here ('' when it can)."""
    if not Path(CHROMIUM).exists():
        return "chromium is missing (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is missing (pip install -e '.[dev]')"
    return ""


def require_browser(what: str, missing: str) -> None:
    """Skip the calling test module with ``missing`` as the reason — in CI, where a missing browser is a failure,
    raise instead."""
    if missing:
        if os.environ.get("CI"):
            raise RuntimeError(f"{what} cannot run in CI: {missing}")
        pytest.skip(missing, allow_module_level=True)
