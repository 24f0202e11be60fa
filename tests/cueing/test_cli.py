"""``minisim cueing`` tools as a user runs them (in-process main, real files)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from services.cueing.cli import main
from services.cueing.traces import OUTPUT_COLUMNS

SUMMARY_KEYS = {"algorithm", "tilt", "rate_hz", "duration_s", "max_abs_position_m", "max_abs_velocity_mps",
                "max_abs_acceleration_mps2", "max_abs_tilt_deg", "max_abs_tilt_rate_dps",
                "rms_specific_force_error_mps2", "rms_perceived_error_mps2", "perceived_correlation",
                "false_cue_s", "limits"}


@pytest.fixture
def platoon_csv(tmp_path: Path) -> Path:
    out = tmp_path / "platoon.csv"
    assert main(["synth", "--profile", "platoon", "--rate", "50", "--output", str(out)]) == 0
    return out


@pytest.mark.parametrize("algorithm", ["none", "classical", "adaptive", "optimal", "mpc"])
def test_replay_writes_the_documented_columns_and_summary(algorithm: str, platoon_csv: Path, tmp_path: Path) -> None:
    out, summ = tmp_path / "out.csv", tmp_path / "s.json"
    rc = main(["replay", str(platoon_csv), "--algorithm", algorithm, "--condition", "L-Off", "--rate", "100",
               "--output", str(out), "--summary", str(summ)])
    assert rc == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == OUTPUT_COLUMNS
    assert len(rows) - 1 == pytest.approx(59.0 * 100, abs=3)    # resampled from 50 Hz to 100 Hz
    s = json.loads(summ.read_text())
    assert set(s) >= SUMMARY_KEYS
    assert s["algorithm"] == algorithm and s["tilt"] is False and s["rate_hz"] == pytest.approx(100.0)
    assert s["limits"]["position_m"] == 0.30
    assert s["max_abs_position_m"] <= 0.30 + 1e-9
    assert s["max_abs_acceleration_mps2"] <= 0.4 * 9.80665 + 1e-9
    xs = [float(r[2]) for r in rows[1:]]
    assert max(abs(x) for x in xs) == pytest.approx(s["max_abs_position_m"], rel=1e-6)


def test_compare_writes_a_readable_report(platoon_csv: Path, tmp_path: Path) -> None:
    rep = tmp_path / "report"
    assert main(["compare", str(platoon_csv), "--report", str(rep), "--algorithms", "classical,optimal"]) == 0
    summaries = json.loads((rep / "summary.json").read_text())
    assert [(s["algorithm"], s["tilt"]) for s in summaries] == [("none", False), ("classical", False),
                                                                 ("optimal", False), ("classical", True),
                                                                 ("optimal", True)]
    # the no-motion baseline beside every algorithm, measured in the same run
    assert len({s["no_motion_rms_perceived_error_mps2"] for s in summaries}) == 1
    # with tilt, the whole cabin as it renders it (the seat, not the rail), within the seat's limits
    assert all(("cabin_rms_perceived_error_mps2" in s) == s["tilt"] for s in summaries)
    for s in summaries:
        if s["tilt"]:
            assert 0 < s["cabin_max_abs_seat_angle_deg"] <= 10.0 + 1e-6 and s["cabin_part"] == "seat"
    assert summaries[0]["rms_perceived_error_mps2"] == summaries[0]["no_motion_rms_perceived_error_mps2"]
    md = (rep / "summary.md").read_text()
    assert "| none | False |" in md and "| classical | False |" in md and "| optimal | True |" in md
    assert "no motion [m/s²]" in md
    for name in ("specific_force", "otolith", "canal", "position"):
        for tag in ("tilt", "no_tilt"):
            assert (rep / f"{name}_{tag}.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    ("content", "reason"),
    [("time,accel\n0,1\n", "must name the columns t and ax"),
     ("t,ax\n0,1\n0,2\n", "t must increase"),
     ("t,ax\n0,1\nzero,2\n", "t is not a number"),
     ("t,ax\n0,1\n", "at least two rows")],
)
def test_bad_traces_exit_2_with_the_reason(content: str, reason: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(content)
    rc = main(["replay", str(f), "--algorithm", "classical", "--output", str(tmp_path / "o.csv"),
               "--summary", str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert rc == 2 and reason in err and err.count("\n") == 1


def test_unknown_condition_and_non_finite_rows(platoon_csv: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["replay", str(platoon_csv), "--algorithm", "classical", "--condition", "Moon",
               "--output", str(tmp_path / "o.csv"), "--summary", str(tmp_path / "s.json")])
    assert rc == 2 and "unknown condition 'Moon'" in capsys.readouterr().err
    f = tmp_path / "nan.csv"
    f.write_text("t,ax\n0,0\n0.01,nan\n0.02,1\n0.03,inf\n0.04,1\n")
    assert main(["replay", str(f), "--algorithm", "classical", "--output", str(tmp_path / "o.csv"),
                 "--summary", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text())["input_rows_dropped"] == 2


def test_tune_writes_the_region_and_the_choice(tmp_path: Path) -> None:
    out, png = tmp_path / "tune.json", tmp_path / "tune.png"
    assert main(["tune", "--pmax", "0.6", "--accel", "3", "--duration", "3", "--json", str(out),
                 "--plot", str(png)]) == 0
    doc = json.loads(out.read_text())
    region = doc["admissible"]
    assert region and all(len(r) == 5 and r[0] > 1 and 0 < r[2] <= r[3] for r in region)
    assert len(region) < doc["inputs"]["grid_points"]                       # the region rules points out
    assert doc["verified"] == {"points": len(region), "failed": []}
    chosen = doc["chosen"]
    assert chosen["k_min"] < chosen["k"] < chosen["k_max"] and not chosen["on_grid_edge"]
    assert all(2 * z * w < doc["inputs"]["friction_per_s"] for z, w, *_ in region)   # eq. (30)
    assert all(r[4] <= doc["inputs"]["return_time_s"] for r in region)
    assert png.read_bytes()[:4] == b"\x89PNG"
    # a longer return time admits slower washouts: a region that contains the first
    longer = tmp_path / "longer.json"
    assert main(["tune", "--pmax", "0.6", "--accel", "3", "--duration", "3", "--return-time", "10",
                 "--json", str(longer)]) == 0
    wide = {(r[0], r[1]) for r in json.loads(longer.read_text())["admissible"]}
    assert {(r[0], r[1]) for r in region} < wide


def test_optimize_improves_and_its_parameters_reproduce(platoon_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / "opt.json"
    assert main(["optimize", str(platoon_csv), "--algorithm", "classical", "--condition", "L-Off", "--json",
                 str(out), "--max-evaluations", "60"]) == 0
    doc = json.loads(out.read_text())
    assert doc["rms_perceived_error_after_mps2"] <= doc["rms_perceived_error_before_mps2"]
    assert doc["envelope_limited_after"] == 0 and doc["max_abs_position_m"] <= 0.30
    params = tmp_path / "p.toml"
    params.write_text(doc["params_toml"])
    summ = tmp_path / "s.json"
    assert main(["replay", str(platoon_csv), "--algorithm", "classical", "--condition", "L-Off", "--params",
                 str(params), "--rate", "100", "--output", str(tmp_path / "o.csv"), "--summary", str(summ)]) == 0
    replayed = json.loads(summ.read_text())["rms_perceived_error_mps2"]
    assert replayed == pytest.approx(doc["rms_perceived_error_after_mps2"], rel=1e-3)  # 6 significant digits saved
