"""The emulated drives of a cabin from its files: one :class:`DriveAxis` per axis, with the object dictionary of
its EDS (``config/drives/<axis>.eds``) and the plant of ``config/platform.toml``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from services.drives import objects as ob
from services.drives.emulator import DriveAxis
from services.platform import plant


def parse_axes(text: str) -> list[str]:
    """``"rail,seat"`` → ``["rail", "seat"]``; ValueError unless distinct names among rail, seat, wheel."""
    names = [a.strip() for a in text.split(",") if a.strip()]
    if not names or any(a not in ob.AXES for a in names) or len(set(names)) != len(names):
        raise ValueError(f"--axes: expected distinct names among {', '.join(ob.AXES)}, got {text!r}")
    return names


def make_axes(names: Sequence[str] = ob.AXES, platform: str | Path | None = None,
              eds_dir: str | Path | None = None, seed: int = 0) -> list[DriveAxis]:
    """The drives ``names``; ValueError (bad seed, folder, EDS or platform file) with a one-line reason."""
    if seed < 0:
        raise ValueError(f"--seed must be >= 0, got {seed}")
    params: dict[str, plant.PlantParams] = dict(zip(ob.AXES, plant.load_platform(platform), strict=True))
    folder = Path(eds_dir) if eds_dir else None
    if folder is not None and not folder.is_dir():
        raise ValueError(f"--eds-dir {folder}: not a directory")
    axes = []
    for name in names:
        try:
            od = ob.load_od(name, folder)
        except FileNotFoundError:
            raise ValueError(f"EDS file not found: {ob.eds_path(name, folder)}") from None
        except Exception as exc:
            raise ValueError(f"{ob.eds_path(name, folder)}: cannot load: {exc}") from None
        axes.append(DriveAxis(name, params[name], od, seed=seed))
    return axes
