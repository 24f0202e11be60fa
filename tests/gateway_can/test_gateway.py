"""The gateway with ``minisim-drives`` over udp_multicast and the test's own Zenoh node, in separate processes.

One rig per module (emulator + gateway, each its own process; the test's node listens on a free loopback port
and both connect to it); the tests run in file order and each one first brings the gateway back to 'running'.
Waits are on received messages (conditions with timeouts); nothing asserts wall time.

Time alignment for tracking: ``drives/state.t`` is the simulation time of the rail setpoint the drives were
executing at the SYNC that state reports (the jitter buffer's playback clock), so the filtered position is
compared with the setpoint sine at that same ``t``.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator

import pytest

from services.common import canbus
from services.common.bus import BusOptions, Node, query_one
from services.common.loop import RateLoop
from services.common.messages import DriverInput, DrivesState, EStop, GatewayCommand, PlatformSetpoint, Status
from services.drives import objects as ob
from services.gateway_can.node import MAX_EFFECT_LATENCY_NS, EffectLatency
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
        msg = GatewayCommand(command=command, seq=self.seq, reason="test", sender="operator")  # type: ignore[arg-type]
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
    # the test's node plays cueing (the gateway takes setpoints only from the cueing source it locked on to)
    with Node("cueing", BusOptions(listen=(ep,), connect=())) as node:
        node.subscriber(node.keys.driver_input, DriverInput, CABIN.append)
        drives = Proc([sys.executable, "-m", "services.drives", *can_args, "--connect", ep,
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


def test_setpoints_move_the_platform(rig: Rig) -> None:
    """cueing/platform_setpoint over Zenoh reaches the drives: the rail moves towards a 0.1 m setpoint. On a loaded
    machine the test's publisher can stall past the 50 ms watchdog (the gateway then returns to neutral, as it
    must): the test resumes and tries again, up to three times."""
    ramp = lambda t: 0.1 * min(t, 1.0)                                       # noqa: E731  0 → 0.1 m in 1 s
    for _ in range(3):
        rig.running()
        stop = threading.Event()
        pub = threading.Thread(target=rig.publish, args=(ramp, 30.0, 500.0, stop.is_set))
        pub.start()
        try:
            m = rig.wait(lambda m: m.axes[0].position > 0.05 or m.mode != "running", WAIT)
        finally:
            stop.set()
            pub.join()
        if m.mode == "running":
            break
    assert m.mode == "running" and m.axes[0].position > 0.05, m


def test_estop_quick_stop_latched_until_release_and_reset(rig: Rig) -> None:
    """The e-stop and command CLIs over Zenoh (the quick stop while moving is tested in lock-step)."""
    rig.running()
    res = rig.cli("estop", "--reason", "test")
    assert res.returncode == 0, res.stderr
    m = rig.wait(lambda m: m.estop and m.mode == "quick_stop", WAIT)
    m = rig.wait(lambda m: m.axes[0].state == "switch_on_disabled", WAIT)
    assert m.mode == "quick_stop" and m.estop
    # a reset while the e-stop is pressed is answered as refused, with the reason; the CLI exits 1 and says it
    rig.command("reset")
    assert rig.last.mode == "quick_stop" and rig.last.estop
    assert rig.last.command_refused == "reset refused: the e-stop is still active"
    res = rig.cli("command", "reset")
    assert res.returncode == 1 and "refused by the gateway: reset refused: the e-stop is still active" in res.stderr
    # a release from anyone but an operator is refused (it was once taken from an unauthenticated peer)
    fake = rig.node.publisher(rig.node.keys.estop, EStop)
    for _ in range(int(WAIT / 0.05)):                                  # repeated until taken, as the CLI does
        fake.put(EStop(active=False, seq=77, sender="display"))
        with rig.cond:
            if rig.cond.wait_for(lambda: rig.last.estop_seq == 77, 0.05):
                break
    m = rig.last
    assert "not an operator" in m.estop_refused and m.mode == "quick_stop"
    res = rig.cli("estop", "--release")
    assert res.returncode == 0, res.stderr
    assert rig.last.estop                                              # still latched
    res = rig.cli("command", "reset")
    assert res.returncode == 0 and "carried out" in res.stdout, res.stderr
    rig.wait(lambda m: m.mode == "running" and not m.estop, WAIT)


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


def test_estop_cli_believes_only_the_gateways_echo_of_its_own_request() -> None:
    """A fake ``drives/state`` saying "e-stop latched" once made the CLI report it with no gateway running. Here one
    comes from a node calling itself the gateway, without the echo of the CLI's request: exit 1."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    stop = threading.Event()
    with Node("gateway_can", BusOptions(listen=(ep,), connect=())) as liar:
        pub = liar.publisher(liar.keys.drives_state, DrivesState)

        def lie() -> None:
            while not stop.wait(0.01):
                pub.put(DrivesState(mode="quick_stop", estop=True, command_seq=1))

        th = threading.Thread(target=lie)
        th.start()
        try:
            res = subprocess.run([sys.executable, "-m", "services.gateway_can.cli", "estop", "--timeout", "1",
                                  "--connect", ep], capture_output=True, text=True, timeout=60, env=child_env(),
                                 cwd=ROOT)
        finally:
            stop.set()
            th.join()
    assert res.returncode == 1 and "no acknowledgement of the e-stop" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_a_bad_input_stamp_is_counted_not_recorded_as_a_latency() -> None:
    """The driver → CAN latency takes its stamps from the bus: a forged or skewed one (a fuzzed 2⁷⁰ ns once stopped
    the gateway with an OverflowError) is counted and left out of the figures."""
    lat = EffectLatency(size=8)
    for ns in (2_000_000, 2**70, -5, 4_000_000, MAX_EFFECT_LATENCY_NS + 1):
        lat.add("rail", ns)
    f = lat.figures()
    assert f["driver_to_can_rail_samples"] == 2 and f["driver_to_can_implausible_stamps"] == 3
    assert f["driver_to_can_rail_ms_max"] == 4.0 and f["driver_to_can_rail_ms_p50"] == 3.0
