"""The cueing node: vehicle state in, platform setpoint out, one algorithm step per new sample.

Event-driven (DESIGN.md, Timing): the newest ``vehicle/state`` wins (RingChannel(1)); each new sample steps the
algorithm as many times as simulated time advanced (samples skipped while busy are stepped with the newest
input, so the platform stays on the vehicle's clock), then publishes ``cueing/platform_setpoint``. The input is
the specific force at the driver's head, x component (``head_specific_force[0]``).

Status (``minisim status``): running RMS perceived error (vehicle vs. simulator, through the same otolith
model), held non-finite inputs, envelope interventions, MPC fallbacks, steps per sample.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

from services.common.bus import Node
from services.common.messages import PlatformSetpoint, VehicleState
from services.cueing import algorithms
from services.cueing.base import MotionLimits, specific_force
from services.cueing.vestibular import Vestibular

MAX_CATCH_UP = 50  # steps per sample at most (a stall longer than 50 dt is not replayed: the clock jumps)


@dataclass
class CueingRunner:
    """The node's numeric part, without Zenoh: feed it vehicle samples (t, ax), get setpoints."""

    algorithm: str
    limits: MotionLimits
    dt: float
    tilt: bool = False
    params_file: str | None = None
    steps: int = 0
    samples: int = 0
    skipped: int = 0
    sq_err: float = 0.0
    _t_last: float | None = None
    _alg: Any = None
    _p: Any = None
    _s: Any = None
    _ves: Vestibular | None = None
    _zv: tuple[float, ...] = field(default_factory=tuple)
    _zs: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        self._alg = algorithms.get(self.algorithm)
        self._p = algorithms.make_params(self._alg, limits=self.limits, dt=self.dt, tilt=self.tilt,
                                         params_file=self.params_file)
        self._s = self._alg.initial_state(self._p)
        self._ves = Vestibular.at(self.dt)
        self._zv = self._ves.otolith_state()
        self._zs = self._ves.otolith_state()

    def feed(self, t: float, ax: float) -> PlatformSetpoint | None:
        """Step as often as ``t`` advanced by whole ``dt`` since the last step; None if not yet one ``dt``."""
        n = 1
        if self._t_last is not None:
            if not math.isfinite(t):
                t = self._t_last + self.dt
            n = round((t - self._t_last) / self.dt)
            if n < 1:
                return None  # faster input than the algorithm's rate (e.g. 1 kHz vehicle, 100 Hz MPC)
            if n > MAX_CATCH_UP:
                self.skipped += n - MAX_CATCH_UP
                n = MAX_CATCH_UP
                self._t_last = t - n * self.dt
            self._t_last += n * self.dt
        else:
            self._t_last = t if math.isfinite(t) else 0.0
        assert self._ves is not None
        cue = None
        for _ in range(n):
            self._s, cue = self._alg.step(self._s, ax, self._p)
            pv, self._zv = self._ves.step_force(self._zv, ax if math.isfinite(ax) else 0.0)
            ps, self._zs = self._ves.step_force(self._zs, float(specific_force(cue.a, cue.tilt)))
            self.sq_err += (pv - ps) ** 2
            self.steps += 1
        self.samples += 1
        assert cue is not None
        return PlatformSetpoint(t=t, position=cue.x, velocity=cue.v, acceleration=cue.a, tilt=cue.tilt,
                                tilt_rate=cue.tilt_rate, algorithm=self.algorithm)

    def figures(self) -> dict[str, float | int | str | bool]:
        out: dict[str, float | int | str | bool] = {
            "algorithm": self.algorithm, "tilt": self.tilt, "dt_s": self.dt, "samples": self.samples,
            "steps": self.steps, "skipped_steps": self.skipped,
            "rms_perceived_error_mps2": math.sqrt(self.sq_err / self.steps) if self.steps else 0.0,
        }
        out.update(algorithms.state_figures(self._s))
        return out


def run_node(node: Node, runner: CueingRunner, stale_s: float = 0.5) -> int:
    """Loop until ``node.stop_event``: wait for a new vehicle state, step, publish."""
    wake = threading.Event()
    inbox = node.latest(node.keys.vehicle_state, VehicleState, wake=wake)
    pub = node.publisher(node.keys.platform_setpoint, PlatformSetpoint)
    node.status_extra = runner.figures
    node.ready()
    last_count = 0
    while not node.stop_event.is_set():
        vs = inbox.wait_newer(wake, last_count, stale_s)
        if vs is None:
            continue
        last_count = inbox.count
        sp = runner.feed(vs.t, vs.head_specific_force[0])
        if sp is not None:
            pub.put(sp)
    return 0
