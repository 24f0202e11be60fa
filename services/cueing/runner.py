"""The cueing node's numeric part (no Zenoh): vehicle samples in, ``cueing/platform_setpoint`` out; the node
(node.py) and ``minisim cosim`` step it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from services.common.loop import SampleClock
from services.common.messages import PlatformSetpoint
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
    seat: Any = None  # the seat that renders the tilt (SeatCueingParams), for the algorithms that model it (mpc)
    steps: int = 0
    samples: int = 0
    sq_err: float = 0.0
    _clock: SampleClock = field(init=False)
    _alg: Any = None
    _p: Any = None
    _s: Any = None
    _ves: Vestibular | None = None
    _zv: tuple[float, ...] = field(default_factory=tuple)
    _zs: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        self._clock = SampleClock(self.dt, MAX_CATCH_UP)
        self._alg = algorithms.get(self.algorithm)
        self._p = algorithms.make_params(self._alg, limits=self.limits, dt=self.dt, tilt=self.tilt,
                                         params_file=self.params_file, seat=self.seat)
        self._s = self._alg.initial_state(self._p)
        self._ves = Vestibular.at(self.dt)
        self._zv = self._ves.otolith_state()
        self._zs = self._ves.otolith_state()

    @property
    def params(self) -> Any:
        """The algorithm's parameters as built (limits, filters, weights, the seat it models)."""
        return self._p

    def feed(self, t: float, ax: float) -> PlatformSetpoint | None:
        """Step as often as ``t`` advanced by whole ``dt`` since the last step; None if not yet one ``dt``."""
        n, t = self._clock.due(t)
        if n == 0:
            return None  # faster input than the algorithm's rate (e.g. 1 kHz vehicle, 100 Hz MPC)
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
            "steps": self.steps, "skipped_steps": self._clock.skipped,
            "rms_perceived_error_mps2": math.sqrt(self.sq_err / self.steps) if self.steps else 0.0,
        }
        out.update(algorithms.state_figures(self._s))
        return out
