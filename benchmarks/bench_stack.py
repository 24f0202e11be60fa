"""The whole stack as ``make run`` starts it: ``minisim up`` for a drive, then its verdict (``up.json``): CPU per
process and in total, each loop's jitter p99, the driver → CAN latency, the rail's tracking — alone, and again with
a CPU hog beside it (one busy process per core at normal priority).

Each drive is a ``minisim up --no-live`` child with its own router port and run folder in a temporary directory.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.common import PROJECT_ROOT, Report, Row, free_port, no_report

NAME = "stack"
HOG = "while True: pass"


def _drive(duration: float, hog: bool, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    hogs: list[subprocess.Popen[bytes]] = []
    try:
        if hog:
            hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(os.cpu_count() or 1)]
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "run"
            cmd = [sys.executable, "-m", "services.launcher", "up", "--no-live", "--duration", str(duration),
                   "--out", str(out), "--router-listen", f"tcp/127.0.0.1:{free_port()}", *extra]
            res = subprocess.run(cmd, cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=duration + 180)
            up_json = out / "up.json"
            if not up_json.exists():
                raise RuntimeError(f"minisim up wrote no up.json (exit {res.returncode}): {res.stderr[-400:]}")
            doc: dict[str, Any] = json.loads(up_json.read_text())
            return doc
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def _rows(doc: dict[str, Any], label: str) -> list[Row]:
    v = doc.get("verdict") or {}
    rows = [Row(NAME, f"{label}: verdict", "ok" if doc.get("ok") else "NOT ok", "",
                "; ".join(doc.get("reasons", []))[:200])]
    if not v.get("cpu_percent"):
        return rows
    rows.append(Row(NAME, f"{label}: CPU total", v["cpu_percent_total"], "% of a core",
                    f"minisim up and its children over {v['drive_s']:g} s; goal ≤ 100"))
    for name, c in sorted(v["cpu_percent"].items(), key=lambda kv: -kv[1]):
        rows.append(Row(NAME, f"{label}:   CPU {name}", c, "% of a core", ""))
    for name, s in sorted(v.get("services", {}).items()):
        if s.get("jitter_p99_us") is not None:
            rows.append(Row(NAME, f"{label}: jitter p99 {name}", s["jitter_p99_us"], "µs",
                            f"loop {s['loop_hz']:g} Hz, {s['loop_overruns']} overruns"))
    dc = v.get("drive_chain")
    if isinstance(dc, dict):
        lat = dc.get("driver_to_can_ms", {})
        for axis in ("rail", "wheel"):
            if f"{axis}_ms_p50" in lat:
                rows.append(Row(NAME, f"{label}: driver → CAN {axis} p50 / p99", f"{lat[f'{axis}_ms_p50']:.2f} / "
                                f"{lat[f'{axis}_ms_p99']:.2f}", "ms",
                                f"{lat[f'{axis}_samples']} inputs; goal p99 ≤ 5"))
        if dc.get("rail_tracking_rms_m") is not None:
            rows.append(Row(NAME, f"{label}: rail tracking RMS", round(dc["rail_tracking_rms_m"] * 1e3, 3), "mm",
                            f"Kalman position vs cueing setpoint at the same t; rail max "
                            f"{dc.get('rail_max_abs_m', 0) * 1e3:.0f} mm; goal ≤ 2"))
        rows.append(Row(NAME, f"{label}: gateway", dc.get("mode", "?"), "",
                        f"running after {dc.get('running_after_s')} s, watchdog trips {dc.get('watchdog_trips')}, "
                        f"lost SYNCs {dc.get('missed_syncs')}, bus load {dc.get('bus_load')}"))
    return rows


def run(*, quick: bool = False, report: Report = no_report) -> list[Row]:
    duration = 15.0 if quick else 40.0
    rows: list[Row] = []
    report(f"minisim up, {duration:g} s drive")
    rows += _rows(_drive(duration, hog=False), "alone")
    report(f"minisim up, {duration:g} s drive, {os.cpu_count()} CPU hogs beside it")
    rows += _rows(_drive(duration, hog=True), "with hogs")
    return rows
