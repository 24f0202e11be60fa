"""The seat node: vehicle state (and the rail's setpoint) in, seat setpoint out, one seat step per new sample.

Event-driven like the cueing node (DESIGN.md, Timing): the newest ``vehicle/state`` wins (RingChannel(1)); each
new sample steps the seat cueing as many times as simulated time advanced (at most MAX_CATCH_UP), then publishes
``seat/setpoint``. The input is the specific force at the driver's head, x component (``head_specific_force[0]``,
as for the rail); the newest ``cueing/platform_setpoint`` gives the rail's acceleration for the combined cue of
Fig. 16 (0 when none arrived, it is older than ``stale_s``, or the condition has the rail off).

Status (``minisim status``): part, condition, the washout gain, running maxima of |angle| and |rate|, the running
RMS of the combined cue's error against the car (rms_bust_accel_error_mps2), held non-finite inputs, envelope
interventions.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

from services.common.bus import Node
from services.common.messages import PlatformSetpoint, SeatSetpoint, VehicleState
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
    skipped: int = 0
    sq_err: float = 0.0
    max_angle: float = 0.0
    max_rate: float = 0.0
    last: SeatCue | None = None
    _t_last: float | None = None
    _s: SeatState = field(init=False)

    def __post_init__(self) -> None:
        self._s = seat.initial_state(self.params)

    @property
    def dt(self) -> float:
        return self.params.dt

    def feed(self, t: float, ax: float, a_platform: float = 0.0) -> SeatSetpoint | None:
        """Step as often as ``t`` advanced by whole ``dt`` since the last step; None if not yet one ``dt``."""
        n = 1
        if self._t_last is not None:
            if not math.isfinite(t):
                t = self._t_last + self.dt
            n = round((t - self._t_last) / self.dt)
            if n < 1:
                return None
            if n > MAX_CATCH_UP:
                self.skipped += n - MAX_CATCH_UP
                n = MAX_CATCH_UP
                self._t_last = t - n * self.dt
            self._t_last += n * self.dt
        else:
            t = t if math.isfinite(t) else 0.0
            self._t_last = t
        cue = self.last
        for _ in range(n):
            self._s, cue = seat.step(self._s, ax, self.params, a_platform)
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
            "samples": self.samples, "steps": self.steps, "skipped_steps": self.skipped,
            "angle_deg": math.degrees(last.angle) if last else 0.0,
            "bust_cue_mps2": last.bust_cue if last else 0.0,
            "max_abs_angle_deg": math.degrees(self.max_angle), "max_abs_rate_dps": math.degrees(self.max_rate),
            "rms_bust_accel_error_mps2": math.sqrt(self.sq_err / self.steps) if self.steps else 0.0,
            "nonfinite": w.nonfinite, "nonfinite_platform": self._s.nonfinite_platform,
            "envelope_limited": w.env.limited,
        }


def run_node(node: Node, runner: SeatRunner, stale_s: float = 0.5) -> int:
    """Loop until ``node.stop_event``: wait for a new vehicle state, step, publish."""
    wake = threading.Event()
    inbox = node.latest(node.keys.vehicle_state, VehicleState, wake=wake)
    rail = node.latest(node.keys.platform_setpoint, PlatformSetpoint)
    pub = node.publisher(node.keys.seat_setpoint, SeatSetpoint)
    node.status_extra = runner.figures
    node.ready()
    last_count = 0
    while not node.stop_event.is_set():
        vs = inbox.wait_newer(wake, last_count, stale_s)
        if vs is None:
            continue
        last_count = inbox.count
        sp_rail = rail.get()
        a_p = sp_rail.acceleration if sp_rail is not None and rail.age_s() <= stale_s else 0.0
        sp = runner.feed(vs.t, vs.head_specific_force[0], a_p)
        if sp is not None:
            pub.put(sp)
    return 0
