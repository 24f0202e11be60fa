"""Figures of a car-following run: gap, time headway, speeds and TTC over time, car-following phases shaded.

Used by ``minisim traffic simulate --plot``, ``minisim traffic metrics --plot`` and the run report. Units at
the edge: km/h for speeds, seconds and metres otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.traffic.metrics import EgoSeries, HeadwayMetrics, HeadwayParams, car_following_mask


def _fmt(v: float | None, unit: str, nd: int = 2) -> str:
    return "–" if v is None else f"{v:.{nd}f} {unit}"


def plot_headway(series: EgoSeries, m: HeadwayMetrics, path: str | Path, title: str = "",
                 p: HeadwayParams | None = None) -> Path:
    """Write a PNG of ``series`` with the figures of ``m`` in the title; returns its path."""
    p = p or HeadwayParams()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series.t
    follow = car_following_mask(t, series.gap, series.ego_speed, p)
    ht = series.time_headway(p)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        closing = series.ego_speed - series.lead_speed
        ttc = np.where(np.isfinite(series.gap) & (series.gap > 0) & (closing > 0), series.gap / closing, np.nan)
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    panels = [
        (axes[0], [(series.gap, "gap (bumper to bumper)")], "gap [m]"),
        (axes[1], [(ht, "time headway")], "time headway [s]"),
        (axes[2], [(series.ego_speed * 3.6, "ego"), (series.lead_speed * 3.6, "leader")], "speed [km/h]"),
        (axes[3], [(ttc, "TTC (closing only)")], "TTC [s]"),
    ]
    edges = np.flatnonzero(np.diff(np.concatenate(([False], follow, [False])).astype(np.int8)))
    for ax, curves, label in panels:
        for y, name in curves:
            ax.plot(t, y, lw=1.0, label=name)
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            ax.axvspan(t[a], t[min(b, t.size - 1)], color="tab:green", alpha=0.08, lw=0)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
        if len(curves) > 1:
            ax.legend(fontsize=7, loc="upper right")
    if m.mean_headway_time_s is not None:
        axes[1].axhline(m.mean_headway_time_s, color="tab:red", lw=0.8, ls="--", label="mean HT")
        axes[1].legend(fontsize=7, loc="upper right")
    axes[3].set_ylim(0, 20)
    axes[-1].set_xlabel("simulation time t [s]  (shaded: car-following phases)")
    fig.suptitle(f"{title}  HT {_fmt(m.mean_headway_time_s, 's')} ± {_fmt(m.sd_headway_time_s, 's')}, "
                 f"VARdec {_fmt(m.var_deceleration, 'm²/s⁴', 3)}, min TTC {_fmt(m.min_ttc_s, 's')}, "
                 f"collisions {m.collisions}", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
