"""The paper's qualitative findings (§III, Figs. 10–15; §IV.A, Figs. 18–22), reproduced with the algorithms at
their defaults, judged through the same vestibular model: first on a square acceleration pulse, then (below) on the
platoon trace and a real drive cycle, in the paper's words and with its figure numbers (issue 14).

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


# --- §IV.A on real traces: the platoon trace and WLTC class 3b (issue 14) --------------------------------------
#
# The paper's Figs. 18–22 compare the three filters without tilt on its platoon drive. Here the same comparisons on
# the project's platoon trace and on a real drive cycle, with every default and the paper's ±0.6 m rail. Figures at
# the time of writing (platoon / WLTC): RMS perceived error classical 0.948 / 0.405, adaptive 0.942 / 0.404, optimal
# 0.921 / 0.404 m/s²; false cues 6.9 / 4.2, 3.4 / 2.8, 5.4 / 0.7 s; onset figure 1.51 / 0.77, 1.47 / 0.76,
# 1.46 / 0.73 m/s²; washout median 3.8 / 4.2, 1.4 / 0.8, 1.5 / 0.7 s; max |x| 0.33 / 0.14, 0.26 / 0.13, 0.32 / 0.20 m.
#
# Not reproduced, with parameters that respect the platform:
# * Fig. 18, "classical a little better in acceleration phases": adaptive is better there by 0.1 % on both traces
#   (perceived error while the vehicle accelerates: classical 0.961 / 0.605, adaptive 0.960 / 0.604 m/s²);
# * Fig. 21, "classical washes out a little faster than adaptive": adaptive washes out faster (median 1.4 vs 3.8 s,
#   0.8 vs 4.2 s): its gain drops during a manoeuvre, so less travel is left to return;
# * Fig. 19, "optimal better at abrupt braking" holds while the vehicle brakes harder than 1 m/s² (optimal 2.45 /
#   0.975, classical 2.54 / 0.980, adaptive 2.56 / 0.979 m/s²), not over the first second after a braking onset on
#   the platoon trace (optimal 1.275, classical 1.260, adaptive 1.256 m/s²; WLTC has two such onsets only);
# * Fig. 22, "optimal washes out more slowly": slower than adaptive on the platoon trace only, faster than classical on
#   both (its position weights bring it back within 1 cm in 1.5 / 0.7 s).


def _trace(name: str) -> np.ndarray:
    from services.cueing.drive_cycles import wltc_class3b
    from services.cueing.maneuvers import platoon

    return wltc_class3b(DT)[1] if name == "wltc" else platoon(DT)[1]


_REAL: dict[str, dict[str, tuple[dict[str, object], evaluate.Evaluation, np.ndarray]]] = {}


def real(trace: str) -> dict[str, tuple[dict[str, object], evaluate.Evaluation, np.ndarray]]:
    """Summary, evaluation and cues of the three filters without tilt on ``trace`` (computed once)."""
    if trace not in _REAL:
        ax = _trace(trace)
        out = {}
        for name in ("classical", "adaptive", "optimal"):
            alg = algorithms.get(name)
            p = algorithms.make_params(alg, limits=PAPER_RAIL, dt=DT, tilt=False)
            cues, _ = alg.run(ax, p)
            ev = evaluate.evaluate(ax, cues, DT)
            out[name] = (evaluate.summary(name, False, DT, ax, cues, ev, p.limits), ev, cues)
        _REAL[trace] = out
    return _REAL[trace]


def _f(s: dict[str, object], key: str) -> float:
    return float(s[key])  # type: ignore[arg-type]


TRACES = ["platoon", "wltc"]


@pytest.mark.parametrize("trace", TRACES)
def test_fig18_classical_and_adaptive_are_close_and_adaptive_has_fewer_false_cues(trace: str) -> None:
    r = real(trace)
    c, a = r["classical"][0], r["adaptive"][0]
    assert abs(_f(c, "rms_perceived_error_mps2") - _f(a, "rms_perceived_error_mps2")) <= 0.02 * _f(
        c, "rms_perceived_error_mps2")
    assert _f(a, "false_cue_s") < _f(c, "false_cue_s")
    # in acceleration phases the two are within 1 % (the paper: classical a little better; here adaptive, by 0.1 %)
    ax = r["classical"][1].f_vehicle
    acc = ax > 0.3
    e = {n: float(np.sqrt(np.mean((r[n][1].perceived_vehicle - r[n][1].perceived_sim)[acc] ** 2)))
         for n in ("classical", "adaptive")}
    assert abs(e["classical"] - e["adaptive"]) <= 0.01 * e["classical"]


@pytest.mark.parametrize("trace", TRACES)
def test_fig21_classical_and_adaptive_use_a_similar_workspace(trace: str) -> None:
    r = real(trace)
    xc, xa = _f(r["classical"][0], "max_abs_position_m"), _f(r["adaptive"][0], "max_abs_position_m")
    assert 0.7 < xc / xa < 1.4


@pytest.mark.parametrize("trace", TRACES)
def test_fig19_optimal_cues_the_onsets_best(trace: str) -> None:
    r = real(trace)
    onset = {n: _f(r[n][0], "onset_rms_perceived_error_mps2") for n in r}
    assert onset["optimal"] < min(onset["classical"], onset["adaptive"])


@pytest.mark.parametrize("trace", TRACES)
def test_fig19_optimal_cues_hard_braking_best(trace: str) -> None:
    """While the vehicle brakes harder than 1 m/s² (4.5 s of the platoon trace, 90 s of WLTC)."""
    r = real(trace)
    hard = r["optimal"][1].f_vehicle < -1.0
    assert np.count_nonzero(hard) * DT > 4.0
    e = {n: float(np.sqrt(np.mean((r[n][1].perceived_vehicle - r[n][1].perceived_sim)[hard] ** 2))) for n in r}
    assert e["optimal"] < min(e["classical"], e["adaptive"])


@pytest.mark.parametrize("trace", TRACES)
def test_fig20_optimal_otolith_response_is_closest_to_the_vehicles(trace: str) -> None:
    r = real(trace)
    for key, better in (("rms_perceived_error_mps2", min), ("perceived_correlation", max)):
        vals = {n: _f(r[n][0], key) for n in r}
        assert vals["optimal"] == better(vals.values()), (key, vals)
        assert vals["optimal"] != vals["classical"] and vals["optimal"] != vals["adaptive"]


@pytest.mark.parametrize("trace", TRACES)
def test_fig22_optimal_uses_more_workspace(trace: str) -> None:
    r = real(trace)
    mean_x = {n: float(np.mean(np.abs(r[n][2][:, 0]))) for n in r}
    assert mean_x["optimal"] > max(mean_x["classical"], mean_x["adaptive"])
