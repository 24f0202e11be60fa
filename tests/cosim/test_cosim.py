"""``minisim cosim``: the whole cabin in lock-step (every core, libsumo, the gateway core and the drive emulator on
a virtual bus), its recording read by the tools that read live runs, and its determinism.

Two 30 s runs of the platoon scenario in their own processes (libsumo: one world per process), at once.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common import messages, rates
from services.common.keys import WORLD_ROAD, WORLD_TRAFFIC, CabinKeys
from services.common.record import read_messages
from services.gateway_can import safety
from tests.conftest import ROOT, child_env

DURATION = 30.0
K = CabinKeys()


def cosim(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "services.cosim", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=child_env(), cwd=ROOT)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[tuple[Path, Path, int, str]]]:
    d = tmp_path_factory.mktemp("cosim")
    procs = []
    for name in ("a", "b"):
        rec, summ = d / f"{name}.mcap", d / f"{name}.json"
        report = ["--report", str(d / "a_report")] if name == "a" else []
        procs.append((rec, summ, cosim("--duration", str(DURATION), "--output", str(rec), "--summary", str(summ),
                                       *report)))
    out = []
    for rec, summ, p in procs:
        _, err = p.communicate(timeout=900)
        out.append((rec, summ, p.returncode, err))
    yield out


def test_the_platoon_drive_runs_with_the_platform_inside_its_envelope(runs: list[tuple[Path, Path, int, str]]) -> None:
    _, summ, rc, err = runs[0]
    s = json.loads(summ.read_text())
    assert rc == 0 and s["ok"], (err, s)
    g = s["gateway"]
    # the gateway reaches running (the drives boot with the clock stopped, the homing from neutral is short) and
    # stays there for the whole drive: no fault, no watchdog trip, no lost SYNC, no end stop
    assert g["running_from_s"] is not None and g["running_from_s"] < 1.0
    assert g["stayed_running"] and g["faults"] == [] and g["watchdog_trips"] == 0 and g["mode"] == "running"
    assert g["sync_count"] == round(DURATION * rates.SYNC_HZ) and g["syncs_lost"] == 0 and g["end_stop_hits"] == 0
    rail, _, _ = safety.load_limits()
    p = s["platform"]
    assert p["inside_envelope"] and p["rail_max_abs_m"] <= rail.soft_max
    assert p["rail_max_speed_mps"] <= rail.velocity and p["rail_max_accel_mps2"] <= rail.acceleration
    assert p["rail_max_abs_m"] > 0.01                       # it moved: the lead's braking is cued
    assert p["rail_tracking_rms_m"] is not None and p["rail_tracking_rms_m"] < 0.002
    assert s["traffic"]["collisions"] == 0 and s["traffic"]["min_gap_m"] > 2.0
    # every channel at its nominal rate in simulated time
    for key in (K.vehicle_state, K.driver_input, WORLD_TRAFFIC, K.platform_setpoint, K.seat_setpoint,
                K.haptics_torque, K.drives_state):
        c = s["channels"][key]
        assert c["within_10pct"] and abs(c["rate_hz"] - c["nominal_hz"]) <= 0.01 * c["nominal_hz"], (key, c)
    assert "real time" in err                                # the closing line with the speed


def test_two_runs_give_the_same_summary_byte_for_byte(runs: list[tuple[Path, Path, int, str]]) -> None:
    (_, a, _, _), (_, b, _, _) = runs
    assert a.read_bytes() == b.read_bytes()


def test_the_recording_has_the_live_channels_on_simulated_time(runs: list[tuple[Path, Path, int, str]]) -> None:
    rec, summ, _, _ = runs[0]
    s = json.loads(summ.read_text())
    counts: dict[str, int] = {}
    last: dict[str, int] = {}
    derived: dict[str, int] = {}
    for m in read_messages(rec, allow_truncated=False):
        if not m.schema_name.startswith("minisim.") or m.topic == WORLD_ROAD:   # Foxglove's channels, the road
            derived[m.topic] = derived.get(m.topic, 0) + 1
            continue
        counts[m.topic] = counts.get(m.topic, 0) + 1
        cls = messages.MESSAGE_TYPES[m.schema_name.removeprefix("minisim.")]
        msg = messages.decode(m.data, cls)            # schema-valid, as a live recording's
        assert m.log_time == m.publish_time == msg.stamp_ns
        assert m.log_time >= last.get(m.topic, 0)
        last[m.topic] = m.log_time
        if m.topic == K.vehicle_state:
            assert m.log_time == round(msg.t * 1e9)    # log time = simulated time
    assert counts == {k: v["messages"] for k, v in s["channels"].items()}
    assert max(last.values()) == pytest.approx(DURATION * 1e9, abs=1e6)
    # the road once, and the 3D view: a pose per 20 ms of simulated time, the scene at 10 Hz
    assert derived[WORLD_ROAD] == 1
    assert derived["viz/cab0/tf"] >= DURATION * 50 and derived["viz/world/scene"] >= DURATION * 10


def test_report_and_traffic_metrics_read_the_recording(runs: list[tuple[Path, Path, int, str]],
                                                       tmp_path: Path) -> None:
    rec, _, _, _ = runs[0]
    r = subprocess.run([sys.executable, "-m", "services.launcher", "report", str(rec), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, env=child_env(), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    html = (tmp_path / "report.html").read_text()
    assert "vehicle/state" in html and "Headway" in html
    summary = tmp_path / "metrics.json"
    r = subprocess.run([sys.executable, "-m", "services.launcher", "traffic", "metrics", str(rec), "--summary",
                        str(summary)], capture_output=True, text=True, timeout=300, env=child_env(), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    m = json.loads(summary.read_text())
    assert m["collisions"] == 0


def test_the_cosim_report_judges_the_drive_with_the_cosim_verdict(runs: list[tuple[Path, Path, int, str]]) -> None:
    rec, summ, _, _ = runs[0]
    s = json.loads(summ.read_text())
    folder = rec.parent / "a_report"
    assert "The drive worked" in (folder / "report.html").read_text()
    r = json.loads((folder / "summary.json").read_text())
    assert r["verdict"] == {"ok": True, "reasons": []} == {"ok": s["ok"], "reasons": s["reasons"]}
    assert (r["condition"], r["algorithm"]) == ("full", "classical")
    # the report reads the same drive from the recording as the cosim measured in it
    # (the recording's drives/state at 250 Hz against the cosim's own per-SYNC sampling: a few µm apart)
    assert r["max_abs_platform_position_m"] == pytest.approx(s["platform"]["rail_max_abs_m"], abs=1e-5)
    assert r["platform_tracking_rms_m"] == pytest.approx(s["platform"]["rail_tracking_rms_m"], rel=0.2)
    assert r["latency_driver_to_can_ms_p99"] == s["driver_to_can_ms"]["rail"]["p99"]
    assert r["collisions"] == 0 and r["rms_perceived_error_mps2"] < r["no_motion_rms_perceived_error_mps2"]


@pytest.mark.parametrize(("args", "reason"), [
    (["--duration", "-1", "--output", "x.mcap"], "--duration"),
    (["--condition", "nope", "--output", "x.mcap"], "unknown condition"),
    (["--driver", "human", "--output", "x.mcap"], "--driver"),
    (["--output", "/nonexistent/dir/x.mcap"], "does not exist"),
    (["--scenario", "/nonexistent.toml", "--output", "x.mcap"], "nonexistent"),
])
def test_bad_options_exit_2_in_one_line(args: list[str], reason: str, tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "services.cosim", *args], capture_output=True, text=True,
                       timeout=120, env=child_env(), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0], lines
