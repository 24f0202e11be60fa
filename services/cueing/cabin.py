"""One algorithm in one experimental condition, as this cabin renders it: the rail takes the cue's translation and,
where the condition moves the seat, the seat renders the cue's tilt with the bust restitution (issue 14). The
figures are the whole cabin's (evaluate.evaluate_cabin), beside the cabin that does not move.

Used by the tests of the defaults, by ``make bench`` and by the CLI's ``--part`` figures (:func:`render_seat`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.cueing import algorithms, evaluate
from services.cueing.base import condition
from services.cueing.lti import FloatArray
from services.seat import cueing as seat_cueing


@dataclass(frozen=True)
class ConditionRun:
    cues: FloatArray  # (N, 5) CUE_COLUMNS of the algorithm
    seat: FloatArray | None  # (N, 7) seat_cueing.SEAT_COLUMNS, None where the seat does not move
    evaluation: evaluate.Evaluation
    summary: dict[str, Any]  # evaluate.summary of the whole cabin, + the seat's largest rate and the state's counters

    @property
    def ratio(self) -> float:
        """RMS perceived error / that of no motion."""
        e0 = float(self.summary["no_motion_rms_perceived_error_mps2"])
        return float(self.summary["rms_perceived_error_mps2"]) / e0 if e0 > 0 else 0.0

    @property
    def onset_ratio(self) -> float:
        """Onset figure / that of no motion."""
        e0 = float(self.summary["no_motion_onset_rms_perceived_error_mps2"])
        return float(self.summary["onset_rms_perceived_error_mps2"]) / e0 if e0 > 0 else 0.0


def seat_model(cond: str | None, part: str, dt: float, tilt: bool) -> seat_cueing.SeatCueingParams | None:
    """The seat that renders the tilt in ``cond`` (None: full), for the algorithms that model it (mpc); None
    without tilt."""
    return seat_cueing.params_for(part, cond, dt) if tilt else None


def render_seat(ax: FloatArray, cues: FloatArray, cond: str | None, part: str, dt: float, *,
                pitch_rate_vehicle: FloatArray | None = None
                ) -> tuple[seat_cueing.SeatCueingParams, FloatArray, evaluate.Evaluation]:
    """The seat ``part`` in ``cond`` (None: full) rendering ``cues``' tilt with its bust restitution, the rail's
    acceleration where it moves; returns the seat's parameters, its (N, 7) and the whole cabin's evaluation."""
    sp = seat_cueing.params_for(part, cond, dt)
    seat, _ = seat_cueing.run(ax, sp, a_platform=cues[:, 2] if sp.rail_on else None, tilt=cues[:, 3:5])
    ev = evaluate.evaluate_cabin(ax, cues, seat[:, :3], dt, head_radius=sp.bust.head_radius,
                                 pitch_rate_vehicle=pitch_rate_vehicle)
    return sp, seat, ev


def run_condition(name: str, cond: str, ax: FloatArray, dt: float, *, part: str = "seat",
                  pitch_rate_vehicle: FloatArray | None = None, params: Any = None) -> ConditionRun:
    """``name``'s defaults (or ``params``) in condition ``cond`` on ``ax`` [m/s²] at ``dt``; the seat ``part`` renders
    the tilt (``seat`` or ``back``)."""
    c = condition(cond)
    alg = algorithms.get(name)
    sp = seat_model(cond, part, dt, c.seat)
    p = params if params is not None else algorithms.make_params(alg, limits=c.limits, dt=dt, tilt=c.seat, seat=sp)
    cues, state = alg.run(ax, p)
    seat: FloatArray | None = None
    if c.seat:
        _, seat, ev = render_seat(ax, cues, cond, part, dt, pitch_rate_vehicle=pitch_rate_vehicle)
    else:
        ev = evaluate.evaluate(ax, cues, dt, pitch_rate_vehicle=pitch_rate_vehicle)
    summary = evaluate.summary(name, c.seat, dt, ax, cues, ev, c.limits)
    summary["condition"] = cond
    summary["max_abs_seat_rate_dps"] = float(np.degrees(np.max(np.abs(seat[:, 1])))) if seat is not None else 0.0
    summary["max_abs_seat_angle_deg"] = float(np.degrees(np.max(np.abs(seat[:, 0])))) if seat is not None else 0.0
    summary.update(algorithms.state_figures(state))
    return ConditionRun(cues, seat, ev, summary)
