"""The harness: statuses, errors, timing split, store resume, executors."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from heatbench_toyplugin import ToyFD, toy_decay
from support import observed_order, run

from comparison import Solution, run_study
from comparison.harness import StudyInputError, make_jobs
from comparison.store import Store


class Raises(ToyFD):
    name = "raises"

    def solve(self):
        raise RuntimeError("boom at step 3")


class ReturnsNaN(ToyFD):
    name = "returns-nan"

    def solve(self):
        s = super().solve()
        v = s.values.copy()
        v[1:, 3] = np.nan
        return Solution(s.points, s.times, v, s.counters)


class Sleeps(ToyFD):
    name = "sleeps"

    def solve(self):
        time.sleep(30)
        return super().solve()


class Compiles(ToyFD):
    name = "compiles"

    def setup(self, problem, resolution, **params):
        with self.jit():
            time.sleep(0.2)
        super().setup(problem, resolution, **params)


class Missing(ToyFD):
    name = "missing-backend"
    requires = ("no_such_backend_module",)


def test_statuses_one_failure_never_stops_the_others():
    problem = toy_decay()
    study = run_study([problem], [ToyFD, Raises, ReturnsNaN, Sleeps, Missing], [11], timeout=1.0)
    status = dict(zip(study.runs["solver"], study.runs["status"]))
    assert status == {"toy-fd": "ok", "raises": "error", "returns-nan": "diverged", "sleeps": "timeout",
                      "missing-backend": "unavailable"}
    msg = dict(zip(study.runs["solver"], study.runs["message"]))
    assert "boom at step 3" in msg["raises"]
    assert "t = 0.1" in msg["returns-nan"]  # the first output time with a NaN
    assert "no_such_backend_module" in msg["missing-backend"]


def test_skipped_when_not_supported():

    study = run_study(["plate"], [ToyFD], [5])
    assert study.runs["status"].tolist() == ["skipped"]
    assert "1D only" in study.runs["message"].iloc[0]


def test_errors_are_measured_against_the_exact_solution():
    study = run_study([toy_decay()], [ToyFD], [11, 21, 41])
    ok = study.runs
    assert (ok["status"] == "ok").all()
    # central differences with dt ~ dx^2: second order; a fit over 2 halvings within 0.15 of 2
    fit = observed_order(ok["dx"].to_numpy(float), ok["max_error"].to_numpy())
    assert abs(fit.alpha - 2.0) < 0.15, fit
    v = study.values
    mid = v[(v["probe"] == "mid") & (v["t"] == 0.1) & (v["run_id"] == ok["run_id"].iloc[-1])]
    exact = np.exp(-np.pi**2 * 0.1)
    assert mid["exact"].iloc[0] == pytest.approx(exact, rel=1e-14)  # the harness evaluates the exact field itself
    assert mid["abs_error"].iloc[0] == pytest.approx(abs(mid["value"].iloc[0] - exact), abs=1e-15)
    # the line is sampled at 101 points at both output times
    assert len(v[(v["kind"] == "line") & (v["run_id"] == ok["run_id"].iloc[0])]) == 2 * 101


def test_the_tests_run_helper_measures_as_the_harness():
    study = run_study([toy_decay()], [ToyFD], [21], {"toy-fd": {"cfl": 0.3}})
    r = run(ToyFD, toy_decay(), 21, cfl=0.3)
    # tests/support.run promises the harness's yardstick: the same numbers, to the last bit
    assert (r.max_error, r.l2_error) == (study.runs["max_error"].iloc[0], study.runs["l2_error"].iloc[0])
    assert r.dx == study.runs["dx"].iloc[0] == 0.05


def test_jit_time_is_reported_apart_from_setup():
    study = run_study([toy_decay()], [Compiles], [11])
    r = study.runs.iloc[0]
    assert r["jit_s"] >= 0.2  # the sleep inside `with self.jit()`
    assert r["setup_s"] < 0.15  # and it was taken out of the set-up time


def test_columns_follow_the_design():
    study = run_study([toy_decay()], [ToyFD], [11])
    for c in ["run_id", "problem", "solver", "resolution", "params", "n_points", "status", "message", "setup_s",
              "solve_s", "jit_s", "total_s", "steps", "max_error", "l2_error", "versions", "host"]:
        assert c in study.runs.columns
    for c in ["run_id", "t", "probe", "x", "y", "z", "value", "exact", "abs_error"]:
        assert c in study.values.columns
    assert json.loads(study.runs["params"].iloc[0]) == {"cfl": 0.4}
    assert study.runs["steps"].iloc[0] > 0


def test_parameter_sweep_and_bad_input():
    jobs = make_jobs([toy_decay()], [ToyFD], [11, 21], {"toy-fd": {"cfl": [0.2, 0.4]}})
    assert sorted((j.params["cfl"], j.resolution) for j in jobs) == [(0.2, 11), (0.2, 21), (0.4, 11), (0.4, 21)]
    with pytest.raises(StudyInputError, match="resolution 2"):
        make_jobs([toy_decay()], [ToyFD], [2])
    with pytest.raises(ValueError, match="unknown parameter 'cfll'"):
        make_jobs([toy_decay()], [ToyFD], [11], {"toy-fd": {"cfll": 1}})
    with pytest.raises(ValueError, match="cfl='abc' is not a number"):
        make_jobs([toy_decay()], [ToyFD], [11], {"toy-fd": {"cfl": "abc"}})


def test_store_reuses_finished_runs_and_resumes(tmp_path):
    db = tmp_path / "results.sqlite"
    first = run_study([toy_decay()], [ToyFD, Raises], [11, 21], store=db)
    with Store(db) as s:
        assert len(s) == 4
        assert s.fields(first.runs["run_id"].iloc[0])["values"].shape == (2, 11)
    # a second study with one more resolution: the two finished toy-fd runs come from the store
    calls = []
    orig = ToyFD.solve

    def counting(self):
        calls.append(self.x.size)
        return orig(self)

    ToyFD.solve = counting
    try:
        again = run_study([toy_decay()], [ToyFD, Raises], [11, 21, 41], store=db)
    finally:
        ToyFD.solve = orig
    assert calls == [41]  # only the new run was solved; the error runs are retried but are not ToyFD
    assert set(again.runs["status"]) == {"ok", "error"}
    a = first.runs.set_index("run_id")["max_error"]
    b = again.runs.set_index("run_id")["max_error"]
    assert (a.dropna() == b.loc[a.dropna().index]).all()  # reused rows are identical


def test_changed_parameters_are_new_runs(tmp_path):
    db = tmp_path / "results.sqlite"
    a = run_study([toy_decay()], [ToyFD], [11], store=db)
    b = run_study([toy_decay()], [ToyFD], [11], {"toy-fd": {"cfl": 0.2}}, store=db)
    assert a.runs["run_id"].iloc[0] != b.runs["run_id"].iloc[0]
    c = run_study([toy_decay().with_(output_times=(0.05,))], [ToyFD], [11], store=db)
    assert c.runs["run_id"].iloc[0] != a.runs["run_id"].iloc[0]  # other output times, other problem


@pytest.mark.parametrize("executor", ["process", "dask"])
def test_executors_give_identical_values(executor):
    serial = run_study(["slab-1d"], ["fem-skfem"], [11, 21], {"fem-skfem": {"dt": 1e-3}})
    other = run_study(["slab-1d"], ["fem-skfem"], [11, 21], {"fem-skfem": {"dt": 1e-3}}, executor=executor, workers=2)
    key = ["run_id", "t", "probe", "kind", "s"]
    a = serial.values.sort_values(key, na_position="first").reset_index(drop=True)
    b = other.values.sort_values(key, na_position="first").reset_index(drop=True)
    assert (other.runs["status"] == "ok").all()
    np.testing.assert_array_equal(a["value"].to_numpy(), b["value"].to_numpy())  # same code, same numbers
    assert sorted(serial.runs["run_id"]) == sorted(other.runs["run_id"])


KILLED_STUDY = """
import sys, time
sys.path.insert(0, {plugin!r})
from heatbench_toyplugin import ToyFD, toy_decay
from comparison import run_study

solve = ToyFD.solve
def slow_at_41(self):
    if self.x.size == 41:
        time.sleep(120)
    return solve(self)
ToyFD.solve = slow_at_41  # the same class (and code version) as the resumed study's

run_study([toy_decay()], [ToyFD], [11, 21, 41, 81], store={db!r})
"""


def test_killed_study_resumes_without_losing_finished_runs(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    db = tmp_path / "results.sqlite"
    script = KILLED_STUDY.format(plugin=str(Path(__file__).parent / "plugin"), db=str(db))
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            if db.exists():
                with Store(db) as s:
                    if len(s) >= 2:
                        break
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)  # killed in the middle of the third run
    finally:
        proc.wait()
    with Store(db) as s:
        assert len(s) == 2 and set(s.runs()["resolution"]) == {11, 21}
    solved = []
    orig = ToyFD.solve

    def counting(self):
        solved.append(self.x.size)
        return orig(self)

    ToyFD.solve = counting
    try:
        study = run_study([toy_decay()], [ToyFD], [11, 21, 41, 81], store=db)
    finally:
        ToyFD.solve = orig
    assert solved == [41, 81]  # the two finished runs came from the store
    assert list(study.runs["status"]) == ["ok"] * 4


def test_dask_scheduler_address():
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        study = run_study(["slab-1d"], ["fem-skfem"], [11], {"fem-skfem": {"dt": 1e-3}}, executor="dask",
                          scheduler=cluster.scheduler_address)
    serial = run_study(["slab-1d"], ["fem-skfem"], [11], {"fem-skfem": {"dt": 1e-3}})
    assert study.runs["status"].tolist() == ["ok"]
    assert study.runs["max_error"].iloc[0] == serial.runs["max_error"].iloc[0]  # same run, same number


def test_problem_fingerprints_are_the_same_in_every_process() -> None:
    # run ids (and so the store's reuse of runs) rest on them: nothing process-specific, such
    # as the memory address in a boundary condition's repr, may enter
    import subprocess
    import sys

    code = ("from comparison import list_problems, get_problem\n"
            "from comparison.harness import problem_fingerprint\n"
            "print(sorted((n, problem_fingerprint(get_problem(n))) for n in list_problems()))")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
            for _ in range(2)]
    assert runs[0] == runs[1] and "plate" in runs[0]


@pytest.mark.parametrize(
    ("errors", "implicit", "verdict"),
    [
        ([4e-2, 1e-2, 2.5e-3], True, "meets"),  # order 2
        ([4e-2, 2e-2, 1e-2], True, "below"),  # order 1, still falling by 2 per halving
        ([2.6e-4, 2.7e-4, 2.7e-4], True, "floor"),  # flat: the time error of a fixed dt
        ([2.6e-4, 2.7e-4, 2.7e-4], False, "below"),  # an explicit method has no such excuse
        ([4e-2, 1e-2, 8e-3], True, "meets, then floor"),  # order 2, then levels off
        ([3e-7, 2e-7, 4e-8], True, "floor"),  # at a reference's accuracy
    ],
)
def test_convergence_verdicts(errors, implicit, verdict) -> None:
    from comparison import metrics

    h = [0.1, 0.05, 0.025]
    fit = observed_order(h, errors)
    assert metrics.convergence_verdict(fit, 2.0, errors, implicit) == verdict


@pytest.mark.parametrize("solver", ["fo-ssph", "efg", "fem-skfem"])
def test_code_version_covers_the_helper_modules_a_solver_imports(solver: str) -> None:
    # all three march by methods/schedule.py; a change there must not reuse their stored runs
    from comparison import get_solver
    from comparison.fingerprint import _source_modules

    assert "methods.schedule" in _source_modules(get_solver(solver))


def test_seed_medians_gather_the_draws_of_one_variant() -> None:
    import pandas as pd

    from comparison.convergence import seed_medians

    runs = pd.DataFrame({
        "problem": "p", "solver": "s", "resolution": [11, 11, 11, 21, 21, 21, 11],
        "dx": [0.1, 0.1, 0.1, 0.05, 0.05, 0.05, 0.1],
        "params": ['{"seed": 0, "d": "irregular"}', '{"seed": 1, "d": "irregular"}', '{"seed": 2, "d": "irregular"}',
                   '{"seed": 0, "d": "irregular"}', '{"seed": 1, "d": "irregular"}', '{"seed": 2, "d": "irregular"}',
                   '{"seed": 0, "d": "regular"}'],
        "max_error": [3e-2, 1e-2, 2e-2, 4e-3, 9e-3, 5e-3, 7e-3],
    })
    agg = seed_medians(runs).set_index(["label", "resolution"])
    irr = "s (d=irregular), median of 3 seeds"
    assert agg.loc[(irr, 11), "max_error"] == 2e-2 and agg.loc[(irr, 21), "max_error"] == 5e-3  # medians
    assert (agg.loc[(irr, 21), "error_lo"], agg.loc[(irr, 21), "error_hi"]) == (4e-3, 9e-3)  # the range
    assert agg.loc[("s (d=regular)", 11), "seeds"] == 1  # one draw: no count in its label


def test_convergence_table_fits_the_median_over_seeds() -> None:
    import pandas as pd

    from comparison.convergence import convergence_table

    # three draws per resolution; medians 4e-2, 1e-2, 2.5e-3: order 2 exactly, one row
    errs = {11: [4e-2, 9e-2, 3e-2], 21: [1e-2, 2e-2, 5e-3], 41: [2.5e-3, 1e-3, 4e-3]}
    rows = [{"problem": "p", "solver": "s", "resolution": n, "dx": 1.0 / (n - 1), "status": "ok",
             "params": f'{{"seed": {k}, "time_integrator": "euler"}}', "max_error": e, "expected_order": 2.0,
             "output_times": "[0.1]"} for n, es in errs.items() for k, e in enumerate(es)]
    conv = convergence_table(pd.DataFrame(rows))
    assert len(conv) == 1 and conv["label"].iloc[0] == "s, median of 3 seeds"
    assert abs(conv["alpha"].iloc[0] - 2.0) < 1e-12 and conv["verdict"].iloc[0] == "meets"


def test_one_pool_runs_every_batch_largest_first_and_each_run_says_how_many_ran_at_once(tmp_path):
    from comparison.harness import plan_study, run_batches, work_estimate

    db = Store(tmp_path / "results.sqlite")
    small = plan_study([toy_decay()], [ToyFD], [11, 21], store=db)
    other = plan_study([toy_decay()], [ToyFD], [31], {"toy-fd": {"cfl": 0.3}}, store=db)
    assert work_estimate(other.jobs[0]) > work_estimate(small.jobs[1]) > work_estimate(small.jobs[0])
    run_batches([small, other], "process", workers=2)
    runs = [small.study().runs, other.study().runs]
    assert [list(r["resolution"]) for r in runs] == [[11, 21], [31]]  # each batch's rows in its own order
    for r in runs:
        assert (r["status"] == "ok").all() and (r["concurrent_runs"] == 2).all()
    assert len(db) == 3  # every result written as it arrived
    alone = run_study([toy_decay()], [ToyFD], [11, 21])
    assert (alone.runs["concurrent_runs"] == 1).all()
    # the same arithmetic in a worker: the values to the last bit
    assert list(alone.runs["max_error"]) == list(runs[0]["max_error"])
