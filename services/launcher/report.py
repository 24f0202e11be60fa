"""``minisim report``: an HTML report of a run folder or a recording (figures as PNG, tables as HTML).

What it shows:

* the services of the run (from ``up.json``): alive after, exit status, failures;
* every channel of the recording: messages, mean rate, bus latency (``log_time − publish_time``, i.e.
  recorder receive time minus the publisher's ``stamp_ns``; both wall clocks, so across machines it includes
  their offset) p50 / p99 / max;
* time series of the quantities a person looks at first, per message type (speed, rail position, seat angle,
  gap and headway, …), against simulation time ``t``.
"""

from __future__ import annotations

import html
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.common import messages
from services.common.cli import Parser, UsageError, parse, run_cli
from services.common.keys import WORLD_TRAFFIC
from services.common.record import read_messages

# Message type → (field, label with unit, scale) of the curves worth plotting (units at the edge: km/h, deg).
PLOTS: dict[str, list[tuple[str, str, float]]] = {
    "VehicleState": [("speed", "speed [km/h]", 3.6), ("ax", "longitudinal acceleration [m/s²]", 1.0),
                     ("ay", "lateral acceleration [m/s²]", 1.0), ("engine_rpm", "engine speed [rpm]", 1.0)],
    "DriverInput": [("throttle", "throttle [-]", 1.0), ("brake", "brake [-]", 1.0),
                    ("steer", "steering-wheel angle [deg]", 180 / math.pi)],
    "PlatformSetpoint": [("position", "rail position [m]", 1.0), ("acceleration", "rail acceleration [m/s²]", 1.0),
                         ("tilt", "tilt [deg]", 180 / math.pi)],
    "SeatSetpoint": [("angle", "seat angle [deg]", 180 / math.pi)],
    "HapticsTorque": [("torque", "wheel torque [N·m]", 1.0)],
}


@dataclass
class ChannelSummary:
    topic: str
    schema: str
    messages: int = 0
    duration_s: float = 0.0
    rate_hz: float = 0.0
    latency_ms: tuple[float, float, float] | None = None
    series: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)


def summarise(recording: Path) -> list[ChannelSummary]:
    """Counts, rates, latency percentiles and plot series of every channel of ``recording``."""
    chans: dict[str, ChannelSummary] = {}
    log_times: dict[str, list[int]] = {}
    lat: dict[str, list[int]] = {}
    decoders: dict[str, Any] = {}
    for r in read_messages(recording):
        ch = chans.get(r.topic)
        if ch is None:
            ch = chans[r.topic] = ChannelSummary(r.topic, r.schema_name or "(raw)")
            log_times[r.topic] = []
            lat[r.topic] = []
            type_name = r.schema_name.removeprefix("minisim.") if r.schema_name.startswith("minisim.") else ""
            if type_name in PLOTS and type_name in messages.MESSAGE_TYPES:
                decoders[r.topic] = (messages.MESSAGE_TYPES[type_name], PLOTS[type_name])
                ch.series = {f: ([], []) for f, _, _ in PLOTS[type_name]}
        ch.messages += 1
        log_times[r.topic].append(r.log_time)
        if r.publish_time != r.log_time:
            lat[r.topic].append(r.log_time - r.publish_time)
        dec = decoders.get(r.topic)
        if dec is not None:
            try:
                msg = messages.decode(r.data, dec[0])
            except messages.DecodeError:
                continue
            for f, _, scale in dec[1]:
                xs, ys = ch.series[f]
                xs.append(msg.t)
                ys.append(float(getattr(msg, f)) * scale)
    for topic, ch in chans.items():
        lt = log_times[topic]
        ch.duration_s = (lt[-1] - lt[0]) / 1e9 if len(lt) > 1 else 0.0
        ch.rate_hz = (len(lt) - 1) / ch.duration_s if ch.duration_s > 0 else 0.0
        if lat[topic]:
            v = np.asarray(lat[topic], dtype=np.float64) / 1e6
            p50, p99 = np.percentile(v, [50, 99])
            ch.latency_ms = (float(p50), float(p99), float(v.max()))
    return sorted(chans.values(), key=lambda c: c.topic)


def _plot_series(ch: ChannelSummary, path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {f: label for plots in PLOTS.values() for f, label, _ in plots}
    curves = [(f, xs, ys) for f, (xs, ys) in ch.series.items() if xs]
    if not curves:
        return False
    fig, axes = plt.subplots(len(curves), 1, figsize=(9, 2.2 * len(curves)), sharex=True, squeeze=False)
    for ax, (f, xs, ys) in zip(axes[:, 0], curves, strict=True):
        ax.plot(xs, ys, lw=1.0)
        ax.set_ylabel(labels.get(f, f), fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("simulation time t [s]")
    fig.suptitle(ch.topic, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _fmt(v: float | None, nd: int = 2) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def write_report(recording: Path | None, out_dir: Path, up_doc: dict[str, Any] | None = None) -> Path:
    """Write ``out_dir/report.html`` (+ PNG figures) and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>minisim report</title>",
             "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}td:first-child,th:first-child"
             "{text-align:left}.bad{color:#b00}</style></head><body><h1>minisim run report</h1>"]
    if up_doc is not None:
        ok = up_doc.get("ok")
        parts.append(f"<p>Cabin <b>{html.escape(str(up_doc.get('cabin')))}</b>, "
                     f"{up_doc.get('duration_s', 0):.1f} s, "
                     f"{'<b>all services ran and stopped cleanly</b>' if ok else '<b class=bad>failed</b>'}.</p>")
        if up_doc.get("missing"):
            parts.append("<p>Not yet implemented (not started): "
                         + html.escape(", ".join(up_doc["missing"])) + "</p>")
        parts.append("<h2>Services</h2><table><tr><th>service</th><th>alive after [s]</th><th>exit status</th>"
                     "<th>failure</th></tr>")
        for s in up_doc.get("services", []):
            cls = " class=bad" if s.get("failure") else ""
            parts.append(f"<tr{cls}><td>{html.escape(s['name'])}</td><td>{_fmt(s.get('alive_after_s'))}</td>"
                         f"<td>{s.get('exit_code')}</td><td>{html.escape(s.get('failure') or '')}</td></tr>")
        parts.append("</table>")
    if recording is not None:
        chans = summarise(recording)
        total = sum(c.messages for c in chans)
        parts.append(f"<h2>Recording</h2><p>{html.escape(str(recording))}: {total} messages on "
                     f"{len(chans)} channels.</p>")
        if chans:
            parts.append("<table><tr><th>key</th><th>schema</th><th>messages</th><th>rate [Hz]</th>"
                         "<th>latency p50 [ms]</th><th>p99 [ms]</th><th>max [ms]</th></tr>")
            for c in chans:
                p50, p99, mx = c.latency_ms or (None, None, None)
                parts.append(f"<tr><td>{html.escape(c.topic)}</td><td>{html.escape(c.schema)}</td>"
                             f"<td>{c.messages}</td><td>{c.rate_hz:.1f}</td><td>{_fmt(p50, 3)}</td>"
                             f"<td>{_fmt(p99, 3)}</td><td>{_fmt(mx, 3)}</td></tr>")
            parts.append("</table><p>Latency: recorder receive time minus the publisher's stamp (wall clocks).</p>")
        for i, c in enumerate(chans):
            png = out_dir / f"channel_{i:02d}.png"
            if _plot_series(c, png):
                parts.append(f"<h3>{html.escape(c.topic)}</h3><img src='{png.name}' alt='{html.escape(c.topic)}'>")
        if any(c.topic == WORLD_TRAFFIC for c in chans):
            parts.extend(_headway_section(recording, out_dir, str((up_doc or {}).get("cabin") or "cab0")))
        if not chans:
            parts.append("<p>No messages were recorded.</p>")
    if up_doc is not None and any(sv.get("name") == "haptics" for sv in up_doc.get("services", [])):
        parts.extend(_wheel_section(out_dir))
    parts.append("</body></html>")
    path = out_dir / "report.html"
    path.write_text("\n".join(parts))
    return path


def _headway_section(recording: Path, out_dir: Path, cabin: str) -> list[str]:
    """Gap / headway figure and the headway metrics of ``cabin``'s ego (services.traffic.metrics)."""
    from services.traffic.cli import recorded_series
    from services.traffic.plots import plot_headway

    series, _, _ = recorded_series(recording, cabin)
    if series.t.size < 2:
        return [f"<p>No traffic samples of the ego of {html.escape(cabin)}.</p>"]
    m = series.metrics()
    png = plot_headway(series, m, out_dir / "headway.png", title=cabin)
    rows = [("mean time headway [s]", _fmt(m.mean_headway_time_s)), ("SD time headway [s]", _fmt(m.sd_headway_time_s)),
            ("mean distance headway [m]", _fmt(m.mean_distance_headway_m, 1)),
            ("VARdec [m²/s⁴]", _fmt(m.var_deceleration, 3)), ("min TTC [s]", _fmt(m.min_ttc_s)),
            ("collisions", str(m.collisions)), ("car-following [s]", _fmt(m.following_s, 1))]
    return [f"<h2>Headway ({html.escape(cabin)})</h2><table>"
            + "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)
            + f"</table><img src='{png.name}' alt='gap and headway'>"]


def _wheel_section(out_dir: Path) -> list[str]:
    """The haptic wheel's model figure: released at 60 km/h from 30°, with the passivity observer's energy."""
    from services.haptics.plots import plot_wheel_return, simulate_wheel_return, wheel_return_figures

    r = simulate_wheel_return()
    energy = wheel_return_figures(r)["min_energy_j"]
    png = plot_wheel_return(out_dir / "wheel_return.png", r)
    return [f"<h2>Steering wheel (haptics model)</h2><p>Released at 60 km/h from 30° of wheel angle with the "
            f"run's haptics parameters (closed loop with the emulated wheel axis, 1 kHz); lowest observed energy "
            f"{energy if isinstance(energy, float) else min(energy):.3g} J.</p>"
            f"<img src='{png.name}' alt='wheel return'>"]


def report_parser(prog: str = "minisim report") -> Parser:
    p = Parser(prog=prog, description="HTML report (tables + PNG figures) of a run folder or an MCAP recording.")
    p.add_argument("source", metavar="RUN_DIR|FILE.mcap", help="a folder written by minisim up, or a recording")
    p.add_argument("--out", metavar="DIR", default=None, help="where to write report.html (default: beside it)")
    return p


def report_main(argv: Sequence[str] | None = None, prog: str = "minisim report") -> int:
    args = parse(report_parser(prog), argv)

    def body() -> int:
        src = Path(args.source)
        up_doc: dict[str, Any] | None = None
        if src.is_dir():
            up_json = src / "up.json"
            if up_json.exists():
                try:
                    up_doc = json.loads(up_json.read_text())
                except json.JSONDecodeError as exc:
                    raise UsageError(f"{up_json}: invalid JSON: {exc}") from None
            rec_name = (up_doc or {}).get("recording")
            recording: Path | None = Path(rec_name) if rec_name else src / "recording.mcap"
            if recording is not None and not recording.exists():
                recording = None
            if up_doc is None and recording is None:
                raise UsageError(f"{src} holds neither up.json nor recording.mcap")
            out = Path(args.out) if args.out else src
        elif src.exists():
            recording, out = src, Path(args.out) if args.out else src.parent
        else:
            raise UsageError(f"{src}: no such file or folder")
        path = write_report(recording, out, up_doc)
        print(f"report: {path}")
        return 0

    return run_cli(prog, body)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(report_main())
