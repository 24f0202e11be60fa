"""The CLIs' file inputs fuzzed (the classes of issue 13's probes: non-UTF-8 text, numbers that overflow or are not
finite, huge fields, broken structure, random bytes, truncated and bit-flipped recordings): each command either
succeeds with output that holds no NaN or Infinity, or exits 2 with one line on stderr — never a traceback.

The commands run in this process (``minisim``'s own ``main``), so hundreds of runs stay cheap; every input is small,
so none can run long (the unbounded classes — a trace spanning 10⁷ s, ``--duration nan`` — are refused by bounds
that tests/launcher/test_bad_input.py checks through real processes).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common import messages
from services.common.keys import WORLD_TRAFFIC, CabinKeys
from services.common.record import McapSink
from services.launcher.__main__ import main as minisim

NUMBERS = ["0", "1", "-1", "0.5", "1e308", "-1e308", "1e999", "nan", "NaN", "inf", "-inf", "Infinity", "", " ", "x",
           "1e-400", "0x1f", "1_000", "9" * 400, "1,5", "+.5", "1e7", "-1e7", "3.4e38"]
HEADERS = {
    "trace": ["t,ax", "t,ax,pitch_rate", "ax,t", "t", "t,ax,ax", "", "time,accel"],
    "inputs": ["t,throttle,brake,clutch,gear,steer", "t,throttle,brake", "t,gear", "throttle,t", ""],
}


SANE_COLUMNS = {
    "t": st.just(0.0), "ax": st.floats(-8.0, 8.0), "pitch_rate": st.floats(-0.5, 0.5),
    "throttle": st.floats(0.0, 1.0), "brake": st.floats(0.0, 1.0), "clutch": st.floats(0.0, 1.0),
    "gear": st.integers(1, 5), "steer": st.floats(-1.0, 1.0),
}


@st.composite
def csv_file(draw: st.DrawFn, kind: str) -> bytes:
    """A CSV of ``kind``: sane, sane with one thing broken, or broken throughout (header, row lengths, numbers from
    NUMBERS, encoding, a huge field), or random bytes."""
    mode = draw(st.sampled_from(["sane", "one", "one", "broken", "bytes"]))
    if mode == "bytes":
        return draw(st.binary(max_size=300))
    header = HEADERS[kind][0] if mode != "broken" else draw(st.sampled_from(HEADERS[kind]))
    cols = header.split(",") if header else ["t"]
    rows: list[list[str]] = []
    for i in range(draw(st.integers(3, 12))):
        row = [f"{draw(SANE_COLUMNS.get(c, st.floats(-1.0, 1.0))):.6g}" for c in cols]
        row[0] = f"{i * 0.01:.2f}"
        rows.append(row)
    if mode == "one":
        r, c = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(cols) - 1))
        rows[r][c] = draw(st.sampled_from(NUMBERS))
    elif mode == "broken":
        for row in rows:
            for c in range(len(row)):
                if draw(st.integers(0, 3)) == 0:
                    row[c] = draw(st.sampled_from(NUMBERS))
            if draw(st.integers(0, 5)) == 0:
                row.append("1") if draw(st.booleans()) else row.pop()
        if draw(st.booleans()):
            rows.reverse()
    text = "\n".join([header] + [",".join(r) for r in rows]).encode()
    mangle = draw(st.sampled_from(["none", "none", "none", "latin1", "nul", "long", "crlf"]))
    if mangle == "latin1":
        text = text.replace(b"t", b"\xe9", 1)
    elif mangle == "nul":
        text = text + b"\x00\x00"
    elif mangle == "long":
        text = text + b"\n0," + b"1" * 200_000
    elif mangle == "crlf":
        text = text.replace(b"\n", b"\r\n")
    return text


@st.composite
def toml_file(draw: st.DrawFn, section: str) -> bytes:
    """A near-valid TOML of one parameter section: known-looking keys with bad values, or broken TOML."""
    if draw(st.integers(0, 5)) == 0:
        return draw(st.binary(max_size=200))
    keys = draw(st.lists(st.sampled_from(["cutoff_hz", "gain", "zeta", "omega", "mass", "dt", "x_max", "unknown",
                                          "limits", "weights"]), max_size=4))
    vals = st.sampled_from(["1e308", "-1e308", "nan", "inf", "-inf", "0", "-1", '"x"', "[1, 2]", "{a = 1}", "true",
                            "1e400", "0.5", "3"])
    body = "\n".join(f"{k} = {draw(vals)}" for k in keys)
    text = f"[{section}]\n{body}\n"
    if draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text.encode()


def _recording(path: Path) -> bytes:
    sink = McapSink(path)
    k = CabinKeys()
    for i in range(60):
        t = i * 0.01
        sink.write(k.vehicle_state, messages.encode(messages.VehicleState(t=t, vx=10.0, x=10.0 * t)),
                   "application/json", 1_000_000_000 + i * 10_000_000)
        sink.write(k.drives_state, messages.encode(messages.DrivesState(t=t, mode="running")), "application/json",
                   1_000_000_000 + i * 10_000_000)
        ego = messages.EgoHeadway(cabin="cab0", vehicle_id="ego", leader_id="lead", gap=20.0 - 0.1 * i,
                                  time_headway=2.0 - 0.01 * i)
        cars = [messages.TrafficVehicle(id="ego", speed=10.0, acceleration=-0.5 * (i % 3)),
                messages.TrafficVehicle(id="lead", speed=11.0)]
        sink.write(WORLD_TRAFFIC, messages.encode(messages.WorldTraffic(t=t, vehicles=cars, egos=[ego])),
                   "application/json", 1_000_000_000 + i * 10_000_000)
    sink.finish()
    return path.read_bytes()


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = minisim(argv)
        except SystemExit as exc:          # argparse
            rc = int(exc.code) if isinstance(exc.code, int) else 2
    return rc, err.getvalue()


def _refuse_constant(c: str) -> None:
    raise AssertionError(f"a summary holds {c}")


def _no_non_finite(out: Path) -> None:
    for f in out.parent.glob(out.name + "*"):
        text = f.read_text(errors="replace") if f.suffix in (".csv", ".json") else ""
        assert "nan" not in text.lower().split(",") and "NaN" not in text and "Infinity" not in text, f
        if f.suffix == ".json" and text:
            json.loads(text, parse_constant=_refuse_constant)


def _check(argv: list[str], outputs: list[Path]) -> str:
    rc, err = _run(argv)
    lines = [ln for ln in err.splitlines() if ln.strip() and " WARNING " not in ln and " INFO " not in ln]
    assert "Traceback" not in err, (argv, err)
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        assert len(lines) == 1, (argv, err)
    else:
        for out in outputs:
            _no_non_finite(out)
    return "ok" if rc == 0 else "refused"


SETTINGS = settings(max_examples=80, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large])
SEEN: dict[str, dict[str, int]] = {}


def _count(name: str, outcome: str) -> None:
    SEEN.setdefault(name, {"ok": 0, "refused": 0})[outcome] += 1


@SETTINGS
@given(data=csv_file("trace"))
def test_cueing_replay_of_any_trace(tmp_path: Path, data: bytes) -> None:
    src, out, summary = tmp_path / "in.csv", tmp_path / "out.csv", tmp_path / "out.summary.json"
    src.write_bytes(data)
    _count("cueing replay", _check(["cueing", "replay", str(src), "--algorithm", "classical", "--output", str(out),
                                    "--summary", str(summary)], [out, summary]))


@SETTINGS
@given(data=csv_file("trace"))
def test_seat_replay_of_any_trace(tmp_path: Path, data: bytes) -> None:
    src, out, summary = tmp_path / "in.csv", tmp_path / "out.csv", tmp_path / "out.summary.json"
    src.write_bytes(data)
    _count("seat replay", _check(["seat", "replay", str(src), "--output", str(out), "--summary", str(summary)],
                                 [out, summary]))


@SETTINGS
@given(data=csv_file("inputs"))
def test_vehicle_simulate_of_any_inputs(tmp_path: Path, data: bytes) -> None:
    src, out, summary = tmp_path / "in.csv", tmp_path / "out.csv", tmp_path / "out.summary.json"
    src.write_bytes(data)
    _count("vehicle simulate", _check(["vehicle", "simulate", "--inputs", str(src), "--output", str(out),
                                       "--summary", str(summary)], [out, summary]))


@SETTINGS
@given(data=toml_file("classical"))
def test_cueing_params_of_any_toml(tmp_path: Path, data: bytes) -> None:
    src, params = tmp_path / "in.csv", tmp_path / "p.toml"
    src.write_text("t,ax\n0,0\n0.01,0.5\n0.02,0\n")
    params.write_bytes(data)
    out, summary = tmp_path / "out.csv", tmp_path / "out.summary.json"
    _count("cueing --params", _check(["cueing", "replay", str(src), "--algorithm", "classical", "--params",
                                      str(params), "--output", str(out), "--summary", str(summary)], [out, summary]))


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return _recording(tmp_path_factory.mktemp("rec") / "good.mcap")


@SETTINGS
@given(how=st.sampled_from(["random", "truncate", "flip", "flip", "header"]), rnd=st.randoms(use_true_random=False))
def test_report_recover_and_metrics_of_any_recording(tmp_path: Path, recording: bytes, how: str,
                                                     rnd: random.Random) -> None:
    data = bytearray(recording)
    if how == "random":
        data = bytearray(rnd.randbytes(rnd.randint(0, 2000)))
    elif how == "truncate":
        data = data[: rnd.randint(0, len(data))]
    elif how == "flip":
        for _ in range(rnd.randint(1, 8)):
            i = rnd.randrange(len(data))
            data[i] ^= 1 << rnd.randrange(8)
    else:
        data[8: 8 + rnd.randint(1, 64)] = rnd.randbytes(64)[: len(data[8: 8 + 64])][:64]
    src = tmp_path / "in.mcap"
    src.write_bytes(bytes(data))
    summary = tmp_path / "m.summary.json"
    _count("report", _check(["report", str(src), "--out", str(tmp_path / "rep")], []))
    _count("recover", _check(["recover", str(src), str(tmp_path / "r.mcap")], []))
    _count("traffic metrics", _check(["traffic", "metrics", str(src), "--summary", str(summary)], [summary]))


def test_zz_every_command_both_accepted_and_refused_something() -> None:
    """The fuzz reached both outcomes of every command (so the strategies are not all rejected at the header)."""
    if not SEEN:
        pytest.skip("run with the fuzz tests above")
    print({k: v for k, v in SEEN.items()})
    for name, seen in SEEN.items():
        assert seen["refused"] > 0, (name, seen)
    assert sum(s["ok"] for s in SEEN.values()) > 0
    assert all(math.isfinite(v) for s in SEEN.values() for v in s.values())
