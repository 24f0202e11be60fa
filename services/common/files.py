"""Reading the user's files for the CLIs and tools, with one-line errors (no Zenoh: cores' runners use it too)."""

from __future__ import annotations

import csv
import math
from pathlib import Path


class UsageError(Exception):
    """A user error detected after parsing (bad value, missing file); reported in one line, exit 2."""


def read_csv(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """Header (names stripped) and rows of a CSV file; a missing or unreadable file is a one-line UsageError."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            reader = csv.DictReader(fh)
            cols = [c.strip() for c in (reader.fieldnames or [])]
            reader.fieldnames = cols
            return cols, list(reader)
    except FileNotFoundError:
        raise UsageError(f"{p}: file not found") from None
    except OSError as exc:
        raise UsageError(f"{p}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise UsageError(f"{p}: not a readable CSV file: {exc}") from None


MAX_ABS = 1e7
"""The largest magnitude a number in an input file may have (as services.common.messages.PHYS_LIMIT: 1e308 in a
trace once made the cores overflow to inf and write NaN)."""


def number(text: object, where: str) -> float:
    """``text`` as a finite float with |x| ≤ :data:`MAX_ABS`, else a one-line UsageError naming ``where``."""
    try:
        v = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UsageError(f"{where} is not a number: {text!r}") from None
    if not math.isfinite(v) or abs(v) > MAX_ABS:
        raise UsageError(f"{where} must be finite and within ±{MAX_ABS:g}, got {text!r}")
    return v

