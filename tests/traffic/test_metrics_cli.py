"""``minisim traffic metrics``: headway figures of a recording, against a synthetic run with known answers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.common import messages
from services.common.keys import WORLD_TRAFFIC
from services.common.messages import EgoHeadway, TrafficVehicle, WorldTraffic
from services.common.record import McapSink
from services.traffic.cli import main
from services.traffic.metrics import EgoSample, ego_series

DT = 0.01


def _frame(t: float, accel: float) -> WorldTraffic:
    ego = TrafficVehicle(id="ego_cab0", x=20.0 * t, speed=20.0, acceleration=accel, lane="A0B0_1")
    lead = TrafficVehicle(id="lead_0", x=20.0 * t + 34.5, speed=20.0, lane="A0B0_1")
    other = TrafficVehicle(id="bg_3", x=100.0, speed=10.0, lane="A0B0_0")
    return WorldTraffic(t=t, vehicles=[ego, lead, other],
                        egos=[EgoHeadway(cabin="cab0", vehicle_id="ego_cab0", leader_id="lead_0", gap=30.0,
                                         time_headway=1.5)])


def _recording(path: Path) -> None:
    """20 s at 100 Hz: 20 m/s, gap 30 m (HT 1.5 s); the ego decelerates at 2 m/s² for 2 s then at 4 m/s² for
    2 s (as signalled, its speed field stays 20 m/s): VARdec = Var{2, 4} with equal durations = 1.0 m²/s⁴."""
    sink = McapSink(path)
    for i in range(2000):
        t = i * DT
        accel = -2.0 if 10.0 <= t < 12.0 - DT / 2 else -4.0 if 12.0 - DT / 2 <= t < 14.0 - DT / 2 else 0.0
        sink.write(WORLD_TRAFFIC, messages.encode(_frame(t, accel)), "application/json", 1_000_000 + i * 10_000_000)
    bad = b'{"t": 30.0, "stamp_ns": 1, "vehicles": "none"}'   # JSON with t, but not a WorldTraffic
    sink.write(WORLD_TRAFFIC, bad, "application/json", 30_000_000_000)
    sink.finish()


def test_metrics_of_a_recording_match_the_known_answer(tmp_path: Path) -> None:
    rec, summ, png = tmp_path / "run.mcap", tmp_path / "m.json", tmp_path / "m.png"
    _recording(rec)
    assert main(["metrics", str(rec), "--summary", str(summ), "--plot", str(png)]) == 0
    doc = json.loads(summ.read_text())
    assert doc["samples"] == 2000 and doc["vehicles"] == 3 and doc["malformed"] == 1
    assert doc["mean_headway_time_s"] == pytest.approx(1.5)
    assert doc["sd_headway_time_s"] == pytest.approx(0.0, abs=1e-12)
    assert doc["mean_distance_headway_m"] == pytest.approx(30.0)
    assert doc["var_deceleration"] == pytest.approx(1.0, rel=1e-6)
    assert doc["min_ttc_s"] is None and doc["collisions"] == 0
    assert doc["following_s"] == pytest.approx(20.0, abs=0.02)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_metrics_of_an_absent_cabin_or_file_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "run.mcap"
    _recording(rec)
    assert main(["metrics", str(rec), "--cabin", "cab7"]) == 2
    assert "cab7" in capsys.readouterr().err
    assert main(["metrics", str(tmp_path / "none.mcap")]) == 2
    assert main(["metrics", str(rec), "--plot", str(tmp_path / "no" / "dir.png")]) == 2


def test_ego_series_sorts_and_drops_repeated_times() -> None:
    s = ego_series([EgoSample(0.02, 1, 0, 5, 1), EgoSample(0.0, 1, 0, 5, 1), EgoSample(0.02, 9, 9, 9, 9),
                    EgoSample(0.01, 1, 0, float("nan"), float("nan"))])
    assert s.t.tolist() == [0.0, 0.01, 0.02] and s.ego_speed.tolist() == [1, 1, 1]
    assert ego_series([]).t.size == 0
