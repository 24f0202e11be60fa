"""Reading the user's files for the CLIs and tools, with one-line errors (no Zenoh: cores' runners use it too)."""

from __future__ import annotations

import csv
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
