"""Trace files of the cueing tools: read a vehicle trace CSV, resample it, write cue tables.

This is the I/O edge of the cueing service (the cores never touch files).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.common.files import MAX_ABS, UsageError, number, read_csv
from services.cueing.lti import FloatArray


@dataclass(frozen=True)
class Trace:
    """A vehicle trace on a uniform time grid."""

    t: FloatArray
    ax: FloatArray
    pitch_rate: FloatArray | None
    dropped_rows: int
    """Input rows whose ax (or pitch_rate) was not a finite number: left out before resampling."""

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else 0.0


MAX_SAMPLES = 20_000_000
"""A resampled trace longer than this is refused (a trace spanning 10⁷ s once ran unbounded)."""


def read_trace(path: str | Path, rate_hz: float) -> Trace:
    """Read ``t`` [s], ``ax`` [m/s²] (and optional ``pitch_rate`` [rad/s]) and resample linearly at ``rate_hz``."""
    if not rate_hz > 0 or not math.isfinite(rate_hz):
        raise UsageError(f"--rate must be a positive number of Hz, got {rate_hz}")
    p = Path(path)
    cols, rows = read_csv(p)
    if "t" not in cols or "ax" not in cols:
        raise UsageError(f"{p}: the header must name the columns t and ax (found: {', '.join(cols) or 'none'})")
    has_pitch = "pitch_rate" in cols
    ts: list[float] = []
    axs: list[float] = []
    prs: list[float] = []
    dropped = 0
    for i, row in enumerate(rows, start=2):
        t = number(row.get("t"), f"{p}: line {i}: t")
        if ts and t <= ts[-1]:
            raise UsageError(f"{p}: line {i}: t must increase (t={t} after {ts[-1]})")
        try:
            a = float(row["ax"])
            pr = float(row["pitch_rate"]) if has_pitch else 0.0
        except (TypeError, ValueError):
            raise UsageError(f"{p}: line {i}: ax/pitch_rate is not a number") from None
        if not (math.isfinite(a) and math.isfinite(pr)):
            dropped += 1
            continue
        if abs(a) > MAX_ABS or abs(pr) > MAX_ABS:
            raise UsageError(f"{p}: line {i}: ax/pitch_rate must be within ±{MAX_ABS:g}")
        ts.append(t)
        axs.append(a)
        prs.append(pr)
    if len(ts) < 2:
        raise UsageError(f"{p}: needs at least two rows with finite t and ax")
    t_in = np.asarray(ts)
    n = math.floor((t_in[-1] - t_in[0]) * rate_hz + 1e-9) + 1
    if n > MAX_SAMPLES:
        raise UsageError(f"{p}: {t_in[-1] - t_in[0]:g} s at {rate_hz:g} Hz is {n} samples (at most {MAX_SAMPLES})")
    grid = t_in[0] + np.arange(n) / rate_hz
    ax = np.interp(grid, t_in, np.asarray(axs))
    pitch = np.interp(grid, t_in, np.asarray(prs)) if has_pitch else None
    return Trace(grid, ax, pitch, dropped)


OUTPUT_COLUMNS = ("t", "ax_vehicle", "x", "v", "a", "tilt", "tilt_rate", "f_vehicle", "f_sim",
                  "perceived_vehicle", "perceived_sim")


def write_table(path: str | Path, columns: tuple[str, ...], data: FloatArray) -> None:
    """CSV with a header; ``data`` has one column per name (SI units; angles in rad)."""
    p = Path(path)
    if not p.parent.is_dir():
        raise UsageError(f"cannot write {p}: folder {p.parent} does not exist")
    np.savetxt(p, data, delimiter=",", header=",".join(columns), comments="", fmt="%.9g")
