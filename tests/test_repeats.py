"""Timed repeats and the warm-up: medians and spread kept, first-call costs not counted, failures tried once,
old stores read without loss."""

from __future__ import annotations

import json
import sqlite3
import time

import numpy as np
import pandas as pd
import pytest
from heatbench_toyplugin import ToyFD, toy_decay

from comparison import Solution, run_study
from comparison.records import TIMING_SCHEMA, StudyInputError
from comparison.store import Store


def _sleepy(pauses: list[float]):
    """A ToyFD whose k-th set-up at N = 11 sleeps ``pauses[k]`` (the warm-up runs at N = 5 and is not counted)."""
    calls = []

    class Sleepy(ToyFD):
        name = "sleepy"

        def setup(self, problem, resolution, **params):
            if resolution == 11:
                time.sleep(pauses[len(calls) % len(pauses)])
                calls.append(resolution)
            super().setup(problem, resolution, **params)

    return Sleepy, calls


def test_the_row_keeps_the_median_and_the_range_of_the_repeats():
    solver, calls = _sleepy([0.08, 0.02, 0.05])
    study = run_study([toy_decay()], [solver], [11], repeats=3)
    r = study.runs.iloc[0]
    assert calls == [11, 11, 11] and r["repeats"] == 3 and study.repeats == 3
    # sleeps overshoot on a loaded machine, never undershoot: 25 ms of slack above each pause (the median
    # is then still not the slowest, 0.08 s, nor the fastest, 0.02 s)
    assert 0.05 <= r["setup_s"] < 0.075
    assert 0.02 <= r["setup_s_min"] < 0.045 and 0.08 <= r["setup_s_max"] < 0.105
    assert r["total_s_min"] <= r["total_s"] <= r["total_s_max"]
    assert r["solve_s_min"] <= r["solve_s"] <= r["solve_s_max"]
    assert set(TIMING_SCHEMA) <= set(study.runs.columns)
    # the values come from one solution: the same as one repeat gives, to the last bit
    once = run_study([toy_decay()], [ToyFD], [11])
    assert once.runs["max_error"].iloc[0] == r["max_error"] and once.runs["repeats"].iloc[0] == 1


def test_first_call_costs_go_to_the_warm_up_not_to_the_set_up():
    paid = []

    class FirstCall(ToyFD):  # pays 0.3 s the first time a process sets it up (an import, a cache)
        name = "first-call"

        def setup(self, problem, resolution, **params):
            if not paid:
                time.sleep(0.3)
                paid.append(resolution)
            super().setup(problem, resolution, **params)

    study = run_study([toy_decay()], [FirstCall], [11, 21])
    r = study.runs.set_index("resolution")
    assert paid == [5]  # paid by the warm-up, at its coarse resolution
    assert r.loc[11, "warmup_s"] >= 0.3 and pd.isna(r.loc[21, "warmup_s"])  # once per process
    assert r.loc[11, "setup_s"] < 0.2  # 0.3 s: the first-call cost; ToyFD's set-up takes microseconds (0.2: loaded machine)

    class FirstCallCold(FirstCall):
        name = "first-call-cold"

    paid.clear()
    cold = run_study([toy_decay()], [FirstCallCold], [11], warmup=False)
    assert cold.runs["setup_s"].iloc[0] >= 0.3 and pd.isna(cold.runs["warmup_s"].iloc[0])  # without: counted


def test_compile_time_of_the_warm_up_is_reported_as_compile_time():
    class Compiles(ToyFD):
        name = "compiles-once"
        compiled: list = []

        def setup(self, problem, resolution, **params):
            if not self.compiled:
                with self.jit():
                    time.sleep(0.2)
                self.compiled.append(1)
            super().setup(problem, resolution, **params)

    r = run_study([toy_decay()], [Compiles], [11], repeats=2).runs.iloc[0]
    assert r["jit_s"] >= 0.2 and r["setup_s"] < 0.15  # the warm-up compiled: the run's jit_s says so, set-up does not


class _Counting(ToyFD):
    solves: list = []

    def solve(self):
        if self.x.size != 5:  # not the warm-up
            self.solves.append(self.x.size)
        return super().solve()


class _Diverges(_Counting):
    name = "diverges-counted"

    def solve(self):
        s = super().solve()
        v = s.values.copy()
        v[-1, 2] = np.inf
        return Solution(s.points, s.times, v, s.counters)


class _Fails(_Counting):
    name = "fails-counted"

    def solve(self):
        super().solve()
        raise RuntimeError("boom")


@pytest.mark.parametrize(("solver", "status"), [(_Diverges, "diverged"), (_Fails, "error")])
def test_a_failing_or_diverging_run_is_tried_once(solver, status):
    solver.solves = []
    study = run_study([toy_decay()], [solver], [11], repeats=3)
    r = study.runs.iloc[0]
    assert r["status"] == status and solver.solves == [11] and r["repeats"] == 1


def test_a_stored_run_timed_fewer_times_is_timed_again(tmp_path):
    db = tmp_path / "results.sqlite"

    class Counted(_Counting):
        name = "counted"

    Counted.solves = []
    run_study([toy_decay()], [Counted], [11], store=db)
    run_study([toy_decay()], [Counted], [11], store=db)  # reused: one repeat asked, one stored
    assert Counted.solves == [11]
    again = run_study([toy_decay()], [Counted], [11], store=db, repeats=3)
    assert Counted.solves == [11] * 4 and again.runs["repeats"].iloc[0] == 3
    with Store(db) as s:
        assert len(s) == 1 and s.runs()["repeats"].iloc[0] == 3  # replaced under the same key


def test_a_long_run_is_timed_once_within_the_repeat_budget(tmp_path, monkeypatch):
    import comparison.harness as harness

    monkeypatch.setattr(harness, "REPEAT_BUDGET_S", 0.05)
    solver, calls = _sleepy([0.06])  # one repeat already takes more than the budget
    db = tmp_path / "results.sqlite"
    study = run_study([toy_decay()], [solver], [11], repeats=3, store=db)
    assert calls == [11] and study.runs["repeats"].iloc[0] == 1
    run_study([toy_decay()], [solver], [11], repeats=3, store=db)  # reused: its one repeat spent the budget
    assert calls == [11]


def test_a_store_written_before_repeats_reads_without_loss(tmp_path):
    db = tmp_path / "results.sqlite"
    study = run_study([toy_decay()], [ToyFD], [11, 21], store=db)
    study.store.close()
    new = [c for c in TIMING_SCHEMA if c not in ("setup_s", "solve_s", "total_s", "jit_s")]
    con = sqlite3.connect(db)
    old_rows = {}
    for key, text in con.execute("SELECT key, row FROM runs").fetchall():
        row = {k: v for k, v in json.loads(text).items() if k not in new}  # as the store wrote them before
        old_rows[key] = row
        con.execute("UPDATE runs SET row = ? WHERE key = ?", (json.dumps(row), key))
    con.commit()
    con.close()
    with Store(db) as s:
        runs = s.runs().set_index("run_id", drop=False)
        assert len(runs) == 2
        for key, old in old_rows.items():
            for col, value in old.items():  # every stored value, unchanged
                got = runs.loc[key, col]
                assert got == value or (value is None and (got is None or got != got)), col
            assert runs.loc[key, "repeats"] == 1
            assert runs.loc[key, "setup_s_min"] == runs.loc[key, "setup_s_max"] == old["setup_s"]
        loaded = s.load(next(iter(old_rows)))
        assert loaded is not None and loaded.run["repeats"] == 1 and loaded.values
    again = run_study([toy_decay()], [ToyFD], [11, 21], store=db)  # and a study reuses them as they are
    assert sorted(again.runs["setup_s"]) == sorted(r["setup_s"] for r in old_rows.values())


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "3"])
def test_bad_repeats_are_named(bad):
    with pytest.raises(StudyInputError, match=f"repeats={bad!r} must be a whole number of at least 1"):
        run_study([toy_decay()], [ToyFD], [11], repeats=bad)



class _FirstCallInWorker(ToyFD):
    """Pays 0.3 s at its first set-up in a process (module state: each worker process has its own)."""

    name = "first-call-worker"
    paid: list = []

    def setup(self, problem, resolution, **params):
        if not self.paid:
            time.sleep(0.3)
            self.paid.append(resolution)
        super().setup(problem, resolution, **params)


def test_each_worker_process_warms_up_before_its_first_timed_run():
    study = run_study([toy_decay()], [_FirstCallInWorker], [11, 21], executor="process", workers=1)
    r = study.runs.set_index("resolution")
    # one worker: one warm-up, before the run it took first (the pool starts the largest first)
    assert r.loc[21, "warmup_s"] >= 0.3 and pd.isna(r.loc[11, "warmup_s"])
    assert (r["setup_s"] < 0.2).all()  # neither timed set-up paid the 0.3 s (ToyFD: microseconds; 0.2: a loaded machine)
