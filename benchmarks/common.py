"""What every benchmark shares: the result row, child processes that are always ended, realistic messages.

A benchmark module exposes ``run(*, quick=False, report=...) -> list[Row]``; ``python -m benchmarks``
collects the rows and prints them as one table. Figures are printed, never asserted.

Timing-critical parts (publishers, subscribers, loops) run in child processes started with :class:`Child`:
the parent only orchestrates, so its progress display cannot disturb them. Children talk to the parent in
lines on stdout (``ready …``, ``result {json}``) and read commands on stdin; their stderr goes to a
temporary file whose tail is quoted when a child fails.
"""

from __future__ import annotations

import json
import math
import os
import platform
import queue
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from services.common.loop import percentile_stats
from services.common.messages import (
    MESSAGE_TYPES,
    AxisState,
    DriverInput,
    DrivesState,
    EgoHeadway,
    EStop,
    GatewayCommand,
    HapticsTorque,
    KeyStats,
    LoopStats,
    Message,
    PlatformSetpoint,
    SeatSetpoint,
    Status,
    TrafficVehicle,
    VehicleState,
    WorldTraffic,
)

PROJECT_ROOT = Path(__file__).resolve().parents[1]

Report = Callable[[str], None]
"""Progress callback: a short description of what a benchmark is doing now."""


def no_report(_: str) -> None:
    """A :data:`Report` that shows nothing."""


@dataclass(frozen=True, slots=True)
class Row:
    """One figure of the result table."""

    benchmark: str
    figure: str
    value: float | int | str
    unit: str = ""
    notes: str = ""


class Runner(Protocol):
    """The ``run`` function of a benchmark module."""

    def __call__(self, *, quick: bool = False, report: Report = no_report) -> list[Row]: ...


class BenchError(RuntimeError):
    """A benchmark could not produce its figures (a child failed, timed out or never became ready)."""


def machine_line() -> str:
    """Platform, CPU count and Python version of this machine, on one line."""
    return (
        f"{platform.platform()} · {platform.machine() or '?'} · {os.cpu_count()} CPUs"
        f" · Python {platform.python_version()} ({platform.python_implementation()})"
    )


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (callers retry if it is taken meanwhile)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def stats_us(values_ns: Sequence[int] | np.ndarray) -> dict[str, float]:
    """p50, p99 and max (µs) of nanosecond values, plus their count."""
    arr = np.asarray(values_ns, dtype=np.int64)
    p50, p99, vmax = percentile_stats(arr)
    return {"n": int(arr.size), "p50_us": p50, "p99_us": p99, "max_us": vmax}


def fmt_value(value: float | int | str) -> str:
    """A figure as the table shows it: ints whole, floats with 3 significant digits (at least)."""
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    if not math.isfinite(value):
        return str(value)
    a = abs(value)
    if a >= 1000:
        return f"{value:,.0f}"
    if a >= 100:
        return f"{value:.0f}"
    if a >= 10:
        return f"{value:.1f}"
    if a >= 1:
        return f"{value:.2f}"
    return f"{value:.3f}"


# --- child processes -------------------------------------------------------------------------------


def module_argv(module: str, *args: str) -> list[str]:
    """``python -m module args…`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


def minisim_argv(*args: str) -> list[str]:
    """The ``minisim`` console script next to this interpreter (or ``python -m services.launcher``)."""
    script = Path(sys.executable).parent / "minisim"
    if script.exists():
        return [str(script), *args]
    return module_argv("services.launcher", *args)


_EOF = object()


class Child:
    """A child process that is always ended: ``with Child(argv, "name") as c: c.expect("ready")``.

    On leaving the ``with`` block a child still running gets SIGTERM, then SIGKILL after ``term_timeout``.
    """

    def __init__(self, argv: list[str], name: str, *, term_timeout: float = 5.0) -> None:
        self.name = name
        self.argv = argv
        self.term_timeout = term_timeout
        self._stderr: IO[str] = tempfile.TemporaryFile(mode="w+", prefix=f"bench-{name}-")  # noqa: SIM115
        self._lines: queue.Queue[str | object] = queue.Queue()
        self._seen: list[str] = []
        try:
            self.proc = subprocess.Popen(
                argv,
                cwd=PROJECT_ROOT,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                text=True,
                bufsize=1,
            )
        except BaseException:
            self._stderr.close()
            raise
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                self._lines.put(line.rstrip("\n"))
        except (OSError, ValueError):
            pass
        finally:
            self._lines.put(_EOF)

    def stderr_tail(self, chars: int = 1500) -> str:
        try:
            self._stderr.flush()
            self._stderr.seek(0)
            text = self._stderr.read()
        except (OSError, ValueError):
            return ""
        return text[-chars:].strip()

    def _fail(self, what: str) -> BenchError:
        rc = self.proc.poll()
        state = "still running" if rc is None else f"exit status {rc}"
        tail = self.stderr_tail()
        out = " | ".join(self._seen[-5:])
        msg = f"{self.name}: {what} ({state})"
        if out:
            msg += f"; stdout: {out}"
        if tail:
            msg += f"; stderr: {tail}"
        return BenchError(msg)

    def expect(self, tag: str, timeout: float, *, watch: Sequence[Child] = ()) -> str:
        """Wait for a stdout line ``tag …`` and return the rest of it; other lines are skipped.

        Fails at once if this child ends its output first, or if one of the ``watch`` children exits.
        """
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self._fail(f"no {tag!r} line within {timeout:.0f} s")
            for other in watch:
                if other.proc.poll() is not None:
                    raise other._fail(f"exited while {self.name} was waiting for {tag!r}")
            try:
                item = self._lines.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                continue
            if item is _EOF:
                self._lines.put(_EOF)  # later calls see the end too
                try:
                    self.proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
                raise self._fail(f"ended its output before a {tag!r} line")
            assert isinstance(item, str)
            self._seen.append(item)
            if item == tag or item.startswith(tag + " "):
                return item[len(tag):].strip()

    def result(self, timeout: float, *, watch: Sequence[Child] = ()) -> dict[str, Any]:
        """The JSON object of the child's ``result {…}`` line."""
        text = self.expect("result", timeout, watch=watch)
        data = json.loads(text)
        if not isinstance(data, dict):
            raise self._fail(f"result is not a JSON object: {text[:200]}")
        return data

    def send(self, line: str) -> None:
        """Write one line to the child's stdin."""
        if self.proc.stdin is None:
            raise self._fail("stdin closed")
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError, OSError):
            raise self._fail(f"cannot send {line!r}") from None

    def interrupt(self) -> None:
        """SIGINT (what Ctrl-C sends): minisim services stop cleanly on it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)

    def finish(self, timeout: float) -> int:
        """Wait for the child to exit by itself; end it and raise if it does not within ``timeout``."""
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise self._fail(f"did not exit within {timeout:.0f} s") from None
        if rc != 0:
            raise self._fail("failed")
        return rc

    def stop(self) -> None:
        """End the child if it still runs (SIGTERM, then SIGKILL) and release its pipes."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=self.term_timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                try:
                    self.proc.wait(timeout=self.term_timeout)
                except subprocess.TimeoutExpired:
                    pass
        for stream in (self.proc.stdin, self.proc.stdout):
            if stream is not None:
                try:
                    stream.close()
                except OSError:
                    pass
        self._reader.join(timeout=1.0)
        self._stderr.close()

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def emit(tag: str, payload: dict[str, Any] | str = "") -> None:
    """Child side: one protocol line on stdout, flushed."""
    text = payload if isinstance(payload, str) else json.dumps(payload)
    print(f"{tag} {text}".rstrip(), flush=True)


# --- realistic messages ----------------------------------------------------------------------------


def vehicle_state(seed: int = 1) -> VehicleState:
    """A VehicleState with every field set to a plausible non-round value (JSON size as in a real run)."""
    r = random.Random(seed)
    return VehicleState(
        t=r.uniform(10, 600), stamp_ns=time.time_ns(),
        x=r.uniform(-800, 800), y=r.uniform(-800, 800), z=r.uniform(0, 5),
        yaw=r.uniform(-math.pi, math.pi), pitch=r.uniform(-0.05, 0.05), roll=r.uniform(-0.05, 0.05),
        vx=r.uniform(5, 35), vy=r.uniform(-0.5, 0.5),
        yaw_rate=r.uniform(-0.3, 0.3), pitch_rate=r.uniform(-0.1, 0.1), roll_rate=r.uniform(-0.1, 0.1),
        ax=r.uniform(-3, 3), ay=r.uniform(-3, 3), speed=r.uniform(5, 35),
        head_specific_force=[r.uniform(-3, 3), r.uniform(-3, 3), 9.80665 + r.uniform(-0.5, 0.5)],
        head_angular_velocity=[r.uniform(-0.1, 0.1) for _ in range(3)],
        engine_rpm=r.uniform(800, 6000), gear=3, clutch_state="locked", stalled=False,
        wheel_speeds=[r.uniform(20, 100) for _ in range(4)],
        aligning_torque=r.uniform(-20, 20), steer=r.uniform(-1, 1), road_wheel_angle=r.uniform(-0.07, 0.07),
        lane="E12_0",
    )


def sample_messages(seed: int = 1) -> dict[str, Message]:
    """One realistic message per type name (WorldTraffic with 50 vehicles, DrivesState with 3 axes, …)."""
    r = random.Random(seed)
    now = time.time_ns()
    t = r.uniform(10, 600)
    axes = [
        AxisState(name=name, node_id=i + 1, position=r.uniform(-0.4, 0.4), velocity=r.uniform(-1, 1),
                  acceleration=r.uniform(-5, 5), torque=r.uniform(-10, 10), raw_position=r.uniform(-0.4, 0.4),
                  raw_velocity=r.uniform(-1, 1), state="operation_enabled", fault="")
        for i, name in enumerate(("rail", "seat", "wheel"))
    ]
    vehicles = [
        TrafficVehicle(id=f"flow{i // 10}.{i % 10}", type="passenger" if i % 5 else "truck",
                       x=r.uniform(-800, 800), y=r.uniform(-800, 800), z=r.uniform(0, 5),
                       yaw=r.uniform(-math.pi, math.pi), speed=r.uniform(0, 35), acceleration=r.uniform(-3, 3),
                       length=4.5 if i % 5 else 12.0, width=1.8 if i % 5 else 2.5, lane=f"E{i % 17}_{i % 3}",
                       brake_light=i % 4 == 0)
        for i in range(50)
    ]
    egos = [EgoHeadway(cabin="cab0", vehicle_id="ego0", leader_id="flow0.3", gap=r.uniform(5, 60),
                       time_headway=r.uniform(0.5, 3), ttc=None)]
    services = ("vehicle", "driver", "cueing", "seat", "haptics", "drives")
    key_stats = [
        KeyStats(key=f"minisim/cab0/{svc}/{'state' if i % 2 else 'input'}", direction="pub" if i % 2 else "sub",
                 count=r.randrange(10_000, 1_000_000), rate_hz=r.uniform(99, 1001), dropped=0, last_error="")
        for i, svc in enumerate(services)
    ]
    samples: list[Message] = [
        DriverInput(t=t, stamp_ns=now, throttle=r.uniform(0, 1), brake=0.0, clutch=0.0, gear=3,
                    steer=r.uniform(-1, 1), buttons=0, source="auto"),
        vehicle_state(seed),
        PlatformSetpoint(t=t, stamp_ns=now, position=r.uniform(-0.4, 0.4), velocity=r.uniform(-1, 1),
                         acceleration=r.uniform(-5, 5), tilt=0.0, tilt_rate=0.0, algorithm="classical"),
        SeatSetpoint(t=t, stamp_ns=now, angle=r.uniform(-0.1, 0.1), rate=r.uniform(-0.5, 0.5),
                     acceleration=r.uniform(-2, 2), part="seat"),
        HapticsTorque(t=t, stamp_ns=now, torque=r.uniform(-8, 8), injected_damping=r.uniform(0, 0.2)),
        DrivesState(t=t, stamp_ns=now, axes=axes, mode="running", fault="", sync_count=r.randrange(10**6),
                    missed_syncs=2),
        EStop(t=t, stamp_ns=now, active=True, reason="cabin button"),
        GatewayCommand(t=t, stamp_ns=now, command="reset", seq=3, reason="operator"),
        WorldTraffic(t=t, stamp_ns=now, vehicles=vehicles, egos=egos, collisions=0),
        Status(t=0.0, stamp_ns=now, service="vehicle", cabin="cab0", pid=4242, host="simhost", uptime_s=123.4,
               keys=key_stats,
               loop=LoopStats(rate_hz=1000.0, ticks=123_400, overruns=3, period_jitter_p50_us=12.3,
                              period_jitter_p99_us=87.6, period_jitter_max_us=412.0, lateness_p99_us=55.5),
               last_error="", extra={"received": 123_456, "rms_error": 0.0123, "mode": "running", "ok": True}),
    ]
    out = {type(m).__name__: m for m in samples}
    return {name: out[name] for name in MESSAGE_TYPES if name in out}
