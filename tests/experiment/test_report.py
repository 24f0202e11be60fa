"""``minisim experiment report``: the statistics against scipy on the exported CSV, Holm against a worked example."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from services.experiment.stats import holm, within
from services.experiment.study import Study
from services.launcher.__main__ import main

SIX = ["W-Off", "L-Off", "S-Off", "W-On", "L-On", "S-On"]


def test_holm_matches_the_worked_example() -> None:
    # Holm (1979): sorted p 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 → 0.02, 0.03, 0.06, 0.04 → monotone 0.06
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == [1.0, 1.0]                    # capped at 1


def test_kendalls_w_is_one_when_every_participant_orders_the_conditions_alike() -> None:
    values = {f"P{i}": {c: float(j) for j, c in enumerate(SIX)} for i in range(8)}
    t = within(values, SIX, "rank")
    assert t.kendall_w == pytest.approx(1.0) and t.friedman_p < 1e-4


def _filled_study(folder: Path, seed: int = 5) -> None:
    """12 participants; HT = personal base + 0.6 s lower in S-On + noise; ranks with S-On first; one incomplete
    participant (P13) whose last run failed."""
    rng = np.random.default_rng(seed)
    with Study.create(folder, "platoon", SIX, 13, 0) as st:
        for i, (code, order) in enumerate(st.participants()):
            base = rng.uniform(1.5, 3.0)
            st.set_group(code, "prudent" if i % 2 else "normal")
            for pos, cond in enumerate(order, start=1):
                st.start_run(code, cond)
                ht = base - (0.6 if cond == "S-On" else 0.0) + rng.normal(0, 0.1)
                ok = not (code == "P13" and pos == 6)
                st.finish_run(code, cond, f"runs/{code}-{cond}", {"mean_headway_time_s": ht,
                                                                  "var_deceleration": rng.uniform(0.5, 1.5),
                                                                  "min_ttc_s": None}, ok=ok)
            others = [c for c in SIX if c != "S-On"]
            rng.shuffle(others)
            for r, cond in enumerate(["S-On", *others], start=1):
                st.answer(code, "ranking", cond, str(r))


def test_the_report_equals_scipy_on_its_own_csv(tmp_path: Path) -> None:
    folder = tmp_path / "st"
    _filled_study(folder)
    assert main(["experiment", "report", str(folder)]) == 0
    doc = json.loads((folder / "experiment.json").read_text())
    with (folder / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 13 * 6
    done = {(r["participant"], r["condition"]): float(r["mean_headway_time_s"]) for r in rows if r["status"] == "done"}
    complete = sorted({p for p, _ in done if all((p, c) in done for c in SIX)})
    assert complete == [f"P{i:02d}" for i in range(1, 13)]              # P13 lacks a run: left out
    x = np.array([[done[(p, c)] for c in SIX] for p in complete])
    ht = doc["tests"]["mean_headway_time_s"]
    ref = sps.friedmanchisquare(*x.T)
    assert ht["participants"] == 12
    assert ht["friedman"]["chi2"] == pytest.approx(ref.statistic, abs=1e-5)
    assert ht["friedman"]["p"] == pytest.approx(ref.pvalue, rel=1e-4, abs=1e-6)
    assert ht["kendall_w"] == pytest.approx(ref.statistic / (12 * 5), abs=1e-5)
    assert ht["per_condition"]["S-On"]["mean"] == pytest.approx(x[:, 5].mean(), abs=1e-5)
    pairs = {(p["a"], p["b"]): p for p in ht["wilcoxon_holm"]}
    assert len(pairs) == 15
    raw = {(a, b): sps.wilcoxon(x[:, i], x[:, j]).pvalue
           for (i, a), (j, b) in itertools.combinations(enumerate(SIX), 2)}
    for key, p in pairs.items():
        assert p["p"] == pytest.approx(raw[key], rel=1e-4, abs=1e-6)
    # the effect put in is found: S-On differs from every other condition after Holm, the others do not differ
    for (a, b), p in pairs.items():
        assert (p["p_holm"] < 0.05) == ("S-On" in (a, b)), (a, b, p)
    rank = doc["tests"]["rank"]
    assert rank["participants"] == 13 and rank["per_condition"]["S-On"]["mean"] == 1.0
    assert set(doc["by_mdbq_group"]) == {"normal", "prudent"}
    assert doc["by_mdbq_group"]["prudent"]["mean_headway_time_s"]["participants"] == 6
    page = (folder / "experiment.html").read_text()
    assert page.count("data:image/png;base64,") >= 3 and "Friedman χ²(5)" in page


def test_a_variable_nobody_has_is_reported_empty(tmp_path: Path) -> None:
    t = within({"P1": {c: None for c in SIX}}, SIX, "min_ttc_s")
    assert t.participants == 0 and math.isnan(t.friedman_p)
    assert main(["experiment", "report", str(tmp_path / "nothing")]) == 2
