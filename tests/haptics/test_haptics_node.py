"""The haptics node: the runner without Zenoh (stale feedback, faults, resume), the CLI's one-line errors, and the
real process over Zenoh on 127.0.0.1 turning drives/state + vehicle/state into haptics/torque."""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading

import pytest

from services.common.bus import BusOptions, Node, query_one
from services.common.loop import RateLoop
from services.common.messages import AxisState, DrivesState, HapticsTorque, Status, VehicleState
from services.haptics import controller as ctl
from services.haptics.__main__ import main
from services.haptics.node import HapticsRunner, wheel_axis
from tests.conftest import ROOT, Proc, child_env, free_port

WAIT = 20.0
P = ctl.load_haptics_params()
M = -60.0   # [N·m] aligning moment: the held wheel renders η_b M/n = −3.19 N·m
EXPECTED = P.linkage.efficiency_backward * M / P.linkage.ratio


def drives(angle: float, t: float = 0.0, fault: str = "", mode: str = "running") -> DrivesState:
    return DrivesState(t=t, mode=mode, axes=[
        AxisState(name="rail", node_id=1), AxisState(name="seat", node_id=2),
        AxisState(name="wheel", node_id=3, position=angle, velocity=0.0, fault=fault)])


def test_wheel_axis_by_name_then_node_id() -> None:
    assert wheel_axis(drives(0.3)).position == 0.3                              # type: ignore[union-attr]
    ds = DrivesState(axes=[AxisState(name="steer", node_id=3, position=0.2)])
    assert wheel_axis(ds).position == 0.2                                       # type: ignore[union-attr]
    assert wheel_axis(DrivesState(axes=[AxisState(name="rail", node_id=1)])) is None


def test_runner_renders_then_ramps_to_zero_when_stale_and_resumes_without_jump() -> None:
    r = HapticsRunner(P, ramp_rate=40.0)
    vs = VehicleState(aligning_torque=M, speed=15.0)
    ax = wheel_axis(drives(0.4))
    for _ in range(12_000):
        msg = r.tick(ax, True, vs, True, 0.0)
    assert msg.torque == pytest.approx(EXPECTED, rel=1e-4) and not r.feedback_stale
    # stale: ramps at 40 N·m/s = 0.04 N·m per tick, reaches 0 and stays
    seen = [r.tick(ax, False, vs, True, 0.0).torque for _ in range(100)]
    assert seen[0] == pytest.approx(EXPECTED + 0.04)
    assert all(b >= a for a, b in itertools.pairwise(seen)) and seen[-1] == 0.0
    f = r.figures()
    assert f["feedback_stale"] is True and f["stale_reason"] == "wheel feedback stale" and f["stale_ticks"] == 100
    # a faulted axis is not rendered either
    r.tick(wheel_axis(drives(0.4, fault="following error")), True, vs, True, 0.0)
    assert r.feedback_stale and "fault" in str(r.figures()["stale_reason"])
    # fresh again: starts from the last torque (0), limited by the torque rate
    m2 = r.tick(ax, True, vs, True, 0.0)
    assert not r.feedback_stale and abs(m2.torque) <= P.controller.torque_rate_max * P.controller.dt + 1e-12
    # stale vehicle: no aligning moment (the wheel settles to 0 torque when held)
    for _ in range(12_000):
        m3 = r.tick(ax, True, vs, False, 0.0)
    assert r.vehicle_stale and abs(m3.torque) < 1e-3


def test_cli_bad_input_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: object) -> None:
    assert main(["--params", "/nonexistent/haptics.toml"]) == 2
    err = capsys.readouterr().err
    assert "file not found" in err and err.count("\n") == 1
    assert main(["--stale", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    p = subprocess.run([sys.executable, "-m", "services.haptics", "--connect", "nonsense"], cwd=ROOT, env=child_env(),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "invalid endpoint" in p.stderr


def test_node_publishes_torque_from_feedback_and_flags_stale(procs: list[Proc]) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc = Proc([sys.executable, "-m", "services.haptics", "--listen", ep, "--connect", "tcp/127.0.0.1:1"])
    procs.append(proc)
    with Node("test", BusOptions(connect=(ep,))) as node:
        got: list[HapticsTorque] = []
        settled = threading.Event()
        zeroed = threading.Event()
        phase = {"stale": False}

        def on_torque(m: HapticsTorque) -> None:
            got.append(m)
            if not phase["stale"] and abs(m.torque - EXPECTED) < 0.05 * abs(EXPECTED):
                settled.set()
            if phase["stale"] and m.torque == 0.0:
                zeroed.set()

        node.subscriber(node.keys.haptics_torque, HapticsTorque, on_torque)
        pub_d = node.publisher(node.keys.drives_state, DrivesState)
        pub_v = node.publisher(node.keys.vehicle_state, VehicleState)
        assert pub_d.wait_for_subscribers(WAIT), proc.p.stderr.read().decode() if proc.p.poll() is not None else ""
        assert pub_v.wait_for_subscribers(WAIT)
        loop = RateLoop(1000.0)   # pacing only
        k = 0
        while not settled.is_set() and k < 20_000:
            loop.wait()
            pub_d.put(drives(0.4, t=k * 0.001))
            pub_v.put(VehicleState(t=k * 0.001, aligning_torque=M, speed=15.0))
            k += 1
        assert settled.is_set(), f"{len(got)} torques, last {got[-1].torque if got else None}"
        assert all(m.injected_damping >= 0 for m in got)
        # the gateway goes silent: the torque ramps to 0 and the status says why
        phase["stale"] = True
        assert zeroed.wait(WAIT), f"last torque {got[-1].torque}"
        st = query_one(node.session, node.keys.status("haptics"), Status, WAIT)
        assert st is not None and st.extra["feedback_stale"] is True and st.extra["stale_reason"]
        assert st.loop is not None and st.loop.rate_hz == 1000.0
        assert "energy_j" in st.extra and "injected_damping" in st.extra
