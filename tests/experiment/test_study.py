"""The experiment's design (Williams 1949) and the study on disk: properties, persistence, a killed writer."""

from __future__ import annotations

import itertools
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.experiment.design import block_size, carryover_counts, orders, position_counts, williams
from services.experiment.study import Study, StudyError
from services.launcher.__main__ import main
from tests.conftest import ROOT, child_env

SIX = ["W-Off", "L-Off", "S-Off", "W-On", "L-On", "S-On"]


@pytest.mark.parametrize("n", [4, 5, 6])
def test_the_williams_square_balances_positions_and_carryover(n: int) -> None:
    rows = williams(n)
    conds = [str(c) for c in range(n)]
    named = [[str(c) for c in row] for row in rows]
    assert all(sorted(row) == conds for row in named)                      # each row: every condition once
    reps = 1 if n % 2 == 0 else 2                                          # odd n: the square and its mirror
    assert len(rows) == reps * n == block_size(n)
    assert position_counts(named) == {(i, c): reps for i in range(n) for c in conds}
    assert carryover_counts(named) == {(a, b): reps for a, b in itertools.permutations(conds, 2)}


def test_the_even_square_is_williams_first_row() -> None:
    assert williams(6)[0] == [0, 1, 5, 2, 4, 3]       # 1, 2, n, 3, n−1, 4 (Williams 1949), 0-based


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 8), blocks=st.integers(1, 3), seed=st.integers(0, 2**32 - 1))
def test_every_complete_block_of_participants_is_balanced(n: int, blocks: int, seed: int) -> None:
    conds = [f"C{i}" for i in range(n)]
    rows = orders(conds, blocks * block_size(n), seed)
    reps = blocks * block_size(n) // n
    assert position_counts(rows) == {(i, c): reps for i in range(n) for c in conds}
    pairs = carryover_counts(rows)
    assert set(pairs) == set(itertools.permutations(conds, 2)) and len(set(pairs.values())) == 1
    assert orders(conds, blocks * block_size(n), seed) == rows                # the seed makes it reproducible


def test_bad_designs_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        williams(1)
    with pytest.raises(ValueError, match="distinct"):
        orders(["A", "A"], 2, 0)


def test_a_study_is_created_stored_and_reopened(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "s"
    assert main(["experiment", "new", str(folder), "--participants", "12", "--seed", "7"]) == 0
    printed = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    with Study.open(folder) as study:
        plan = study.participants()
        assert [[code, *order] for code, order in plan] == printed           # what was printed is what is stored
        assert study.info.conditions == tuple(SIX) and study.info.seed == 7
        assert position_counts([o for _, o in plan]) == {(i, c): 2 for i in range(6) for c in SIX}
        assert [(pos, c, s) for pos, c, s in study.runs("P03")] == [(i + 1, c, "pending")
                                                                   for i, c in enumerate(plan[2][1])]
    assert main(["experiment", "new", str(folder)]) == 2                    # never overwritten
    assert main(["experiment", "new", str(tmp_path / "t"), "--conditions", "W-Off,warp"]) == 2


def test_an_interrupted_participant_resumes_where_they_stopped(tmp_path: Path) -> None:
    with Study.create(tmp_path / "s", "platoon", SIX, 2, 0) as study:
        order = study.participants()[0][1]
        study.answer("P01", "mdbq", "1", "3")
        study.start_run("P01", order[0])
        study.finish_run("P01", order[0], "runs/a", {"mean_headway_time_s": 1.5, "min_ttc_s": None}, ok=True)
        study.start_run("P01", order[1])                                     # … and the session ends here
    with Study.open(tmp_path / "s") as study:
        assert study.answers("P01", "mdbq") == {"1": "3"}
        assert study.next_run("P01") == (2, order[1])                        # the interrupted run is driven again
        assert study.runs("P01")[0][2] == "done"
        with pytest.raises(StudyError, match="no participant"):
            study.answer("P99", "mdbq", "1", "3")


def test_the_database_survives_a_writer_killed_inside_a_transaction(tmp_path: Path) -> None:
    with Study.create(tmp_path / "s", "platoon", SIX, 1, 0) as study:
        study.answer("P01", "mdbq", "1", "4")
    child = textwrap.dedent(f"""
        import os, signal
        from pathlib import Path
        from services.experiment.study import Study
        study = Study.open(Path({str(tmp_path / "s")!r}))
        study.answer("P01", "mdbq", "2", "1")                  # committed
        study.db.execute("BEGIN")
        study.db.execute("UPDATE answers SET value = 'torn' WHERE item = '1'")
        study.db.execute("DELETE FROM runs")
        os.kill(os.getpid(), signal.SIGKILL)                   # killed before the commit
    """)
    r = subprocess.run([sys.executable, "-c", child], env=child_env(), cwd=ROOT, timeout=60)
    assert r.returncode == -signal.SIGKILL
    db = sqlite3.connect(tmp_path / "s" / "study.db")
    assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    db.close()
    with Study.open(tmp_path / "s") as study:
        assert study.answers("P01", "mdbq") == {"1": "4", "2": "1"}          # the commit kept, the torn one gone
        assert len(study.runs("P01")) == 6
