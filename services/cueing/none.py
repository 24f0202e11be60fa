"""No motion: the platform stays at neutral (the W-Off cabin), the baseline every cueing figure stands beside.

The simulator driver then feels no longitudinal specific force at all, so the perceived error is the vehicle's
perceived specific force itself (services.cueing.evaluate: ``no_motion_rms_perceived_error_mps2``). It has the
algorithm API of DESIGN.md (frozen params with ``dt``, ``tilt``, ``limits``; ``initial_state``, ``step``, ``run``)
so that ``--algorithm none`` works wherever an algorithm is accepted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from services.cueing.base import Cue, MotionLimits
from services.cueing.lti import FloatArray


@dataclass(frozen=True, slots=True)
class NoneParams:
    dt: float = 0.01  # [s]
    tilt: bool = False  # accepted for the API; nothing tilts
    limits: MotionLimits = field(default_factory=MotionLimits)


class NoneState(NamedTuple):
    nonfinite: int = 0  # non-finite input samples seen (ignored, as every input is)


def initial_state(p: NoneParams) -> NoneState:
    del p
    return NoneState()


def step(s: NoneState, ax: float, p: NoneParams) -> tuple[NoneState, Cue]:
    del p
    return (s if math.isfinite(ax) else s._replace(nonfinite=s.nonfinite + 1)), Cue(0.0, 0.0, 0.0)


def run(ax: FloatArray, p: NoneParams, s: NoneState | None = None) -> tuple[FloatArray, NoneState]:
    del p
    s = s if s is not None else NoneState()
    u = np.asarray(ax, dtype=np.float64).reshape(-1)
    return np.zeros((u.size, 5)), s._replace(nonfinite=s.nonfinite + int(np.count_nonzero(~np.isfinite(u))))
