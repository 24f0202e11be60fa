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
from services.common.keys import WORLD_TRAFFIC, CabinKeys
from services.common.record import MCAP_MAGIC, read_messages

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


@dataclass
class Tracking:
    """The rail's Kalman-filtered position (``drives/state``) against the cueing setpoint at the same ``t``, over
    the samples where the gateway was ``running``."""

    t: np.ndarray
    position: np.ndarray
    setpoint: np.ndarray
    rms_m: float
    max_abs_m: float

    def figures(self) -> dict[str, float | int]:
        return {"rail_tracking_rms_m": round(self.rms_m, 6), "rail_max_abs_m": round(self.max_abs_m, 6),
                "rail_tracking_samples": int(self.t.size)}


def rail_tracking(recording: Path, cabin: str) -> Tracking | None:
    """None when the recording has no running rail samples with a setpoint around them."""
    keys = CabinKeys(cabin)
    sp_key, ds_key = keys.platform_setpoint, keys.drives_state
    sp_t: list[float] = []
    sp_x: list[float] = []
    ds_t: list[float] = []
    ds_x: list[float] = []
    sp_dec = messages.decoder(messages.PlatformSetpoint)
    ds_dec = messages.decoder(messages.DrivesState)
    for m in read_messages(recording, topics=(sp_key, ds_key)):
        try:
            if m.topic == sp_key:
                p = sp_dec.decode(m.data)
                sp_t.append(p.t)
                sp_x.append(p.position)
            else:
                d = ds_dec.decode(m.data)
                if d.mode == "running":
                    rail = next((a for a in d.axes if a.name == "rail"), None)
                    if rail is not None:
                        ds_t.append(d.t)
                        ds_x.append(rail.position)
        except Exception:       # a malformed payload is the recorder's business: skip it here
            continue
    if len(sp_t) < 2 or not ds_t:
        return None
    st, sx = np.asarray(sp_t), np.asarray(sp_x)
    order = np.argsort(st, kind="stable")
    st, sx = st[order], sx[order]
    t, x = np.asarray(ds_t), np.asarray(ds_x)
    inside = (t >= st[0]) & (t <= st[-1])
    if not inside.any():
        return None
    t, x = t[inside], x[inside]
    ref = np.interp(t, st, sx)
    err = x - ref
    return Tracking(t=t, position=x, setpoint=ref, rms_m=float(np.sqrt(np.mean(err**2))),
                    max_abs_m=float(np.max(np.abs(x))))


def _plot_tracking(tr: Tracking, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True)
    a1.plot(tr.t, tr.setpoint * 1e3, label="cueing setpoint", lw=1)
    a1.plot(tr.t, tr.position * 1e3, label="platform (Kalman)", lw=1)
    a1.set_ylabel("rail [mm]")
    a1.legend(loc="upper right")
    a2.plot(tr.t, (tr.position - tr.setpoint) * 1e3, lw=0.8, color="C3")
    a2.set_ylabel("error [mm]")
    a2.set_xlabel("simulation time [s]")
    a1.set_title(f"rail tracking: RMS {tr.rms_m * 1e3:.2f} mm over {tr.t.size} samples while running")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _verdict_section(up_doc: dict[str, Any]) -> list[str]:
    v = up_doc.get("verdict") or {}
    ok = bool(up_doc.get("ok"))
    head = ("<p><b>The drive worked</b>: every service ran to the end and the drive chain ran.</p>" if ok else
            "<p><b class=bad>The drive did not work.</b></p>")
    parts = [head]
    reasons = up_doc.get("reasons") or []
    if reasons:
        parts.append("<ul>" + "".join(f"<li class=bad>{html.escape(str(r))}</li>" for r in reasons) + "</ul>")
    dc = v.get("drive_chain")
    if isinstance(dc, dict) and dc.get("answered"):
        modes = ", ".join(f"{m} {s:g} s" for m, s in dc.get("seconds_in_mode", {}).items())
        track = dc.get("rail_tracking_rms_m")
        parts.append(
            "<h2>Drive chain</h2><table>"
            f"<tr><td>gateway mode at the end</td><td>{html.escape(str(dc.get('mode')))}</td></tr>"
            f"<tr><td>running after [s]</td><td>{_fmt(dc.get('running_after_s'))}</td></tr>"
            f"<tr><td>seconds in each mode</td><td>{html.escape(modes)}</td></tr>"
            f"<tr><td>faults</td><td>{html.escape('; '.join(dc.get('faults', [])) or 'none')}</td></tr>"
            f"<tr><td>watchdog trips</td><td>{dc.get('watchdog_trips')}</td></tr>"
            f"<tr><td>lost / late SYNCs</td><td>{dc.get('missed_syncs')} / {dc.get('late_syncs')}</td></tr>"
            f"<tr><td>rail tracking RMS [mm]</td><td>{_fmt(track * 1e3 if track is not None else None)}</td></tr>"
            + "".join(f"<tr><td>driver → CAN, {axis} p50 / p99 [ms]</td><td>{_fmt(lat.get(f'{axis}_ms_p50'))} / "
                      f"{_fmt(lat.get(f'{axis}_ms_p99'))}</td></tr>"
                      for lat in [dc.get("driver_to_can_ms", {})] for axis in ("rail", "wheel")
                      if f"{axis}_ms_p50" in lat)
            + "</table>")
    elif isinstance(dc, str):
        parts.append(f"<p>Drive chain: {html.escape(dc)}.</p>")
    cpu = v.get("cpu_percent") or {}
    if cpu:
        parts.append(f"<h2>CPU over the drive</h2><p>Total {_fmt(v.get('cpu_percent_total'), 1)} % of one core "
                     "(every process <code>minisim up</code> started, and itself).</p><table><tr><th>process</th>"
                     "<th>CPU [% of a core]</th></tr>"
                     + "".join(f"<tr><td>{html.escape(n)}</td><td>{c:.1f}</td></tr>"
                               for n, c in sorted(cpu.items(), key=lambda kv: -kv[1])) + "</table>")
    keys = [k for k in v.get("keys", []) if k.get("nominal_hz")]
    if keys:
        parts.append("<h2>Rates over the drive</h2><table><tr><th>key</th><th>service</th><th>rate [Hz]</th>"
                     "<th>nominal [Hz]</th><th>within 10 %</th></tr>"
                     + "".join(f"<tr{'' if k.get('within_10pct') else ' class=bad'}><td>{html.escape(k['key'])}</td>"
                               f"<td>{html.escape(k['service'])}</td><td>{k['rate_hz']:.1f}</td>"
                               f"<td>{k['nominal_hz']:g}</td><td>{'yes' if k.get('within_10pct') else 'no'}</td></tr>"
                               for k in keys) + "</table>")
    return parts


def _fmt(v: float | None, nd: int = 2) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def write_report(recording: Path | None, out_dir: Path, up_doc: dict[str, Any] | None = None,
                 tracking: Tracking | None = None) -> Path:
    """Write ``out_dir/report.html`` (+ PNG figures) and return its path; ``tracking``: the rail's, if the caller
    has already read it from ``recording`` (``minisim up`` does, for the verdict)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>minisim report</title>",
             "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}td:first-child,th:first-child"
             "{text-align:left}.bad{color:#b00}</style></head><body><h1>minisim run report</h1>"]
    if up_doc is not None:
        parts.extend(_verdict_section(up_doc))
        parts.append(f"<p>Cabin <b>{html.escape(str(up_doc.get('cabin')))}</b>, "
                     f"{up_doc.get('duration_s', 0):.1f} s.</p>")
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
        tr = tracking or rail_tracking(recording, str((up_doc or {}).get("cabin") or "cab0"))
        if tr is not None:
            _plot_tracking(tr, out_dir / "rail_tracking.png")
            parts.append("<h2>Platform</h2><img src='rail_tracking.png' alt='rail tracking'>")
        if any(c.topic == WORLD_TRAFFIC for c in chans):
            parts.extend(_headway_section(recording, out_dir, str((up_doc or {}).get("cabin") or "cab0")))
        if not chans:
            parts.append("<p>No messages were recorded.</p>")
    if up_doc is not None and any(sv.get("name") == "haptics" or "--haptics" in sv.get("argv", [])
                                  for sv in up_doc.get("services", [])):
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
            with src.open("rb") as fh:
                if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    raise UsageError(f"{src} is not an MCAP file (no MCAP magic)")
            recording, out = src, Path(args.out) if args.out else src.parent
        else:
            raise UsageError(f"{src}: no such file or folder")
        path = write_report(recording, out, up_doc)
        print(f"report: {path}")
        return 0

    return run_cli(prog, body)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(report_main())
