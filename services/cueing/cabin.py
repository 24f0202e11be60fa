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
from services.cueing import artifacts as art
from services.cueing.base import ARTIFACTS, condition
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
                  pitch_rate_vehicle: FloatArray | None = None, params: Any = None,
                  artifacts: tuple[str, ...] = (), pedals: tuple[FloatArray, FloatArray] | None = None
                  ) -> ConditionRun:
    """``name``'s defaults (or ``params``) in condition ``cond`` on ``ax`` [m/s²] at ``dt``; the seat ``part`` renders
    the tilt (``seat`` or ``back``).

    ``artifacts``: the stages of services/cueing/artifacts.py to run (names of base.ARTIFACTS; none by default, not
    the condition's: the algorithm alone), ``pedals`` the (throttle, brake) travels the pedal onset reads (released
    if None). With them the summary has the rebound (:func:`evaluate.rebound`) and the first time the cabin's
    specific force passes :data:`ONSET_LEVEL_MPS2`.
    """
    c = condition(cond)
    alg = algorithms.get(name)
    sp = seat_model(cond, part, dt, c.seat)
    p = params if params is not None else algorithms.make_params(alg, limits=c.limits, dt=dt, tilt=c.seat, seat=sp)
    for a in artifacts:
        if a not in ARTIFACTS:
            raise ValueError(f"unknown artifact {a!r} (known: {', '.join(ARTIFACTS)})")
    u = ax
    extra: dict[str, Any] = {}
    if "pedal_onset" in artifacts:
        thr, brk = pedals if pedals is not None else (np.zeros_like(ax), np.zeros_like(ax))
        u, po = art.pedal_onset_run(ax, thr, brk, art.PedalOnsetParams(dt=dt))
        extra["pedal_onset_edges"] = po.edges
    cues, state = alg.run(u, p)
    if "anti_backlash" in artifacts:
        cues, ab = art.anti_backlash_run(cues, u, art.AntiBacklashParams(dt=dt, limits=c.limits))
        extra.update(anti_backlash_clipped=ab.clipped, anti_backlash_overridden=ab.overridden,
                     anti_backlash_envelope_limited=ab.env.limited)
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
    if artifacts or pedals is not None:
        summary["artifacts"] = list(artifacts)
        summary["rebound_mps2"], summary["rebound_above_threshold_s"] = evaluate.rebound(ev.f_vehicle, ev.f_sim, dt)
        summary["first_cue_s"] = evaluate.first_cue_s(ev.f_sim, dt, ONSET_LEVEL_MPS2)
        summary.update(extra)
    return ConditionRun(cues, seat, ev, summary)


ONSET_LEVEL_MPS2 = 0.1
"""[m/s²] the level at which an onset cue is said to have started (issue 17's figure: earlier with pedal onset);
chosen below the 0.17 m/s² threshold so the start is seen before the cue is felt."""


def brake_gain_mps2() -> float:
    """[m/s² per unit pedal travel] the deceleration config/vehicle.toml's brakes give at the wheels:
    max_torque / (tyre radius × mass) — what :func:`artifact_effect`'s pedal manoeuvre drives with."""
    from services.vehicle.params import load_vehicle_params

    vp = load_vehicle_params()
    return float(vp.brakes.max_torque / (vp.tire.radius * vp.body.mass))


ARTIFACT_RUNS: tuple[tuple[str, ...], ...] = (
    (), ("pedal_onset",), ("anti_backlash",), ("anti_backlash", "pedal_onset"))
"""The classical algorithm without its artifacts, with each and with both (issue 17's figure)."""


def artifact_effect(cond: str, dt: float = 0.01, *, name: str = "classical", part: str = "seat",
                    brake: float = 0.2) -> list[dict[str, Any]]:
    """The paper's artifacts' effect in ``cond``: ``name`` on maneuvers.pedal_braking (the brake pedal to ``brake``
    travel, the vehicle's deceleration behind it) without the artifacts, with each and with both; one summary per
    run (the onset figure beside no motion's, the rebound, the first cue time, max |x|)."""
    from services.cueing.maneuvers import pedal_braking

    _, ax, thr, brk = pedal_braking(dt, brake_gain_mps2(), brake=brake)
    return [run_condition(name, cond, ax, dt, part=part, artifacts=arts, pedals=(thr, brk)).summary
            for arts in ARTIFACT_RUNS]
