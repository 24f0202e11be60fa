"""``minisim up`` and ``minisim status`` as a user runs them: real processes over Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.common.record import read_messages
from services.launcher.registry import SERVICES
from tests.conftest import ROOT, Proc, child_env, free_port, minisim_cmd

PROBE = f"{sys.executable} -m tests.launcher.probe_service"
ONLY_EXTRAS = ("--only", "recorder", "--no-record")   # supervise only the --service processes of the test


def up(tmp: Path, *args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess[str], Path, str]:
    port = free_port()
    out = tmp / "run"
    cmd = minisim_cmd("up", "--out", str(out), "--router-listen", f"tcp/127.0.0.1:{port}", "--no-live", *args)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=child_env(), cwd=ROOT)
    return res, out, f"tcp/127.0.0.1:{port}"


def test_up_starts_the_services_sees_them_alive_and_stops_them_cleanly(tmp_path: Path) -> None:
    res, out, _ = up(tmp_path, "--duration", "5", "--service", f"probe={PROBE} --name probe")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "recorder is alive" in res.stdout and "probe is alive" in res.stdout
    assert "not yet implemented" in res.stdout           # says what is missing, never fakes it
    report = json.loads((out / "up.json").read_text())
    assert report["ok"] is True and report["failures"] == []
    by_name = {s["name"]: s for s in report["services"]}
    existing = {spec.name for spec in SERVICES if spec.exists()}
    # one machine: the emulated drives run inside the gateway's process (--drives in-gateway, the default)
    assert set(by_name) == {"recorder", "probe"} | existing - {"drives"}
    assert "--emulate-drives" in by_name["gateway_can"]["argv"]
    assert set(report["missing"]) == {spec.name for spec in SERVICES} - existing
    assert all(s["exit_code"] == 0 and s["alive_after_s"] is not None for s in by_name.values())
    assert 5.0 <= report["duration_s"] < 60
    # the recording is a finished file holding the probe's messages (≈100 Hz for ≈5 s)
    got = [r for r in read_messages(out / "recording.mcap", allow_truncated=False)
           if r.topic == "minisim/cab0/haptics/torque"]
    assert len(got) > 100
    assert got[0].schema_name == "minisim.HapticsTorque"
    page = (out / "report.html").read_text()
    assert "minisim/cab0/haptics/torque" in page and "probe" in page


def test_a_service_that_fails_to_start_makes_up_fail_and_name_it(tmp_path: Path) -> None:
    res, out, _ = up(tmp_path, "--duration", "5", *ONLY_EXTRAS,
                     "--service", f"crasher={sys.executable} -c 'import sys; sys.exit(3)'",
                     "--service", f"probe={PROBE} --name probe")
    assert res.returncode == 1
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("minisim up: error: crasher exited with status 3"), res.stderr
    report = json.loads((out / "up.json").read_text())
    assert report["ok"] is False
    assert [f.split(":")[0] for f in report["failures"]] == ["crasher"]   # the probe was stopped, did not fail
    assert {s["name"]: s["exit_code"] for s in report["services"]}["crasher"] == 3


def test_a_service_that_crashes_while_running_makes_up_fail(tmp_path: Path) -> None:
    res, out, _ = up(tmp_path, "--duration", "30", *ONLY_EXTRAS,
                     "--service", f"probe={PROBE} --name probe",
                     "--service", f"flaky={PROBE} --name flaky --crash-after 1")
    assert res.returncode == 1
    assert "flaky exited with status 4 before the end of the run" in res.stderr
    report = json.loads((out / "up.json").read_text())
    assert report["duration_s"] < 25           # it stopped at the crash, not at the end of --duration
    codes = {s["name"]: s["exit_code"] for s in report["services"]}
    assert codes["flaky"] == 4 and all(c == 0 for n, c in codes.items() if n != "flaky")


def test_a_service_that_never_comes_alive_is_named(tmp_path: Path) -> None:
    res, _, _ = up(tmp_path, "--duration", "5", *ONLY_EXTRAS, "--alive-timeout", "2",
                   "--service", f"mute={sys.executable} -c 'import time; time.sleep(60)'")
    assert res.returncode == 1
    assert "not alive within 2 s: mute" in res.stderr


def test_status_lists_the_services_of_a_running_up_and_fails_when_none_answer(tmp_path: Path,
                                                                               procs: list[Proc]) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = Proc(minisim_cmd("up", "--out", str(tmp_path / "run"), "--router-listen", ep, "--no-live", "--duration",
                         "0", "--service", f"probe={PROBE} --name probe"), text=True)
    procs.append(p)
    ready = threading.Event()

    def watch() -> None:
        assert p.p.stdout is not None
        for line in p.p.stdout:
            if line.startswith("all ") and "services alive" in line:
                ready.set()
                return

    threading.Thread(target=watch, daemon=True).start()
    assert ready.wait(60), "up did not report its services alive"
    res = subprocess.run(minisim_cmd("status", "--connect", ep, "--json", "--timeout", "5"), capture_output=True,
                         text=True, timeout=60, env=child_env(), cwd=ROOT)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert {"minisim/cab0/alive/probe", "minisim/cab0/alive/recorder"} <= set(doc["alive"])
    probe = next(s for s in doc["status"] if s["service"] == "probe")
    assert probe["loop"]["rate_hz"] == 100.0 and probe["loop"]["ticks"] > 0
    assert probe["keys"][0]["key"] == "minisim/cab0/haptics/torque" and probe["keys"][0]["count"] > 0
    p.p.send_signal(2)  # Ctrl-C
    assert p.p.wait(60) == 0
    # nothing runs any more: status says so and exits 1
    none = subprocess.run(minisim_cmd("status", "--connect", ep, "--timeout", "1"), capture_output=True, text=True,
                          timeout=60, env=child_env(), cwd=ROOT)
    assert none.returncode == 1
    assert "no service answered" in none.stdout


def test_services_do_not_outlive_a_killed_up(tmp_path: Path, procs: list[Proc]) -> None:
    """SIGKILL of ``up`` (no chance to clean up) still ends its services (parent-death signal)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    pid_file = tmp_path / "probe.pid"
    code = f"import os, time; open('{pid_file}', 'w').write(str(os.getpid())); time.sleep(600)"
    p = Proc(minisim_cmd("up", "--out", str(tmp_path / "run"), "--router-listen", ep, "--no-live", "--duration",
                         "0", *ONLY_EXTRAS, "--service", f'sleeper={sys.executable} -c "{code}"',
                         "--alive-timeout", "60"), text=True)
    procs.append(p)
    deadline = time.monotonic() + 60
    while not pid_file.exists() or not pid_file.read_text():
        assert p.p.poll() is None and time.monotonic() < deadline
        threading.Event().wait(0.05)
    child = int(pid_file.read_text())
    p.p.kill()
    p.p.wait(30)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        threading.Event().wait(0.05)
    else:
        os.kill(child, 9)
        raise AssertionError("the service outlived its killed supervisor")
