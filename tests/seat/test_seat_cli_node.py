"""``minisim seat replay`` and the ``minisim-seat`` node as a user runs them: files, exit status 2 on bad input,
the runner without Zenoh, then the real process over Zenoh on 127.0.0.1."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import pytest

from services.common import messages
from services.common.bus import BusOptions, Node, query_one
from services.common.loop import RateLoop
from services.common.messages import PlatformSetpoint, SeatSetpoint, Status, VehicleState
from services.cueing.cli import main as cueing_main
from services.seat import cueing as sc
from services.seat.__main__ import main as node_main
from services.seat.cli import OUTPUT_COLUMNS, main
from services.seat.node import SeatRunner
from tests.conftest import Proc, collect, free_port

WAIT = 20.0
ISSUE_KEYS = {"max_abs_angle_deg", "max_abs_rate_dps", "rms_bust_accel_error"}


@pytest.fixture
def platoon_csv(tmp_path: Path) -> Path:
    out = tmp_path / "platoon.csv"
    assert cueing_main(["synth", "--profile", "platoon", "--rate", "50", "--output", str(out)]) == 0
    return out


@pytest.mark.parametrize(("part", "cond"), [("seat", "S-On"), ("back", "L-On"), ("seat", "W-On"), ("seat", "W-Off")])
def test_replay_writes_the_columns_and_the_summary_keys(part: str, cond: str, platoon_csv: Path,
                                                        tmp_path: Path) -> None:
    out, summ = tmp_path / "out.csv", tmp_path / "s.json"
    assert main(["replay", str(platoon_csv), "--part", part, "--condition", cond, "--output", str(out),
                 "--summary", str(summ)]) == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == OUTPUT_COLUMNS
    assert len(rows) - 1 == pytest.approx(59.0 * 100, abs=3)             # same resampling as cueing replay
    s = json.loads(summ.read_text())
    assert set(s) >= ISSUE_KEYS
    assert s["part"] == part and s["condition"] == cond
    angles = [float(r[3]) for r in rows[1:]]
    rates = [float(r[4]) for r in rows[1:]]
    assert math.degrees(max(map(abs, angles))) == pytest.approx(s["max_abs_angle_deg"], rel=1e-6, abs=1e-12)
    assert math.degrees(max(map(abs, rates))) == pytest.approx(s["max_abs_rate_dps"], rel=1e-6, abs=1e-12)
    assert s["max_abs_angle_deg"] <= 10.0 + 1e-7 and s["max_abs_rate_dps"] <= 20.0 + 1e-7
    err = [float(r[8]) - float(r[9]) for r in rows[1:]]
    assert math.sqrt(sum(e * e for e in err) / len(err)) == pytest.approx(s["rms_bust_accel_error"], rel=1e-5)
    if cond == "W-Off":
        assert s["max_abs_angle_deg"] == 0.0 and s["seat_on"] is False
    else:
        assert s["max_abs_angle_deg"] > 1.0 and s["seat_on"] is True
    if cond == "W-On":                                                    # rail off: no platform acceleration
        assert all(float(r[2]) == 0.0 for r in rows[1:])


@pytest.mark.parametrize(
    ("args", "reason"),
    [(["--condition", "Moon"], "unknown condition 'Moon'"),
     (["--part", "chair"], "invalid choice: 'chair'"),
     (["--rate", "-5"], "argument --rate: must be a positive number"),
     (["--output", "/nonexistent/dir/o.csv"], "its folder does not exist")],
)
def test_replay_bad_input_exits_2_with_one_line(args: list[str], reason: str, platoon_csv: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["replay", str(platoon_csv), "--output", str(tmp_path / "o.csv"), "--summary", str(tmp_path / "s.json")]
    try:
        rc = main(argv + args)
    except SystemExit as exc:  # argparse errors (Parser: one line, status 2)
        rc = int(exc.code or 0)
    err = capsys.readouterr().err
    assert rc == 2 and reason in err and err.count("\n") == 1, err


def test_replay_bad_trace_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "bad.csv"
    f.write_text("time,accel\n0,1\n")
    rc = main(["replay", str(f), "--output", str(tmp_path / "o.csv"), "--summary", str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "must name the columns t and ax" in err and err.count("\n") == 1
    assert main(["bogus"]) == 2


@pytest.mark.parametrize(("args", "reason"), [(["--part", "chair"], "invalid choice"),
                                               (["--condition", "Moon"], "unknown condition 'Moon'"),
                                               (["--rate", "0"], "must be a positive number")])
def test_node_bad_cli_input_exits_2_with_one_line(args: list[str], reason: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        node_main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and reason in err and err.count("\n") == 1


def test_runner_steps_once_per_dt_catches_up_and_reports() -> None:
    r = SeatRunner(sc.params_for("seat", "S-On", 0.01), "S-On")
    out = [r.feed(k * 0.001, 2.0, 2.0) for k in range(1000)]             # 1 kHz vehicle into a 100 Hz seat
    published = [o for o in out if o is not None]
    assert len(published) == pytest.approx(100, abs=1) and r.steps == len(published)
    assert all(o.part == "seat" for o in published) and published[-1].angle > 0   # forward accel: leans back
    assert messages.decode(messages.encode(published[-1]), SeatSetpoint) == published[-1]   # plain floats on the wire
    before = r.steps
    assert r.feed(1.049, 2.0, 2.0) is not None
    assert r.steps - before == 5                                         # a gap of 5 dt: 5 steps
    f = r.figures()
    assert f["condition"] == "S-On" and f["seat_on"] is True and float(f["max_abs_angle_deg"]) > 0
    assert float(f["rms_bust_accel_error_mps2"]) > 0 and f["nonfinite"] == 0
    r.feed(1.06, math.nan, math.inf)
    assert r.figures()["nonfinite"] == 1 and r.figures()["nonfinite_platform"] == 1
    still = SeatRunner(sc.params_for("seat", "S-Off", 0.01), "S-Off")
    assert all(sp is None or sp.angle == 0.0 for sp in (still.feed(k * 0.01, 3.0, 3.0) for k in range(300)))


def test_node_turns_vehicle_states_into_seat_setpoints(procs: list[Proc]) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = Proc([sys.executable, "-m", "services.seat", "--listen", ep, "--connect", "tcp/127.0.0.1:1",
              "--condition", "S-On", "--part", "back", "--rate", "100"])
    procs.append(p)
    with Node("test", BusOptions(connect=(ep,))) as node:
        got, done = collect(node, node.keys.seat_setpoint, SeatSetpoint, 150)
        pub = node.publisher(node.keys.vehicle_state, VehicleState, block=True)
        rail = node.publisher(node.keys.platform_setpoint, PlatformSetpoint, block=True)
        assert pub.wait_for_subscribers(WAIT), p.p.stderr.read().decode() if p.p.poll() is not None else ""
        loop = RateLoop(200.0)   # pacing only: simulated time runs at 0.01 s per sample
        k = 0
        t0 = None
        while not done.is_set() and k < 6_000:
            loop.wait()
            if t0 is None and got:   # the pipeline is up (first setpoint back): the scenario starts now
                t0 = k
                got.clear()
            kk = k - t0 if t0 is not None else -1
            ax = -3.0 if 50 <= kk < 150 else 0.0           # a braking pulse
            rail.put(PlatformSetpoint(t=k * 0.01, acceleration=0.5 * ax))
            pub.put(VehicleState(t=k * 0.01, head_specific_force=[ax, 0.0, 9.81]))
            k += 1
        assert done.is_set(), f"{len(got)} setpoints"
        status = query_one(node.session, node.keys.status("seat"), Status, WAIT)
    assert t0 is not None
    brake = [m for m in got if 0.5 <= m.t - t0 * 0.01 <= 1.5]
    assert brake and min(m.angle for m in brake) < -math.radians(1.0)   # braking: the bust rocks forward
    assert all(abs(m.angle) <= math.radians(10.0) + 1e-9 and abs(m.rate) <= math.radians(20.0) + 1e-9 for m in got)
    assert all(m.part == "back" for m in got)
    assert status is not None and status.extra["part"] == "back" and status.extra["condition"] == "S-On"
    assert float(status.extra["max_abs_angle_deg"]) > 1.0
