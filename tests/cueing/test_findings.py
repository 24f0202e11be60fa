"""The paper's qualitative findings on a square acceleration pulse (§III, Figs. 10–15; §IV.A, Figs. 18–22),
reproduced with the four algorithms at their defaults, judged through the same vestibular model.

* without tilt, classical and adaptive perform close (Figs. 14, 18, 21);
* optimal cues the onset better (lower perceived error during the first second) but needs more travel
  (Figs. 19–22: "the washout is very slow … requires a larger workspace");
* tilt coordination improves every filter's sustained cue (Figs. 10, 12).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.cueing import algorithms, evaluate
from services.cueing.base import MotionLimits
from services.cueing.maneuvers import square_pulse

DT = 0.01
PAPER_RAIL = MotionLimits(position_m=0.6)
"""The paper's platform: ±0.6 m on its 1.20 m rail (§II.B), 0.66 g — its findings are about that workspace (the
cabin's own soft limits, ±0.55 m, are what the live system uses)."""


def run(name: str, tilt: bool) -> tuple[dict[str, object], evaluate.Evaluation, np.ndarray]:
    _, ax = square_pulse(DT, duration=25.0, amplitude=2.0, start=1.0, length=4.0)
    alg = algorithms.get(name)
    p = algorithms.make_params(alg, limits=PAPER_RAIL, dt=DT, tilt=tilt)
    cues, _ = alg.run(ax, p)
    ev = evaluate.evaluate(ax, cues, DT)
    return evaluate.summary(name, tilt, DT, ax, cues, ev, p.limits), ev, cues


def onset_error(ev: evaluate.Evaluation) -> float:
    i0, i1 = int(1.0 / DT), int(2.0 / DT)
    return float(np.sqrt(np.mean((ev.perceived_vehicle[i0:i1] - ev.perceived_sim[i0:i1]) ** 2)))


def test_without_tilt_classical_and_adaptive_perform_close() -> None:
    c, _, cc = run("classical", False)
    a, _, ca = run("adaptive", False)
    rc, ra = float(c["rms_perceived_error_mps2"]), float(a["rms_perceived_error_mps2"])  # type: ignore[arg-type]
    assert abs(rc - ra) <= 0.15 * rc, (rc, ra)
    assert abs(float(c["max_abs_position_m"]) - float(a["max_abs_position_m"])) < 0.15  # type: ignore[arg-type]
    assert np.corrcoef(cc[:, 2], ca[:, 2])[0, 1] > 0.9      # the commanded accelerations look alike


@pytest.mark.parametrize("tilt", [False, True])
def test_optimal_cues_onset_better_but_uses_more_travel(tilt: bool) -> None:
    c, ev_c, _ = run("classical", tilt)
    o, ev_o, _ = run("optimal", tilt)
    assert onset_error(ev_o) < onset_error(ev_c)
    assert float(o["max_abs_position_m"]) > 1.2 * float(c["max_abs_position_m"])  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["classical", "optimal", "mpc"])
def test_tilt_coordination_improves_the_sustained_cue(name: str) -> None:
    no, _, _ = run(name, False)
    yes, _, cues = run(name, True)
    assert float(yes["rms_perceived_error_mps2"]) < float(no["rms_perceived_error_mps2"])  # type: ignore[arg-type]
    assert np.max(np.abs(cues[:, 3])) > np.radians(1.0)     # it did tilt
