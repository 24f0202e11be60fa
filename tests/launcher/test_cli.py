"""Bad input on every CLI: exit status 2 and one line naming the problem, never a traceback."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from services.launcher.__main__ import main
from tests.conftest import ROOT, child_env, minisim_cmd


def run_main(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse exits through SystemExit
        rc = int(exc.code or 0)
    err = capsys.readouterr().err
    return rc, err


COMMANDS = ["up", "record", "replay", "status", "router", "recover"]


@pytest.mark.parametrize("cmd", COMMANDS)
def test_unknown_option_is_one_line_and_exit_2(cmd: str, capsys: pytest.CaptureFixture[str]) -> None:
    positional = {"record": ["a.mcap"], "replay": ["a.mcap"], "recover": ["a.mcap", "b.mcap"]}.get(cmd, [])
    rc, err = run_main([cmd, *positional, "--no-such-option"], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith(f"minisim {cmd}: error: ") and "--no-such-option" in err


@pytest.mark.parametrize("cmd", ["up", "status", "replay", "record"])
@pytest.mark.parametrize("endpoint", ["127.0.0.1:7447", "tcp/host:70000", "bogus/x"])
def test_invalid_endpoint_is_refused(cmd: str, endpoint: str, capsys: pytest.CaptureFixture[str],
                                     tmp_path: Path) -> None:
    positional = {"replay": [str(tmp_path / "x.mcap")], "record": [str(tmp_path / "x.mcap")]}.get(cmd, [])
    rc, err = run_main([cmd, *positional, "--connect", endpoint], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and "invalid endpoint" in err and endpoint in err


@pytest.mark.parametrize("content", [None, "{ mode: ", "[1, 2]"])
def test_unreadable_zenoh_config_is_refused(content: str | None, capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    cfg = tmp_path / "zenoh.json5"
    if content is not None:
        cfg.write_text(content)
    rc, err = run_main(["status", "--zenoh-config", str(cfg), "--timeout", "0.1"], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and str(cfg) in err


def test_invalid_cabin_id_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = run_main(["status", "--cabin", "cab/1"], capsys)
    assert rc == 2 and "invalid cabin id" in err and err.count("\n") == 1


def test_file_arguments(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    not_mcap = tmp_path / "notes.txt"
    not_mcap.write_text("hello")
    cases = [
        (["recover", str(tmp_path / "missing.mcap"), str(tmp_path / "out.mcap")], "file not found"),
        (["recover", str(not_mcap), str(tmp_path / "out.mcap")], "not an MCAP file"),
        (["replay", str(not_mcap)], "not an MCAP file"),
        (["record", str(tmp_path / "no" / "such" / "dir.mcap")], "does not exist"),
        (["record", str(tmp_path / "x.mcap"), "--duration", "-1"], "argument --duration: must be a positive number"),
        (["replay", str(tmp_path / "x.mcap"), "--speed", "0"], "argument --speed: must be a positive number"),
        (["up", "--only", "warp_drive"], "unknown service 'warp_drive'"),
        (["up", "--service", "nocommand"], "NAME=COMMAND"),
        (["up", "--duration", "-3"], "argument --duration: must be >= 0"),
    ]
    for args, reason in cases:
        rc, err = run_main(args, capsys)
        assert rc == 2, args
        assert err.count("\n") == 1 and reason in err, (args, err)


def test_top_level_usage(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(c in out for c in COMMANDS)
    rc, err = run_main(["teleport"], capsys)
    assert rc == 2 and "unknown command 'teleport'" in err


def test_console_script_exits_2_with_one_line(tmp_path: Path) -> None:
    res = subprocess.run(minisim_cmd("record", str(tmp_path / "x.mcap"), "--mode", "satellite"),
                         capture_output=True, text=True, timeout=60, env=child_env(), cwd=ROOT)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "invalid choice: 'satellite'" in res.stderr
