"""``minisim report`` on a recording with known contents."""

from __future__ import annotations

import json
import re
from pathlib import Path

from services.common import messages
from services.common.keys import CabinKeys
from services.common.record import McapSink
from services.launcher.__main__ import main
from services.launcher.report import summarise

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def synthetic_recording(path: Path) -> None:
    """2 s of vehicle state at 100 Hz, each received exactly 2 ms after its stamp; a raw channel."""
    sink = McapSink(path)
    k = CabinKeys()
    t0 = 1_700_000_000_000_000_000
    for i in range(201):
        stamp = t0 + i * 10_000_000
        msg = messages.VehicleState(t=i * 0.01, stamp_ns=stamp, speed=10.0 + 0.01 * i, ax=1.0)
        sink.write(k.vehicle_state, messages.encode(msg), "application/json", stamp + 2_000_000)
    for i in range(3):
        sink.write("minisim/cab0/lab/notes", b"x", "text/plain", t0 + i)
    sink.finish()


def test_summary_counts_rates_latency_and_series(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    synthetic_recording(rec)
    chans = {c.topic: c for c in summarise(rec)}
    vs = chans["minisim/cab0/vehicle/state"]
    assert vs.messages == 201 and vs.schema == "minisim.VehicleState"
    assert abs(vs.rate_hz - 100.0) < 1e-9                # 200 intervals over 2.00 s
    assert vs.latency_ms is not None
    assert all(abs(v - 2.0) < 1e-9 for v in vs.latency_ms)
    xs, ys = vs.series["speed"]
    assert xs[0] == 0.0 and abs(ys[-1] - (10.0 + 0.01 * 200) * 3.6) < 1e-9   # plotted in km/h
    raw = chans["minisim/cab0/lab/notes"]
    assert raw.schema == "(raw)" and raw.latency_ms is None and raw.series == {}


def test_report_cli_writes_html_and_figures(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    synthetic_recording(run / "recording.mcap")
    (run / "up.json").write_text(json.dumps({
        "ok": False, "cabin": "cab0", "duration_s": 2.5, "missing": ["traffic"], "recording": None,
        "services": [{"name": "recorder", "alive_after_s": 0.2, "exit_code": 0, "failure": ""},
                     {"name": "flaky", "alive_after_s": 0.3, "exit_code": 4, "failure": "exited with status 4"}]}))
    assert main(["report", str(run)]) == 0
    page = (run / "report.html").read_text()
    assert "minisim/cab0/vehicle/state" in page and "flaky" in page and "exited with status 4" in page
    assert re.search(r"<td>201</td><td>100\.0</td><td>2\.000</td>", page)
    imgs = re.findall(r"src='([^']+\.png)'", page)
    assert imgs, "no figure"
    for name in imgs:
        assert (run / name).read_bytes()[:8] == PNG_MAGIC


def test_report_of_a_missing_source_is_exit_2(tmp_path: Path, capsys: object) -> None:
    assert main(["report", str(tmp_path / "nothing")]) == 2


def test_report_has_the_headway_section_when_traffic_was_recorded(tmp_path: Path) -> None:
    from tests.traffic.test_metrics_cli import _recording

    rec = tmp_path / "traffic.mcap"
    _recording(rec)   # 20 s, HT 1.5 s, VARdec 1.0 (tests/traffic/test_metrics_cli.py)
    assert main(["report", str(rec), "--out", str(tmp_path / "out")]) == 0
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Headway (cab0)" in page
    assert re.search(r"<td>mean time headway \[s\]</td><td>1\.50</td>", page)
    assert re.search(r"<td>VARdec \[m²/s⁴\]</td><td>1\.000</td>", page)
    assert (tmp_path / "out" / "headway.png").read_bytes()[:8] == PNG_MAGIC


def test_report_of_a_run_with_haptics_shows_the_wheel_return(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    synthetic_recording(run / "recording.mcap")
    (run / "up.json").write_text(json.dumps({"ok": True, "cabin": "cab0", "duration_s": 2.0, "services": [
        {"name": "haptics", "alive_after_s": 0.4, "exit_code": 0, "failure": ""}]}))
    assert main(["report", str(run)]) == 0
    page = (run / "report.html").read_text()
    m = re.search(r"lowest observed energy (\S+) J", page)
    assert m is not None and float(m.group(1)) >= -1e-3      # passive: the observer's energy never goes negative
    assert (run / "wheel_return.png").read_bytes()[:8] == PNG_MAGIC
