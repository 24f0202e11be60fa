"""The gateway with ``minisim-drives`` over udp_multicast and the test's own Zenoh node, in separate processes.

One rig per module (emulator + gateway, each its own process; the test's node listens on a free loopback port
and both connect to it); the tests run in file order and each one first brings the gateway back to 'running'.
Waits are on received messages (conditions with timeouts); nothing asserts wall time.

Time alignment for tracking: ``drives/state.t`` is the simulation time of the rail setpoint the drives were
executing at the SYNC that state reports (the jitter buffer's playback clock), so the filtered position is
compared with the setpoint sine at that same ``t``.
"""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from services.common.bus import BusOptions, Node, query_one
from services.common.loop import RateLoop
from services.common.messages import DriverInput, DrivesState, GatewayCommand, PlatformSetpoint, Status
from services.gateway_can import canbus
from services.gateway_can import objects as ob
from tests.conftest import ROOT, Proc, child_env, free_port

WAIT = 40.0


class Rig:
    def __init__(self, node: Node, endpoint: str, can_port: int, drives: Proc, gateway: Proc) -> None:
        self.node, self.endpoint, self.can_port = node, endpoint, can_port
        self.drives, self.gateway = drives, gateway
        self.cond = threading.Condition()
        self.states: list[DrivesState] = []
        node.subscriber(node.keys.drives_state, DrivesState, self._on_state)
        self.sp = node.publisher(node.keys.platform_setpoint, PlatformSetpoint)
        self.cmd = node.publisher(node.keys.gateway_command, GatewayCommand)
        self.seq = 0

    def _on_state(self, m: DrivesState) -> None:
        with self.cond:
            self.states.append(m)
            if len(self.states) > 20_000:
                del self.states[:10_000]
            self.cond.notify_all()

    @property
    def last(self) -> DrivesState:
        return self.states[-1]

    def wait(self, pred: Callable[[DrivesState], bool], timeout: float = WAIT) -> DrivesState:
        with self.cond:
            ok = self.cond.wait_for(lambda: bool(self.states) and pred(self.states[-1]), timeout)
        assert ok, f"gateway state never matched; last: {self.states[-1] if self.states else None}"
        return self.last

    def status(self, service: str) -> Status:
        st = query_one(self.node.session, self.node.keys.status(service), Status, 10.0)
        assert st is not None, f"no status from {service}"
        return st

    def command(self, command: str) -> DrivesState:
        """Publish a command every 50 ms (on received states) until drives/state acknowledges its seq."""
        self.seq += 1
        msg = GatewayCommand(command=command, seq=self.seq, reason="test")  # type: ignore[arg-type]
        n = [0]

        def acked(m: DrivesState) -> bool:
            n[0] += 1
            if n[0] % 12 == 1:          # every 12th state at 250 Hz: ~50 ms
                self.cmd.put(msg)
            return m.command_seq == self.seq

        return self.wait(acked)

    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "services.gateway_can.cli", *args, "--connect", self.endpoint],
                              capture_output=True, text=True, timeout=120, env=child_env(), cwd=ROOT)

    def running(self) -> DrivesState:
        """Bring the gateway back to 'running' (reset when needed)."""
        m = self.wait(lambda m: m.mode in ("running", "fault", "neutral", "hold", "quick_stop", "homing"))
        if m.mode == "homing":
            m = self.wait(lambda m: m.mode != "homing")
        if m.mode in ("fault", "quick_stop"):
            self.command("reset")
        elif m.mode in ("neutral", "hold"):
            self.command("resume")
        return self.wait(lambda m: m.mode == "running")

    def publish(self, f: Callable[[float], float], duration: float, rate: float = 500.0,
                stop: Callable[[], bool] = lambda: False) -> float:
        """Publish rail setpoints x = f(t) at ``rate`` for ``duration`` s of their own clock (t from 0)."""
        loop = RateLoop(rate, spin_us=0.0)     # sleep only: the gateway's jitter buffer absorbs the jitter
        h = 1e-4
        t = 0.0
        while t <= duration and not stop():
            t = loop.wait() / rate
            self.sp.put(PlatformSetpoint(t=t, position=f(t), velocity=(f(t + h) - f(t - h)) / (2 * h)))
        return t

    def sdo_download(self, axis: str, index: int, sub: int, value: int) -> None:
        """One expedited SDO download (4 bytes) from the test, as any CANopen tool would send it."""
        bus = canbus.open_bus(canbus.CanOptions(port=self.can_port))
        try:
            import can

            data = struct.pack("<BHBI", 0x23, index, sub, value & 0xFFFFFFFF)
            bus.send(can.Message(arbitration_id=0x600 + ob.NODE_IDS[axis], data=data, is_extended_id=False))
        finally:
            bus.shutdown()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    port, can_port = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    can_args = ["--can-port", str(can_port)]
    trace = tmp_path_factory.mktemp("cabin") / "trace.csv"
    trace.write_text("t,throttle,brake,clutch,gear,buttons\n0,0.25,0.5,0.0,2,5\n")
    with Node("test", BusOptions(listen=(ep,), connect=())) as node:
        node.subscriber(node.keys.driver_input, DriverInput, CABIN.append)
        drives = Proc([sys.executable, "-m", "services.gateway_can.drives", *can_args, "--connect", ep,
                       "--cabin-trace", str(trace)])
        # normal priority, as `minisim up` runs it. Measured on 2 CPUs: 3–50 of 11 000 deadlines skipped, depending on
        # what else runs; --realtime 10 (SCHED_FIFO) still skipped ~25 under load and starved the emulator into
        # heartbeat gaps of 57 ms, so it is not used here (MINISIM_TEST_RT=PRIO to try it)
        gateway = Proc([sys.executable, "-m", "services.gateway_can", *can_args, "--connect", ep, "--cabin-input",
                        "--realtime", os.environ.get("MINISIM_TEST_RT", "0"),
                        *(["--sync-catch-up", os.environ["MINISIM_TEST_CATCHUP"]]
                          if "MINISIM_TEST_CATCHUP" in os.environ else [])])
        try:
            r = Rig(node, ep, can_port, drives, gateway)
            r.wait(lambda m: m.mode == "running", 60.0)
            yield r
        finally:
            for p in (gateway, drives):
                if p.p.poll() is None:
                    os.kill(p.p.pid, signal.SIGCONT)
                p.end()


CABIN: list[DriverInput] = []


def test_cabin_frames_become_driver_input(rig: Rig) -> None:
    """The emulated acquisition board sends the trace's pedals, lever and buttons; the gateway decodes them."""
    rig.running()
    with rig.cond:
        assert rig.cond.wait_for(lambda: len(CABIN) > 10, WAIT)
    m = CABIN[-1]
    assert m.source == "cabin" and m.gear == 2 and m.buttons == 5
    assert m.throttle == pytest.approx(0.25, abs=1e-4) and m.brake == pytest.approx(0.5, abs=1e-4)
    assert m.steer == pytest.approx(rig.last.axes[2].position, abs=0.01)      # the wheel's filtered angle
    st = rig.status("gateway_can")
    assert int(st.extra["cabin_frames"]) > 10 and int(st.extra["cabin_malformed"]) == 0


def sine(t: float) -> float:
    return 0.2 * math.sin(math.pi * t)        # ±0.2 m at 0.5 Hz


def test_sine_is_tracked_and_no_sync_is_missed(rig: Rig) -> None:
    rig.running()
    g0, d0 = rig.status("gateway_can"), rig.status("drives")
    n0 = len(rig.states)
    rig.publish(sine, 11.0)
    g1, d1 = rig.status("gateway_can"), rig.status("drives")
    with rig.cond:
        got = [m for m in rig.states[n0:] if 1.0 <= m.t <= 11.0 and m.mode == "running"]
    e = np.array([m.axes[0].position - sine(m.t) for m in got])
    rms = float(np.sqrt(np.mean(e ** 2)))
    print(f"tracking: {len(e)} states, RMS {rms * 1e3:.2f} mm, max {np.abs(e).max() * 1e3:.2f} mm")
    assert len(e) > 1000 and rms < 0.005
    # no SYNC cycle missed at 1 kHz over the 11 s: the gateway skipped none (a SYNC sent late after a stall of
    # the loop is caught up, not dropped — counted as late), and the emulator saw every SYNC
    missed = int(g1.extra["missed_syncs"]) - int(g0.extra["missed_syncs"])
    late = int(g1.extra["late_syncs"]) - int(g0.extra["late_syncs"])
    sent = int(g1.extra["sync_count"]) - int(g0.extra["sync_count"])
    seen = int(d1.extra["syncs"]) - int(d0.extra["syncs"])
    elapsed = (g1.uptime_s - g0.uptime_s) * 1000.0
    print(f"SYNC: {sent} sent in {elapsed:.0f} periods, {missed} skipped, {late} late, {seen} seen by the emulator")
    assert sent > 10_000
    # the gateway's and the emulator's statuses are taken some ms apart (each stamps its reply): over that skew the
    # gateway sends one SYNC per ms, so correct the emulator's count by it; what remains is the SYNCs in flight at
    # either end (a caught-up burst)
    skew_ms = ((d1.stamp_ns - g1.stamp_ns) - (d0.stamp_ns - g0.stamp_ns)) / 1e6
    lost = int(d1.extra["syncs_lost"]) - int(d0.extra["syncs_lost"])
    print(f"status skew {skew_ms:+.1f} ms, {lost} SYNC lost (counter gaps seen by the emulator)")
    assert lost == 0                                  # exact: the SYNC counter (CiA 301) shows every gap
    assert abs(seen - skew_ms - sent) <= 100          # and the counts agree up to a caught-up burst in flight
    assert missed == 0


def test_watchdog_returns_to_neutral_gently_then_holds(rig: Rig) -> None:
    rig.running()
    ramp = lambda t: 0.15 * 0.5 * (1 - math.cos(math.pi * min(t, 2.0) / 2.0))   # noqa: E731  0 → 0.15 m in 2 s
    rig.publish(ramp, 3.0)
    n0 = len(rig.states)                                                     # setpoints stop here
    rig.wait(lambda m: m.mode == "neutral", 5.0)
    rig.wait(lambda m: m.mode == "hold", 30.0)
    with rig.cond:
        seg = list(rig.states[n0:])
    # the drives' own time: one period per SYNC (a skipped deadline pauses the emulated drives too, so the
    # setpoint clock m.t would show those pauses as accelerations)
    t = np.array([m.sync_count * 1e-3 for m in seg])
    x = np.array([m.axes[0].raw_position for m in seg])     # the encoder: the platform itself, not the filter
    assert abs(x[-1]) < 0.002 and x[0] > 0.14
    # second difference over ~100 ms (25 states at 250 Hz) of the encoder in drive time: the return stays below
    # 0.1 m/s² (the envelope commands 0.08; quantisation adds ~2e-3 at this spacing)
    k = 25
    # states are not evenly spaced in drive time (late cycles, SYNCs caught up): the three-point second difference
    # for uneven spacing, 2·[(x₂ − x₁)/h₂ − (x₁ − x₀)/h₁]/(h₁ + h₂)
    h1, h2 = t[k:-k] - t[:-2 * k], t[2 * k:] - t[k:-k]
    acc = 2 * ((x[2 * k:] - x[k:-k]) / h2 - (x[k:-k] - x[:-2 * k]) / h1) / (h1 + h2)
    print(f"return to neutral: max |a| {np.abs(acc).max():.4f} m/s² over {t[-1] - t[0]:.1f} s")
    assert np.abs(acc).max() < 0.1
    st = rig.status("gateway_can")
    assert int(st.extra["rail_watchdog_trips"]) >= 1


def test_estop_quick_stop_latched_until_release_and_reset(rig: Rig) -> None:
    rig.running()
    stop = threading.Event()
    pub = threading.Thread(target=rig.publish, args=(lambda t: 0.3 * t, 1.5, 500.0, stop.is_set))
    pub.start()                                                        # moving at 0.3 m/s
    try:
        rig.wait(lambda m: m.axes[0].velocity > 0.2, 10.0)
        res = rig.cli("estop", "--reason", "test")
        assert res.returncode == 0, res.stderr
        m = rig.wait(lambda m: m.estop and m.mode == "quick_stop", 5.0)
    finally:
        stop.set()
        pub.join()
    m = rig.wait(lambda m: abs(m.axes[0].velocity) < 0.005 and m.axes[0].state == "switch_on_disabled", 10.0)
    assert m.mode == "quick_stop" and m.estop
    # a reset while the e-stop is pressed is acknowledged but not carried out
    rig.command("reset")
    assert rig.last.mode == "quick_stop" and rig.last.estop
    res = rig.cli("estop", "--release")
    assert res.returncode == 0, res.stderr
    assert rig.last.estop                                              # still latched
    res = rig.cli("command", "reset")
    assert res.returncode == 0 and "acknowledged" in res.stdout, res.stderr
    rig.wait(lambda m: m.mode == "running" and not m.estop, WAIT)


def test_emcy_faults_the_gateway_and_reset_recovers(rig: Rig) -> None:
    rig.running()
    stop = threading.Event()
    pub = threading.Thread(target=rig.publish, args=(lambda t: 0.05 * math.sin(2 * math.pi * t), 30.0, 500.0,
                                                     stop.is_set))
    pub.start()
    try:
        rig.sdo_download("rail", ob.FOLLOWING_ERROR_WINDOW, 0, 1)          # a 1-increment window: EMCY 0x8611
        m = rig.wait(lambda m: m.mode == "fault", 10.0)
    finally:
        stop.set()
        pub.join()
    assert "EMCY 0x8611" in m.fault and "rail" in m.fault
    rail, seat, wheel = m.axes
    assert "following error" in rail.fault and not seat.fault and not wheel.fault
    # the healthy axes are brought to neutral, then disabled (power off: Ready to switch on)
    m = rig.wait(lambda m: m.axes[1].state == "ready_to_switch_on" and m.axes[2].state == "ready_to_switch_on", 20.0)
    assert abs(m.axes[1].position) < math.radians(0.5)
    st = rig.status("gateway_can")
    assert st.extra["mode"] == "fault" and int(st.extra["emcy_count"]) >= 1 and "EMCY" in str(st.extra["rail_fault"])
    rig.sdo_download("rail", ob.FOLLOWING_ERROR_WINDOW, 0, 3277)
    rig.command("reset")
    rig.wait(lambda m: m.mode == "running" and not m.fault, WAIT)


def test_heartbeat_loss_faults_the_gateway_and_reset_recovers(rig: Rig) -> None:
    rig.running()
    os.kill(rig.drives.p.pid, signal.SIGSTOP)
    try:
        # the three nodes' heartbeats time out one after the other (each on its own phase): wait for all three
        m = rig.wait(lambda m: m.mode == "fault" and all("heartbeat lost" in a.fault for a in m.axes), 10.0)
    finally:
        os.kill(rig.drives.p.pid, signal.SIGCONT)
    assert "heartbeat lost" in m.fault
    st = rig.status("gateway_can")
    assert "heartbeat lost" in str(st.extra["fault"])
    # reset re-boots the nodes, homes, runs. The resumed emulator first works through the SYNCs queued in its
    # socket while it was stopped; on a loaded machine its heartbeat can lapse again meanwhile, which is a new
    # fault (seen once in CI: 156 ms of silence) — an operator resets again, and so does the test (at most 3)
    for _ in range(3):
        rig.command("reset")
        m = rig.wait(lambda m: m.mode in ("running", "fault") and (m.mode == "fault") == bool(m.fault), WAIT)
        if m.mode == "running":
            break
    assert m.mode == "running" and not m.fault


def test_bad_options_exit_2_in_one_line() -> None:
    for args in (["--state-rate", "300"], ["--sync-hz", "-1"], ["--limits", "/nonexistent/gateway.toml"],
                 ["--can-interface", "nope"], ["--axes", "rail,rail"]):
        res = subprocess.run([sys.executable, "-m", "services.gateway_can", *args, "--connect", "tcp/127.0.0.1:9"],
                             capture_output=True, text=True, timeout=60, env=child_env(), cwd=ROOT)
        assert res.returncode == 2, (args, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1, (args, res.stderr)


def test_cli_times_out_without_a_gateway() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Node("lonely", BusOptions(listen=(ep,), connect=())):
        res = subprocess.run([sys.executable, "-m", "services.gateway_can.cli", "command", "hold", "--timeout", "0.5",
                              "--connect", ep], capture_output=True, text=True, timeout=60, env=child_env(), cwd=ROOT)
    assert res.returncode == 1 and "no acknowledgement" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_a_drive_that_never_boots_leaves_the_gateway_up_in_fault(procs: list[Proc]) -> None:
    """Decision: the gateway does not exit; it reports the missing drive (so `minisim up` shows it) and the
    healthy ones stay disabled; a reset tries the boot-up again."""
    port, can_port = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    can_args = ["--can-port", str(can_port)]
    with Node("test", BusOptions(listen=(ep,), connect=())) as node:
        procs.append(Proc([sys.executable, "-m", "services.gateway_can.drives", *can_args, "--no-zenoh",
                           "--axes", "rail,seat"]))
        procs.append(Proc([sys.executable, "-m", "services.gateway_can", *can_args, "--connect", ep,
                           "--boot-timeout", "1"]))
        cond = threading.Condition()
        states: list[DrivesState] = []

        def on_state(m: DrivesState) -> None:
            with cond:
                states.append(m)
                cond.notify_all()

        node.subscriber(node.keys.drives_state, DrivesState, on_state)
        with cond:
            assert cond.wait_for(lambda: bool(states) and states[-1].mode == "fault", WAIT)
        m = states[-1]
        assert "wheel" in m.fault and "no boot-up or heartbeat" in m.fault
        wheel = next(a for a in m.axes if a.name == "wheel")
        assert wheel.state == "offline" and "no boot-up" in wheel.fault
        with cond:
            assert cond.wait_for(lambda: all(a.state == "ready_to_switch_on" for a in states[-1].axes[:2]), WAIT)
        assert procs[-1].p.poll() is None
