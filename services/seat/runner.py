"""The seat node's numeric part (no Zenoh): vehicle samples in, ``seat/setpoint`` out; the node (node.py) and
``minisim cosim`` step it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.common.loop import SampleClock
from services.common.messages import SeatSetpoint
from services.seat import cueing as seat
from services.seat.cueing import SeatCue, SeatCueingParams, SeatState

MAX_CATCH_UP = 50  # steps per sample at most (a longer stall is not replayed: the clock jumps)


@dataclass
class SeatRunner:
    """The node's numeric part, without Zenoh: feed it vehicle samples (t, ax, a_platform), get setpoints."""

    params: SeatCueingParams
    condition: str = "full"
    steps: int = 0
    samples: int = 0
    sq_err: float = 0.0
    max_angle: float = 0.0
    max_rate: float = 0.0
    last: SeatCue | None = None
    _clock: SampleClock = field(init=False)
    _s: SeatState = field(init=False)

    def __post_init__(self) -> None:
        self._clock = SampleClock(self.dt, MAX_CATCH_UP)
        self._s = seat.initial_state(self.params)

    @property
    def dt(self) -> float:
        return self.params.dt

    def feed(self, t: float, ax: float, a_platform: float = 0.0, tilt: float = 0.0,
             tilt_rate: float = 0.0) -> SeatSetpoint | None:
        """Step as often as ``t`` advanced by whole ``dt`` since the last step; None if not yet one ``dt``.
        ``tilt``, ``tilt_rate``: the cueing's tilt coordination (PlatformSetpoint.tilt), rendered by the seat."""
        n, t = self._clock.due(t)
        if n == 0:
            return None  # faster input than the algorithm's rate (e.g. 1 kHz vehicle, 100 Hz MPC)
        cue = self.last
        for _ in range(n):
            self._s, cue = seat.step(self._s, ax, self.params, a_platform, tilt, tilt_rate)
            self.sq_err += (cue.bust_cue - cue.bust_ref) ** 2
            self.max_angle = max(self.max_angle, abs(cue.angle))
            self.max_rate = max(self.max_rate, abs(cue.rate))
            self.steps += 1
        self.samples += 1
        assert cue is not None
        self.last = cue
        return SeatSetpoint(t=t, angle=cue.angle, rate=cue.rate, acceleration=cue.acceleration,
                            part=self.params.part)

    def figures(self) -> dict[str, float | int | str | bool]:
        w = self._s.washout
        last = self.last
        return {
            "part": self.params.part, "condition": self.condition, "seat_on": self.params.active,
            "rail_on": self.params.rail_on, "dt_s": self.dt, "washout_K": seat.washout_params(self.params).K,
            "samples": self.samples, "steps": self.steps, "skipped_steps": self._clock.skipped,
            "angle_deg": math.degrees(last.angle) if last else 0.0,
            "bust_cue_mps2": last.bust_cue if last else 0.0,
            "max_abs_angle_deg": math.degrees(self.max_angle), "max_abs_rate_dps": math.degrees(self.max_rate),
            "rms_bust_accel_error_mps2": math.sqrt(self.sq_err / self.steps) if self.steps else 0.0,
            "nonfinite": w.nonfinite, "nonfinite_platform": self._s.nonfinite_platform,
            "envelope_limited": w.env.limited,
        }
