"""``minisim report`` and services.launcher.analysis on recordings with known contents."""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from services.common import messages
from services.common.keys import CabinKeys
from services.common.physics import G
from services.common.record import McapSink
from services.launcher import analysis
from services.launcher.__main__ import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
K = CabinKeys()
T0 = 1_700_000_000_000_000_000
SUMMARY_KEYS = {"duration_s", "condition", "algorithm", "mean_headway_time_s", "sd_headway_time_s",
                "var_deceleration", "min_ttc_s", "collisions", "max_abs_platform_position_m", "max_abs_seat_angle_deg",
                "rms_perceived_error_mps2", "no_motion_rms_perceived_error_mps2", "platform_tracking_rms_m",
                "latency_driver_to_can_ms_p50", "latency_driver_to_can_ms_p99", "loop_jitter_ms_p99", "messages",
                "dropped", "verdict"}
"""summary.json's keys, as issue 16 names them."""


def synthetic_recording(path: Path) -> None:
    """2 s of vehicle state at 100 Hz, each received exactly 2 ms after its stamp; a raw channel."""
    sink = McapSink(path)
    for i in range(201):
        stamp = T0 + i * 10_000_000
        msg = messages.VehicleState(t=i * 0.01, stamp_ns=stamp, speed=10.0 + 0.01 * i, ax=1.0)
        sink.write(K.vehicle_state, messages.encode(msg), "application/json", stamp + 2_000_000)
    for i in range(3):
        sink.write("minisim/cab0/lab/notes", b"x", "text/plain", T0 + i)
    sink.finish()


SEAT = 0.05      # [rad] the seat's constant backward tilt in synthetic_drive
OFFSET = 0.001   # [m] the platform's constant error against the setpoint


def synthetic_drive(path: Path, *, cabin_matches: bool = True, seconds: float = 60.0) -> None:
    """A drive at 100 Hz: the car's specific force at the head is a 1 m/s² step at t = 1 s; the gateway homes for
    1 s, then runs; the setpoint is 0.1·sin(t) m, the platform 1 mm ahead of it; its acceleration renders the car's
    force minus gravity's share through the seat's constant 0.05 rad (``cabin_matches``), or nothing; one missed
    SYNC at t = 5 s; the brake pedal never moves."""
    sink = McapSink(path)
    for i in range(round(seconds * 100)):
        t = i * 0.01
        ns = T0 + i * 10_000_000
        f = 1.0 if t >= 1.0 else 0.0
        w = [(K.vehicle_state, messages.VehicleState(t=t, speed=10.0 + t, ax=f, head_specific_force=[f, 0.0, G])),
             (K.driver_input, messages.DriverInput(t=t, throttle=0.3)),
             (K.platform_setpoint, messages.PlatformSetpoint(t=t, position=0.1 * math.sin(t),
                                                             velocity=0.1 * math.cos(t))),
             (K.seat_setpoint, messages.SeatSetpoint(t=t, angle=SEAT))]
        acc = f - G * math.sin(SEAT) if cabin_matches else 0.0
        rail = messages.AxisState(name="rail", position=0.1 * math.sin(t) + OFFSET, raw_position=0.1 * math.sin(t),
                                  velocity=0.1 * math.cos(t), acceleration=acc)
        seat = messages.AxisState(name="seat", position=SEAT if cabin_matches else 0.0)
        w.append((K.drives_state, messages.DrivesState(t=t, mode="homing" if t < 1.0 else "running",
                                                        axes=[rail, seat], missed_syncs=1 if t >= 5.0 else 0)))
        for key, msg in w:
            msg.stamp_ns = ns
            sink.write(key, messages.encode(msg), "application/json", ns + 1_000_000)
    sink.finish()


# --- analysis ------------------------------------------------------------------------------------------------


def test_the_drive_chain_figures_of_a_known_drive(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    synthetic_drive(rec, seconds=20.0)
    s = analysis.read_signals(rec, "cab0")
    tr = analysis.tracking(s)
    assert tr is not None and tr.rms_m == pytest.approx(OFFSET, rel=1e-9)      # running samples only
    assert tr.t[0] == pytest.approx(1.0)
    modes = analysis.seconds_in_mode(s)
    assert modes["homing"] == pytest.approx(1.0) and modes["running"] == pytest.approx(18.99)
    assert s.missed_sync_t == [pytest.approx(5.0)] and s.missed_syncs == 1
    const = dict(analysis.constant_signals(s))
    assert const["driver/input.brake"] == 0.0 and const["seat/setpoint.angle"] == SEAT
    assert "cueing/platform_setpoint.position" not in const
    ch = s.channels[K.vehicle_state]
    assert ch.messages == 2000 and ch.rate_hz == pytest.approx(100.0)
    lat = ch.latency_ms()
    assert lat is not None and lat == pytest.approx((1.0, 1.0, 1.0))


def test_a_cabin_that_renders_the_car_is_felt_like_the_car(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    synthetic_drive(rec)
    c = analysis.cues(analysis.read_signals(rec, "cab0"), head_radius=0.95)
    assert c is not None and c.source == "drives/state"
    assert np.allclose(c.f_cabin, c.f_vehicle, atol=1e-9)       # rail + g·sin θ (θ constant: no −r·θ̈)
    assert c.rms_error_mps2 < 1e-6 < c.no_motion_rms_error_mps2
    # after 59 s of a 1 m/s² step the otolith (Telban & Cardullo 2005, eq. 2.2) settles at its DC gain K = 0.4
    assert c.perceived_vehicle[-1] == pytest.approx(0.4, rel=0.01)


def test_a_still_cabin_is_the_no_motion_baseline(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    synthetic_drive(rec, cabin_matches=False, seconds=20.0)
    c = analysis.cues(analysis.read_signals(rec, "cab0"), head_radius=0.95)
    assert c is not None and np.all(c.f_cabin == 0.0)
    assert c.rms_error_mps2 == pytest.approx(c.no_motion_rms_error_mps2, rel=1e-12)


# --- the report ----------------------------------------------------------------------------------------------


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r"src='data:image/png;base64,([^']+)'", page)]


def test_report_of_a_run_folder(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    synthetic_drive(run / "recording.mcap", seconds=20.0)
    up = {"ok": False, "reasons": ["flaky: exited with status 4"], "cabin": "cab0", "scenario": "platoon",
          "condition": "S-On", "algorithm": "mpc", "build": {"version": "0.1.0", "commit": "abcdef1234567",
                                                             "dirty": "false"},
          "duration_s": 20.5, "missing": [], "recording": None,
          "services": [{"name": "recorder", "alive_after_s": 0.2, "exit_code": 0, "failure": ""},
                       {"name": "flaky", "alive_after_s": 0.3, "exit_code": 4, "failure": "exited with status 4"}],
          "verdict": {"drive_chain": {"answered": True, "mode": "running", "running_after_s": 1.2,
                                      "faults": [], "watchdog_trips": 0, "missed_syncs": 1, "late_syncs": 3,
                                      "driver_to_can_ms": {"rail_ms_p50": 3.1, "rail_ms_p99": 7.5}},
                      "cpu_percent_total": 95.0, "cpu_percent": {"vehicle": 20.0, "gateway_can": 40.0},
                      "services": {"vehicle": {"jitter_p99_us": 300.0}, "gateway_can": {"jitter_p99_us": 800.0}},
                      "keys": [{"key": K.vehicle_state, "service": "vehicle", "rate_hz": 249.0, "nominal_hz": 250.0,
                                "within_10pct": True, "dropped": 2}]}}
    (run / "up.json").write_text(json.dumps(up))
    assert main(["report", str(run)]) == 0
    page = (run / "report.html").read_text()
    assert "The drive did not work" in page and "flaky: exited with status 4" in page
    assert "condition <b>S-On</b>" in page and "algorithm <b>mpc</b>" in page and "@ abcdef1234" in page
    assert re.search(r"platform tracking RMS</td><td>1\.00 mm</td>", page)
    assert re.search(r"driver → CAN latency p50 / p99</td><td>3\.10 / 7\.50 ms", page)
    assert "driver/input.brake" in page                       # a constant signal: a table line
    imgs = _images(page)
    assert len(imgs) >= 4 and all(png[:8] == PNG_MAGIC for png in imgs)   # chain, cues, latency, CPU
    assert not re.search(r"src='(?!data:)", page), "one file: every figure embedded"
    doc = json.loads((run / "summary.json").read_text())
    assert set(doc) == SUMMARY_KEYS
    assert doc["condition"] == "S-On" and doc["algorithm"] == "mpc"
    assert doc["platform_tracking_rms_m"] == pytest.approx(OFFSET, rel=1e-4)
    assert doc["max_abs_seat_angle_deg"] == pytest.approx(math.degrees(SEAT), rel=1e-4)
    assert doc["latency_driver_to_can_ms_p99"] == 7.5 and doc["loop_jitter_ms_p99"] == {"gateway_can": 0.8,
                                                                                          "vehicle": 0.3}
    assert doc["messages"][K.drives_state] == 2000 and doc["dropped"] == {K.vehicle_state: 2}
    assert doc["verdict"] == {"ok": False, "reasons": ["flaky: exited with status 4"]}
    assert doc["rms_perceived_error_mps2"] < doc["no_motion_rms_perceived_error_mps2"]


def test_report_of_a_recording_alone_is_not_judged(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    synthetic_recording(rec)
    assert main(["report", str(rec), "--out", str(tmp_path / "out")]) == 0
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Not judged" in page
    assert re.search(r"<td>minisim\.VehicleState</td><td>201</td><td>100\.0</td><td>2\.000</td>", page)
    assert "(raw)" in page                                    # the schema-less channel is listed


def test_report_of_a_missing_source_is_exit_2(tmp_path: Path) -> None:
    assert main(["report", str(tmp_path / "nothing")]) == 2


def test_report_has_the_headway_figures_when_traffic_was_recorded(tmp_path: Path) -> None:
    from tests.traffic.test_metrics_cli import _recording

    rec = tmp_path / "traffic.mcap"
    _recording(rec)   # 20 s, HT 1.5 s, VARdec 1.0 (tests/traffic/test_metrics_cli.py)
    assert main(["report", str(rec), "--out", str(tmp_path / "out")]) == 0
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Headway and traffic (cab0)" in page
    assert re.search(r"time headway mean / SD</td><td>1\.50 / 0\.00 s", page)
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert doc["mean_headway_time_s"] == pytest.approx(1.5) and doc["var_deceleration"] == pytest.approx(1.0)
    assert doc["collisions"] == 0 and doc["min_ttc_s"] is None


def test_report_of_a_run_with_haptics_shows_the_wheel_return(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    synthetic_recording(run / "recording.mcap")
    (run / "up.json").write_text(json.dumps({"ok": True, "cabin": "cab0", "duration_s": 2.0, "services": [
        {"name": "haptics", "alive_after_s": 0.4, "exit_code": 0, "failure": ""}]}))
    assert main(["report", str(run)]) == 0
    page = (run / "report.html").read_text()
    assert "The drive worked" in page
    m = re.search(r"lowest observed energy (\S+) J", page)
    assert m is not None and float(m.group(1)) >= -1e-3      # passive: the observer's energy never goes negative
