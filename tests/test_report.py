"""The generic report: its grouping (draws of a seed are one line; other output times are another study), the
cost to reach a tolerance, and a whole study's report (summary first, every section, the same files twice)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from comparison.convergence import seed_medians
from comparison.report import cost_table, finest_common, solution_scale, time_to_reach, work_precision_table


def _runs(rows):
    return pd.DataFrame([{"problem": "p", "solver": "s", "dx": 1.0 / (n - 1), "resolution": n, "expected_order": 2.0,
                          "params": json.dumps(params, sort_keys=True), "output_times": json.dumps(times),
                          "max_error": err} for n, params, times, err in rows])


def test_runs_at_other_output_times_are_not_counted_as_seeds():
    runs = _runs([(11, {"dt": 1.0}, [0.1], 4e-2), (11, {"dt": 1.0}, [0.1, 0.5], 1e-2),
                  (21, {"dt": 1.0}, [0.1], 1e-2), (21, {"dt": 1.0}, [0.1, 0.5], 2.5e-3)])
    table = seed_medians(runs, by=("output_times",))
    assert sorted(table["label"].unique()) == ["s, to t = 0.1", "s, to t = 0.5"]
    assert (table["seeds"] == 1).all()  # one draw each: no median, no band
    assert table.loc[table["label"] == "s, to t = 0.5", "max_error"].tolist() == [1e-2, 2.5e-3]


def test_draws_of_one_parameter_set_are_one_median_line():
    runs = _runs([(11, {"seed": k}, [0.1], e) for k, e in enumerate((1e-2, 3e-2, 2e-2))])
    table = seed_medians(runs, by=("output_times",))
    assert len(table) == 1 and int(table["seeds"].iloc[0]) == 3
    assert table["max_error"].iloc[0] == 2e-2 and table["label"].iloc[0] == "s, median of 3 seeds"
    assert (table["error_lo"].iloc[0], table["error_hi"].iloc[0]) == (1e-2, 3e-2)


# -- the cost to reach a tolerance -------------------------------------------------------------------


def test_time_to_reach_interpolates_log_log_in_resolution_order():
    # e = 0.1 t^-2 through (1, 0.1) and (10, 1e-3): a power law, which log-log interpolation reproduces exactly
    r = time_to_reach([41, 11, 21], [1e-3, 0.5, 0.1], [10.0, 0.2, 1.0], 1e-2)
    assert r.kind == "interpolated" and r.resolutions == (21, 41)
    assert r.seconds == pytest.approx(10 ** 0.5, rel=1e-12)  # rounding only
    assert time_to_reach([11, 21], [1e-3, 1e-4], [0.1, 1.0], 1e-2).kind == "coarsest"  # an upper bound: 0.1 s
    miss = time_to_reach([11, 21], [0.3, 0.2], [0.1, 1.0], 1e-2)
    assert miss.kind == "not reached" and math.isnan(miss.seconds) and miss.best == 0.2
    # a curve that dips below and comes back (a time-step floor): the first crossing, coarse to fine, counts
    dip = time_to_reach([11, 21, 41], [2e-2, 5e-3, 8e-3], [1.0, 2.0, 4.0], 1e-2)
    assert dip.resolutions == (11, 21) and 1.0 < dip.seconds < 2.0
    # a finer run timed faster than a coarser one (noise): the running maximum, so a tighter tolerance never costs less
    loose, tight = (time_to_reach([11, 21, 41], [1e-1, 1e-2, 1e-4], [1.0, 3.0, 2.0], tol) for tol in (1e-2, 1e-3))
    assert loose.seconds == pytest.approx(3.0, rel=1e-12) and tight.seconds == pytest.approx(3.0, rel=1e-12)


def _wp(label, solver, ns, errors, times):
    return pd.DataFrame({"label": label, "solver": solver, "resolution": ns, "max_error": errors, "total_s": times})


def test_the_cost_table_marks_the_cheapest_that_reach_each_tolerance():
    wp = pd.concat([_wp("a", "a", [11, 21], [1e-1, 1e-3], [1.0, 10.0]),
                    _wp("b", "b", [11, 21], [5e-3, 1e-4], [2.0, 3.0])], ignore_index=True)
    cost = cost_table(wp, scale=1.0, tolerances=(1e-2, 1e-3, 1e-5))
    at = cost.set_index(["label", "relative"])
    assert at.loc[("a", 1e-2), "seconds"] == pytest.approx(10 ** 0.5, rel=1e-12)
    assert at.loc[("b", 1e-2), "kind"] == "coarsest" and at.loc[("b", 1e-2), "seconds"] == 2.0
    assert at.loc[("b", 1e-2), "cheapest"] and not at.loc[("a", 1e-2), "cheapest"]  # 2 s < 3.16 s
    assert at.loc[("a", 1e-3), "seconds"] == pytest.approx(10.0, rel=1e-12) and at.loc[("b", 1e-3), "cheapest"]
    assert not cost[cost["relative"] == 1e-5]["cheapest"].any()  # nobody reaches 1e-5: nobody is marked
    assert at.loc[("a", 1e-5), "cell"] == "not reached (best 1.00e-03)"


def test_errors_at_other_final_times_are_not_compared():
    wp = pd.concat([_wp("a, to t = 0.1", "a", [11, 21], [1e-3, 1e-4], [1.0, 2.0]).assign(output_times="[0.1]"),
                    _wp("a, to t = 10", "a", [11, 21], [1e-3, 1e-4], [5.0, 9.0]).assign(output_times="[0.1, 10]")])
    cost = cost_table(wp, scale=1.0, tolerances=(1e-2,))
    assert cost["cheapest"].all() and sorted(cost["t_end"]) == [0.1, 10.0]  # each is the cheapest at its own time


def test_the_scale_is_the_exact_solutions_range_whatever_the_offset():
    v = pd.DataFrame({"exact": [0.0, 0.25, 1.0], "value": [0.01, 0.2, 0.9]})
    celsius = solution_scale(v)
    kelvin = solution_scale(v.assign(exact=v["exact"] + 273.15, value=v["value"] + 273.15))
    assert celsius.value == 1.0 and kelvin.value == pytest.approx(1.0, rel=1e-12)  # 273.15 cancels, to rounding
    field = np.linspace(-2.0, 0.5, 1001)
    fields = [{"exact": field[None, :], "values": np.zeros((1, 1001))}]
    # the stored field widens the range, from its 1st to its 99th percentile: -1.975 to 1.0 (the probes' max)
    assert solution_scale(v, fields).value == pytest.approx(2.975, rel=1e-12)
    spiked = [{"exact": np.append(field, [440.0, 440.0])[None, :]}]  # a truncated series at two singular corners
    assert solution_scale(v, spiked).value == pytest.approx(2.975, rel=2e-3)  # sets no scale
    assert solution_scale(pd.DataFrame({"exact": [5.0, 5.0]})).value == 5.0  # constant: max |exact|
    none = solution_scale(pd.DataFrame({"exact": [np.nan, np.nan], "value": [1.0, 4.0]}))
    assert none.value == 3.0 and "no exact solution" in none.how


def _run_rows(rows):
    return pd.DataFrame([{"run_id": f"r{k}", "problem": "p", "solver": s, "resolution": n, "dx": 1.0 / (n - 1),
                          "params": json.dumps(params, sort_keys=True), "output_times": "[0.1]", "status": "ok",
                          "max_error": e, "total_s": t, "total_s_min": t * 0.9, "total_s_max": t * 1.2,
                          "setup_s": t / 2, "solve_s": t / 2, "repeats": 3, "expected_order": 2.0}
                         for k, (s, n, params, e, t) in enumerate(rows)])


def test_work_precision_rows_are_seed_medians_in_resolution_order():
    runs = _run_rows([("s", 21, {"seed": 0}, 1e-3, 2.0), ("s", 11, {"seed": 0}, 1e-2, 1.0),
                      ("s", 21, {"seed": 1}, 3e-3, 4.0), ("s", 11, {"seed": 1}, 3e-2, 3.0),
                      ("s", 21, {"seed": 2}, 2e-3, 3.0), ("s", 11, {"seed": 2}, 2e-2, 2.0)])
    wp = work_precision_table(runs)
    assert wp["resolution"].tolist() == [11, 21] and (wp["seeds"] == 3).all()
    assert wp["max_error"].tolist() == [2e-2, 2e-3] and wp["total_s"].tolist() == [2.0, 3.0]  # medians
    assert wp["total_s_min"].tolist() == pytest.approx([0.9, 1.8]) and wp["total_s_max"].tolist() == pytest.approx(
        [3.6, 4.8])  # the range over seeds and repeats
    n, at = finest_common(pd.concat([wp, wp.assign(label="other", resolution=[11, 41])]))
    assert n == 11 and len(at) == 2  # 21 and 41 are not common to both


# -- the whole report ------------------------------------------------------------------------------------
def test_a_studys_report_summary_cost_and_page(tmp_path, monkeypatch):
    from heatbench_toyplugin import ToyFD, toy_decay

    from comparison import convergence, run_study
    from comparison.report import write_report

    study = run_study([toy_decay()], [ToyFD], [11, 21, 41], {"toy-fd": {"cfl": [0.2, 0.4]}}, store=tmp_path / "r.sqlite",
                      repeats=2)
    temporal = pd.DataFrame({"problem": ["toy-decay"], "solver": ["toy-fd"], "integrator": ["euler"], "expected": [1.0],
                             "order": [0.98], "verdict": ["meets"]})
    monkeypatch.setattr(convergence, "temporal_table", lambda runs, **kw: temporal, raising=False)
    path = write_report(tmp_path / "out", study.runs, study.values, store=study.store, title="toy")
    text = path.read_text()
    heads = [ln for ln in text.splitlines() if ln.startswith("#")]
    assert heads[:3] == ["# toy", "## Summary", "## toy-decay"]  # the summary first
    for needed in ("### Error norms at the final time and CPU times", "### Temperature at probe `mid`",
                   "### Observed order of the max error", "### Temporal order", "### Cost to reach a tolerance",
                   "toy-decay_work_precision.png", "toy-decay_convergence.png", "toy-decay_errors.png",
                   "the median of 2 timed repeats", "Temporal-order verdicts: 1 meets."):
        assert needed in text, needed
    # the scale: the exact range over the output times, e^{-pi^2 0.05} at x = 1/2 down to 0 at the ends
    cost = pd.read_csv(tmp_path / "out" / "cost.csv")
    assert cost["scale"].iloc[0] == pytest.approx(math.exp(-math.pi**2 * 0.05), rel=1e-12)  # the probe is at x = 1/2
    # every cell is the curve's log-log interpolation, and the summary names the cheapest of them
    wp = work_precision_table(study.runs)
    for (label, rel), r in cost.set_index(["label", "relative"]).iterrows():
        g = wp[wp["label"] == label]
        want = time_to_reach(g["resolution"].tolist(), g["max_error"].tolist(), g["total_s"].tolist(), rel * r["scale"])
        assert r["kind"] == want.kind and (r["seconds"] == pytest.approx(want.seconds, rel=1e-9) or not want.reached)
    best = cost[(cost["relative"] == 1e-2) & cost["cheapest"]].iloc[0]
    summary = text.split("## toy-decay")[0]
    assert f"{best['label']}: {best['seconds']:.3g} s" in summary
    assert (tmp_path / "out" / "report.html").exists()
    assert f"- runs at once: 1 ({len(study.runs)} runs) (each run alone)." in text  # serial: said so
    # `heatbench report` rewrites the same files from the same data
    md, page = text, (tmp_path / "out" / "report.html").read_bytes()
    write_report(tmp_path / "out", study.runs, study.values, store=study.store, title="toy")
    assert path.read_text() == md and (tmp_path / "out" / "report.html").read_bytes() == page


def test_lines_that_wait_for_figures_are_made_in_their_place():
    from cases.studies.jiang2011.report import _Later, _resolved

    made = []
    body = ["a", _Later(lambda: made.append(1) or ["b", "c"]), "d"]
    assert not made  # nothing made until the figures are drawn
    assert _resolved(body) == ["a", "b", "c", "d"]


def test_error_maps_of_many_runs_show_every_solver_first():
    from types import SimpleNamespace

    from comparison.report import MAX_MAPS, _chosen

    maps = [(SimpleNamespace(solver="a"), k) for k in range(20)] + [(SimpleNamespace(solver="b"), 20),
                                                                     (SimpleNamespace(solver="c"), 21)]
    got = [m[1] for m in _chosen(maps)]
    assert len(got) == MAX_MAPS and got == sorted(got)  # at most MAX_MAPS, in the runs' order
    assert 20 in got and 21 in got and got[:MAX_MAPS - 2] == list(range(MAX_MAPS - 2))  # b and c kept
    assert _chosen(maps[:5]) == maps[:5]  # few runs: all of them
