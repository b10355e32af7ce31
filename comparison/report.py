"""Tables and figures of any study: ``runs.csv``, ``values.csv``, ``convergence.csv``, ``cost.csv``,
``report.md`` and ``report.html`` (one self-contained page), and PNGs.

Everything here is computed from the ``runs`` and ``values`` tables (and the stored
fields), so ``heatbench report DIR`` rewrites the same files from ``results.sqlite``.

The report opens with a summary (per problem: the most accurate method at the finest
resolution every method ran, the cheapest to reach each tolerance, and every verdict), then
gives per problem the error norms and times, the probes against the exact values, the
observed orders (and any temporal orders), the cost to reach each tolerance, and the figures:
convergence, work-precision, profiles along the problem's lines and error maps on each
method's own points.

The cost to reach a tolerance (:func:`cost_table`): the tolerances are
:data:`TOLERANCES` times the solution's scale (:func:`solution_scale`: the range, max - min,
of the exact solution over the output times, at the probes, the lines and the finest run's
points, which does not change with the temperature's offset, degC or K). A method's CPU time
(set-up + solve, the median of its timing repeats) at a tolerance is interpolated log-log
between the two runs, in resolution order, whose errors bracket it (:func:`time_to_reach`).
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import convergence, metrics, plots
from .convergence import convergence_table, parse_params, run_labels, seed_medians
from .html import Block, Curve, Figure, Heading, Table, Text, frame_hover, loglog_plot, write_html
from .records import STATUSES

TIMING_COLUMNS = ("setup_s", "solve_s", "jit_s", "total_s")
#: Tolerances of the cost table, relative to the solution's scale.
TOLERANCES = (1e-2, 1e-3, 1e-4)
#: The error norm of the summary, the cost table and the work-precision figure, unless the problem's
#: convergence norm differs (:func:`comparison.convergence.problem_norms`: L2 where a singular point
#: dominates the max error).
ERROR = "max_error"
#: Error maps drawn per problem at most (one panel per method and parameter set).
MAX_MAPS = 12


# -- small formatting helpers -----------------------------------------------------------
def fmt(v: Any, kind: str = "g") -> str:
    """A table cell: numbers formatted, missing values as an em dash."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if kind == "e":
            return f"{v:.3e}"
        if kind == "t":
            return f"{v:.3g}"
        if kind == "f2":
            return f"{v:.2f}"
        return f"{v:.6g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def markdown(blocks: Sequence[Block]) -> str:
    """The blocks of a report as markdown (a figure as its PNG)."""
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, Text):
            out += [b.text, ""]
        elif isinstance(b, Table):
            out += ([b.caption, ""] if b.caption else []) + [md_table(b.header, b.rows), ""]
        elif isinstance(b, Figure):
            out += [f"![{b.alt}]({Path(b.path).name})", ""]
    return "\n".join(out).rstrip() + "\n"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], caption: str = "") -> Table:
    return Table(tuple(header), tuple(tuple(str(c) for c in r) for r in rows), caption)


# -- the published values --------------------------------------------------------------------
def load_published(path: str | Path | None) -> pd.DataFrame | None:
    """A study's published values as data, or None.

    One row per value: ``table, case, method, quantity, N, dx, t, value, unit, note`` and,
    optionally, ``solvers``: the registered solvers standing for a published method that is
    not one by name (space-separated; empty: the method's own name).
    """
    if path is None or not Path(path).exists():
        return None
    return pd.read_csv(path)


def _published_probe(quantity: str) -> tuple[str, str] | None:
    """``T_center`` -> ("value", "center"); ``abs_error_x0.5`` -> ("abs_error", "x=0.5")."""
    if quantity.startswith("T_"):
        return "value", quantity[2:]
    if quantity.startswith("abs_error_"):
        probe = quantity[len("abs_error_"):]
        if probe[:1].isalpha() and probe[1:2].isdigit():
            probe = f"{probe[0]}={probe[1:]}"
        return "abs_error", probe
    return None


# -- work-precision and the cost to reach a tolerance -------------------------------------------
def _seedless(params: Any) -> str:
    d = parse_params(params)
    return json.dumps({k: v for k, v in d.items() if k != "seed"}, sort_keys=True)


def work_precision_table(runs: pd.DataFrame, error: str = ERROR) -> pd.DataFrame:
    """Error against CPU time: one row per problem, method and parameter set (draws of a seed as
    one, their median) and resolution, coarse to fine.

    Columns ``problem, solver, label, params, output_times, resolution, dx, <error>, total_s,
    total_s_min, total_s_max, setup_s, solve_s, repeats, seeds`` (times: medians over the seeds of
    the median over the timing repeats; ``total_s_min``/``_max``: the range over both).
    """
    cols = ["problem", "solver", "label", "params", "output_times", "resolution", "dx", error, "total_s",
            "total_s_min", "total_s_max", "setup_s", "solve_s", "repeats", "seeds"]
    ok = runs[(runs["status"] == "ok") & runs[error].notna()].copy() if not runs.empty else runs
    if ok.empty:
        return pd.DataFrame(columns=cols)
    ok["output_times"] = ok["output_times"].fillna("") if "output_times" in ok else ""
    for c in ("total_s_min", "total_s_max", "repeats"):
        if c not in ok:
            ok[c] = np.nan
    ok["total_s_min"] = ok["total_s_min"].fillna(ok["total_s"])
    ok["total_s_max"] = ok["total_s_max"].fillna(ok["total_s"])
    labels = seed_medians(ok, error, by=("output_times",))[["problem", "solver", "params", "output_times",
                                                            "resolution", "label", "seeds"]]
    keyed = ok.assign(params=[_seedless(p) for p in ok["params"]])
    for c in ("total_s", "total_s_min", "total_s_max", "setup_s", "solve_s", "repeats", error):
        keyed[c] = pd.to_numeric(keyed[c], errors="coerce")
    agg = (keyed.groupby(["problem", "solver", "params", "output_times", "resolution"], sort=False, dropna=False)
           .agg(dx=("dx", "first"), err=(error, "median"), total_s=("total_s", "median"),
                total_s_min=("total_s_min", "min"), total_s_max=("total_s_max", "max"),
                setup_s=("setup_s", "median"), solve_s=("solve_s", "median"), repeats=("repeats", "min"))
           .reset_index().rename(columns={"err": error}))
    table = agg.merge(labels, on=["problem", "solver", "params", "output_times", "resolution"], how="left")
    table = table.sort_values(["problem", "label", "resolution"], kind="stable").reset_index(drop=True)
    return table[cols]


@dataclass(frozen=True)
class Reach:
    """A method's CPU time to reach a tolerance on its work-precision curve.

    ``kind`` is ``"interpolated"`` (log-log between the runs at ``resolutions``), ``"coarsest"``
    (its coarsest run already reaches it: ``seconds`` is an upper bound) or ``"not reached"``
    (``seconds`` is NaN; ``best`` is its smallest error).
    """

    seconds: float
    kind: str
    resolutions: tuple[int, ...]
    best: float = math.nan

    @property
    def reached(self) -> bool:
        return self.kind != "not reached"

    def cell(self) -> str:
        """The table's text: ``0.0123 s (N 21-41)``, ``<= 0.002 s (N 11)`` or ``not reached``."""
        ns = "-".join(str(n) for n in self.resolutions)
        if self.kind == "interpolated":
            return f"{self.seconds:.3g} s (N {ns})"
        if self.kind == "coarsest":
            return f"≤ {self.seconds:.3g} s (N {ns})"
        return f"not reached (best {self.best:.2e})" if math.isfinite(self.best) else "not reached"


def time_to_reach(resolutions: Sequence[int], errors: Sequence[float], seconds: Sequence[float],
                  tolerance: float) -> Reach:
    """The CPU time at which a work-precision curve reaches ``tolerance``.

    The runs are taken in resolution order (coarse to fine); at the first run whose error is at
    most ``tolerance`` the time is interpolated between it and the run before it, linearly in
    ``log t`` against ``log e``:
    ``log t = log t_a + (log tol - log e_a) (log t_b - log t_a) / (log e_b - log e_a)``.
    Runs without a positive time or a finite error are left out. The times are taken as their running
    maximum in resolution order: a finer run measured faster than a coarser one (timing noise) does
    not make a tighter tolerance cheaper than a looser one.
    """
    n = np.asarray(resolutions)
    e = np.asarray(errors, dtype=float)
    t = np.asarray(seconds, dtype=float)
    order = np.argsort(n, kind="stable")
    n, e, t = n[order], e[order], t[order]
    keep = np.isfinite(e) & (e >= 0) & np.isfinite(t) & (t > 0)
    n, e, t = n[keep], e[keep], np.maximum.accumulate(t[keep]) if keep.any() else t[keep]
    if e.size == 0:
        return Reach(math.nan, "not reached", ())
    hit = np.flatnonzero(e <= tolerance)
    if hit.size == 0:
        return Reach(math.nan, "not reached", (), float(e.min()))
    j = int(hit[0])
    if j == 0:
        return Reach(float(t[0]), "coarsest", (int(n[0]),))
    ea, eb, ta, tb = e[j - 1], e[j], t[j - 1], t[j]
    if eb <= 0:  # an exact run: no logarithm to interpolate in
        return Reach(float(tb), "interpolated", (int(n[j - 1]), int(n[j])))
    w = (math.log(tolerance) - math.log(ea)) / (math.log(eb) - math.log(ea))
    return Reach(float(math.exp(math.log(ta) + w * (math.log(tb) - math.log(ta)))), "interpolated",
                 (int(n[j - 1]), int(n[j])))


@dataclass(frozen=True)
class Scale:
    """The size of a problem's solution that the tolerances are relative to, and how it was found."""

    value: float
    how: str


def solution_scale(values: pd.DataFrame, fields: Sequence[Mapping[str, np.ndarray]] = ()) -> Scale:
    """The range (max - min) of the exact solution over the output times: at the probes and lines
    (``values``, every value) and at the points of the given stored ``fields`` (from their 1st to
    their 99th percentile, so that the few points at a singular corner, where a truncated series
    overshoots, do not set the scale); where it is zero (a constant solution), ``max |exact|``;
    where nothing is known exactly, the range of the computed values. A range does not change with
    the temperature's offset (degC or K), so the tolerances mean the same in any units."""
    def gather(col: str, key: str) -> tuple[list[float], list[float], float]:
        lo, hi, top = [], [], 0.0
        v = pd.to_numeric(values[col], errors="coerce").to_numpy(float) if col in values else np.zeros(0)
        v = v[np.isfinite(v)]
        if v.size:
            lo.append(float(v.min()))
            hi.append(float(v.max()))
            top = float(np.abs(v).max())
        for f in fields:
            a = np.asarray(f.get(key, ()), dtype=float).ravel()
            a = a[np.isfinite(a)]
            if a.size:
                p1, p99 = np.percentile(a, [1.0, 99.0])
                lo.append(float(p1))
                hi.append(float(p99))
                top = max(top, float(np.percentile(np.abs(a), 99.0)))
        return lo, hi, top

    lo, hi, top = gather("exact", "exact")
    if lo:
        rng = max(hi) - min(lo)
        if rng > 1e-12 * max(1.0, top):
            return Scale(rng, "the range (max - min) of the exact solution (or the reference) over the output times")
        return Scale(top, "max |exact| (the exact solution is constant)")
    lo, hi, _ = gather("value", "values")
    if lo and max(hi) > min(lo):
        return Scale(max(hi) - min(lo), "the range (max - min) of the computed values (no exact solution)")
    return Scale(math.nan, "unknown (no values)")


def cost_table(wp: pd.DataFrame, scale: float, tolerances: Sequence[float] = TOLERANCES,
               error: str = ERROR) -> pd.DataFrame:
    """Per method and parameter set of one problem and per tolerance ``tol * scale``: the CPU time
    to reach it (:func:`time_to_reach`) and whether it is the cheapest of those that reach it at
    the same final time (errors at other final times are not compared).

    Columns ``label, solver, t_end, relative, tolerance, seconds, kind, resolutions, best, cell,
    cheapest``.
    """
    rows = []
    for label, g in wp.groupby("label", sort=False):
        t_end = _t_end(g["output_times"].iloc[0]) if "output_times" in g else math.nan
        for rel in tolerances:
            tol = rel * scale
            r = time_to_reach(g["resolution"].tolist(), g[error].tolist(), g["total_s"].tolist(), tol) \
                if math.isfinite(tol) else Reach(math.nan, "not reached", ())
            rows.append({"label": label, "solver": g["solver"].iloc[0], "t_end": t_end, "relative": rel, "tolerance": tol,
                         "seconds": r.seconds, "kind": r.kind, "resolutions": "-".join(map(str, r.resolutions)),
                         "best": r.best, "cell": r.cell()})
    table = pd.DataFrame(rows, columns=["label", "solver", "t_end", "relative", "tolerance", "seconds", "kind",
                                        "resolutions", "best", "cell"])
    table["cheapest"] = False
    for _key, g in table.groupby([table["t_end"].fillna(-1.0), "relative"]):
        reached = g[g["kind"] != "not reached"]
        if len(reached):
            table.loc[reached.index[reached["seconds"] == reached["seconds"].min()], "cheapest"] = True
    return table


def _t_end(output_times: Any) -> float:
    """The last output time of a run's ``output_times`` (JSON), NaN where unknown."""
    try:
        times = json.loads(output_times) if isinstance(output_times, str) and output_times else []
    except ValueError:
        times = []
    return float(times[-1]) if times else math.nan


def finest_common(wp: pd.DataFrame, error: str = ERROR) -> tuple[int | None, pd.DataFrame]:
    """The finest resolution at which every method and parameter set of a problem has a result,
    and those results (None and the finest of each where they share none)."""
    if wp.empty:
        return None, wp
    sets = [set(g["resolution"]) for _, g in wp.groupby("label", sort=False)]
    common = set.intersection(*sets)
    if common:
        n = max(common)
        return int(n), wp[wp["resolution"] == n]
    return None, wp.sort_values("resolution").groupby("label", sort=False).tail(1)


def _tol_name(rel: float) -> str:
    return f"{rel:.0e}".replace("e-0", "e-")


# -- the report ------------------------------------------------------------------------------
def write_report(
    out: str | Path,
    runs: pd.DataFrame,
    values: pd.DataFrame,
    *,
    title: str = "heatbench results",
    published: pd.DataFrame | None = None,
    store: Any = None,
    problem_order: Sequence[str] | None = None,
    intro: str = "",
    figures: bool = True,
    filename: str = "report.md",
    html: bool = True,
    drawings: plots.Drawings | None = None,
) -> Path:
    """Write ``runs.csv``, ``values.csv``, ``convergence.csv``, ``cost.csv``, ``report.md``, its page
    ``report.html`` (the same name with ``.html``; ``html=False``: none) and figures into ``out``.

    With ``drawings`` (a :class:`~comparison.plots.Drawings` of the caller's), the figures are left
    drawing and the page is written by ``drawings.wait()``, which the caller calls (so that it can
    go on with other work, e.g. a study's own report, while they are drawn)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    own = drawings is None
    pictures_to = drawings if drawings is not None else plots.Drawings()  # the drawing processes start now
    runs = runs.copy()
    runs["label"] = run_labels(runs) if not runs.empty else pd.Series(dtype=object)
    order = list(problem_order or []) + [p for p in runs["problem"].unique() if p not in (problem_order or [])]
    runs["_p"] = runs["problem"].map({p: i for i, p in enumerate(order)})
    # a total order, so that the files do not depend on the order the runs finished in
    runs = runs.sort_values(["_p", "solver", "label", "resolution", "output_times", "run_id"], kind="stable",
                            na_position="first").drop(columns="_p")
    runs.drop(columns=["label"]).to_csv(out / "runs.csv", index=False)
    values = values.merge(runs[["run_id", "problem", "solver", "label", "resolution", "status"]], on="run_id", how="left")
    values = values.sort_values(["problem", "solver", "label", "resolution", "run_id", "t", "kind", "probe", "s"],
                                kind="stable", na_position="first")
    values.drop(columns=["problem", "solver", "label", "resolution", "status"]).to_csv(out / "values.csv", index=False)
    conv = convergence_table(runs)
    conv.to_csv(out / "convergence.csv", index=False)
    temporal = _temporal(runs, values)
    problems = [p for p in order if not runs[runs["problem"] == p].empty]
    norms = _norms(problems, conv)
    sections = {}
    costs = []
    pictures: dict[str, list[Block]] = {}  # each problem's figures, drawn while the rest is written
    for problem in problems:
        pr = runs[runs["problem"] == problem]
        pv = values[values["problem"] == problem]
        error = norms.get(problem, ERROR)
        pw = work_precision_table(pr, error)
        scale = solution_scale(pv[pv["status"] == "ok"], _finest_fields(pr, store))
        pictures[problem] = _figures(out, problem, pr, pv, pw, scale, error, store, pictures_to) if figures else []
        cost = cost_table(pw, scale.value, error=error)
        if not cost.empty:
            costs.append(cost.assign(problem=problem, scale=scale.value, norm=_words(error)))
        sections[problem] = (pr, pv, pw, scale, cost, error)
    cost_all = pd.concat(costs, ignore_index=True) if costs else pd.DataFrame()
    cost_all.drop(columns=["cell"], errors="ignore").to_csv(out / "cost.csv", index=False)

    blocks: list[Block] = [Heading(1, title)]
    if intro:
        blocks.append(Text(intro))
    blocks += _summary(runs, conv, temporal, sections)
    for problem, (pr, pv, pw, scale, cost, error) in sections.items():
        pc = conv[conv["problem"] == problem] if not conv.empty else conv
        pt = temporal[temporal["problem"] == problem] if temporal is not None and "problem" in temporal else None
        blocks += _problem_section(problem, pr, pv, pc, pt, pw, scale, cost, error, published, pictures[problem])
    blocks += _machine_section(runs)
    path = out / filename
    path.write_text(markdown(blocks))
    if html:  # the page holds the PNGs: written once they are drawn
        pictures_to.after(lambda: write_html(path.with_suffix(".html"), title, blocks))
    if own:
        pictures_to.wait()
    return path


def _temporal(runs: pd.DataFrame, values: pd.DataFrame | None = None) -> pd.DataFrame | None:
    """``comparison.convergence.temporal_table(runs, values=values)`` where that module has one
    (temporal orders of dt sweeps, measured against the sweep's smallest step so the spatial error
    cancels), else None."""
    fn = getattr(convergence, "temporal_table", None)
    if fn is None or runs.empty:
        return None
    try:
        table = fn(runs, values=values[values["status"] == "ok"] if values is not None else None)
    except Exception as exc:  # shown in each problem's temporal section: no report lost
        return pd.DataFrame({"problem": list(runs["problem"].unique()), "error": f"{type(exc).__name__}: {exc}"})
    return table if isinstance(table, pd.DataFrame) and not table.empty else None


def _norms(problems: Sequence[str], conv: pd.DataFrame) -> dict[str, str]:
    """The error column per problem: the one its convergence table fitted (column ``norm``: ``max``
    or ``L2``), else ``comparison.convergence.problem_norms``'s (where that module has it: L2 where a
    singular point dominates the max error), else :data:`ERROR`."""
    columns = {"max": "max_error", "L2": "l2_error"}
    fitted: dict[str, str] = {}
    if not conv.empty and "norm" in conv:
        for p, g in conv.groupby("problem", sort=False):
            names = {columns.get(str(n)) for n in g["norm"].dropna()} - {None}
            if len(names) == 1:
                fitted[str(p)] = str(names.pop())
    fn = getattr(convergence, "problem_norms", None)
    rest = [p for p in problems if p not in fitted]
    found = fn(rest) if fn is not None and rest else {}
    out = {}
    for p in problems:
        v = fitted.get(p) or found.get(p) or ERROR
        v = v[0] if isinstance(v, (tuple, list)) else v  # (column, order it can reach) or the column
        out[p] = str(v) if str(v) in columns.values() else ERROR
    return out


def _words(error: str) -> str:
    """``max_error`` -> ``max error``, ``l2_error`` -> ``L2 error``."""
    return {"max_error": "max error", "l2_error": "L2 error"}.get(error, error.replace("_", " "))


def _finest_fields(runs: pd.DataFrame, store: Any) -> list[dict[str, np.ndarray]]:
    """The stored fields of the finest ok run of a problem (none without a store)."""
    if store is None:
        return []
    ok = runs[runs["status"] == "ok"]
    if ok.empty:
        return []
    run = ok.sort_values(["resolution", "run_id"]).iloc[-1]
    f = _fields(store, run["run_id"])
    return [f] if f is not None else []


def _fields(store: Any, run_id: str) -> dict[str, np.ndarray] | None:
    try:
        return store.fields(run_id)
    except Exception:  # an unreadable field: the figure is left out
        return None


# -- the summary ------------------------------------------------------------------------------
def _summary(runs: pd.DataFrame, conv: pd.DataFrame, temporal: pd.DataFrame | None,
             sections: Mapping[str, tuple]) -> list[Block]:
    counts = runs["status"].value_counts()
    parts = ", ".join(f"{int(counts[s])} {s}" for s in STATUSES if s in counts) or "none"
    blocks: list[Block] = [Heading(2, "Summary"), Text(f"{len(runs)} runs: {parts}.")]
    timed = runs[(runs["status"] == "ok") & runs["total_s"].notna()]
    if len(timed):
        reps = pd.to_numeric(timed["repeats"], errors="coerce").fillna(1).astype(int) if "repeats" in timed else \
            pd.Series(1, index=timed.index)
        warm = "warmup_s" in timed and bool(pd.to_numeric(timed["warmup_s"], errors="coerce").notna().any())
        text = ("CPU times are wall-clock seconds of set-up + solve, measured by the harness"
                + ((", one timed run each" if reps.max() == 1 else f", the median of {reps.min()} timed repeats")
                   if reps.min() == reps.max() else f", the median of {reps.min()} to {reps.max()} timed repeats")
                + (" after an untimed warm-up of each solver in its process (first-call costs, compile time "
                   "apart in `jit_s`)" if warm else "") + "; `runs.csv` holds each run's range.")
        blocks.append(Text(text))
    rows = []
    for problem, (_pr, _pv, pw, _scale, cost, error) in sections.items():
        # one row per final time: errors at other final times are not compared
        ends = pw["output_times"].map(_t_end) if not pw.empty else pd.Series(dtype=float)
        for t_end in sorted(set(ends.fillna(-1.0))) or [-1.0]:
            part = pw[ends.fillna(-1.0) == t_end] if not pw.empty else pw
            n, at = finest_common(part)
            best = "—"
            if not at.empty:
                b = at.loc[at[error].astype(float).idxmin()]
                best = f"{b['label']}: {_words(error)} {fmt(b[error], 'e')}" + (
                    f" at N = {n}" if n is not None else f" at N = {int(b['resolution'])} (no N common to all)")
            mine = cost[cost["t_end"].fillna(-1.0) == t_end] if not cost.empty else cost
            cheap = []
            for rel in TOLERANCES:
                c = mine[(mine["relative"] == rel) & mine["cheapest"]] if not mine.empty else mine
                cheap.append(", ".join(f"{r.label}: {r.seconds:.3g} s" for r in c.itertuples()) if len(c) else
                             ("none reached" if not mine.empty else "—"))
            name = problem if len(set(ends.fillna(-1.0))) <= 1 or t_end < 0 else f"{problem} (to t = {t_end:g})"
            rows.append([name, best, *cheap])
    if rows:
        blocks += [Text("Per problem: the smallest error at the final time (max error, or L2 where a singular point "
                        "dominates the max error) at the finest resolution every method ran, and the method that "
                        "reaches each tolerance (relative to the solution's scale, see each problem's cost table) in "
                        "the least CPU time."),
                   _table(["problem", "most accurate", *(f"cheapest to {_tol_name(t)}" for t in TOLERANCES)], rows)]
    if not conv.empty and "verdict" in conv:
        verdicts = conv["verdict"].value_counts()
        blocks.append(Text("Convergence verdicts (observed order of the error at the final time against each "
                           "method's expected order): " + ", ".join(f"{int(v)} {k}" for k, v in verdicts.items()) + "."))
    if temporal is not None and "verdict" in temporal:
        verdicts = temporal["verdict"].value_counts()
        blocks.append(Text("Temporal-order verdicts: " + ", ".join(f"{int(v)} {k}" for k, v in verdicts.items()) + "."))
    bad = runs[~runs["status"].isin(["ok"])]
    if not bad.empty:
        rows = [[r.problem, r.label, fmt(r.resolution), r.status, fmt(r.message)] for r in bad.itertuples()]
        blocks += [Text("Runs that did not finish with `ok`:"),
                   _table(["problem", "solver", "N", "status", "reason"], rows)]
    return blocks


# -- one problem ------------------------------------------------------------------------------
def _problem_section(problem: str, runs: pd.DataFrame, values: pd.DataFrame, conv: pd.DataFrame,
                     temporal: pd.DataFrame | None, wp: pd.DataFrame, scale: Scale, cost: pd.DataFrame, error: str,
                     published: pd.DataFrame | None, pictures: Sequence[Block]) -> list[Block]:
    """One problem's section, its figures' blocks (:func:`_figures`) last."""
    truth = runs["truth"].dropna()
    blocks: list[Block] = [Heading(2, problem)]
    if len(truth):
        blocks.append(Text(f"Errors are measured against: {truth.iloc[0]}."))
    blocks += _error_table(runs)
    pub = published[published["case"] == problem] if published is not None else None
    blocks += _probe_tables(values, pub, runs)
    if not conv.empty:
        blocks += _orders(conv)
    if temporal is not None and not temporal.empty:
        blocks += [Heading(3, "Temporal order (a dt sweep at a fixed resolution)"),
                   _generic_table(temporal, {"label": "solver", "resolution": "N", "dts": "dt", "errors": "errors",
                                             "measured": "measured", "expected": "expected", "alpha": "alpha",
                                             "C": "C", "pairwise": "pairwise", "verdict": "verdict"},
                                  hide=("problem", "params", "solver"), kinds={"alpha": "f2", "expected": "g"})]
    if not cost.empty:
        blocks += _cost_section(cost, scale, error)
    if pub is not None and (pub["quantity"] == "cpu_time").any():
        blocks += _published_cpu(pub[pub["quantity"] == "cpu_time"], runs)
    return blocks + list(pictures)


def _error_table(runs: pd.DataFrame) -> list[Block]:
    def spread(r: Any) -> str:
        lo, hi = getattr(r, "total_s_min", None), getattr(r, "total_s_max", None)
        return f"{fmt(lo, 't')}–{fmt(hi, 't')}" if lo is not None and hi is not None and lo == lo and hi == hi else "—"

    ends = runs["output_times"].map(_t_end) if "output_times" in runs else pd.Series(math.nan, index=runs.index)
    several = ends.nunique() > 1  # runs to other final times: the final time is a column
    rows = [[r.label, fmt(r.resolution), *([fmt(end)] if several else []), r.status, fmt(r.n_points),
             fmt(r.max_error, "e"), fmt(r.l2_error, "e"), fmt(r.setup_s, "t"), fmt(r.solve_s, "t"), fmt(r.jit_s, "t"),
             fmt(r.total_s, "t"), spread(r), fmt(getattr(r, "repeats", None)), fmt(r.steps)]
            for r, end in zip(runs.itertuples(), ends)]
    return [Heading(3, "Error norms at the final time and CPU times"),
            _table(["solver", "N", *(["final t"] if several else []), "status", "points", "max error", "L2 error",
                    "set-up (s)", "solve (s)", "JIT (s)", "total (s)", "total: range (s)", "repeats", "steps"], rows)]


def _probe_tables(values: pd.DataFrame, pub: pd.DataFrame | None, runs: pd.DataFrame) -> list[Block]:
    """Per probe, every run's value and error at every output time (a run per row: runs of one label
    to other final times are told apart by them)."""
    blocks: list[Block] = []
    pv = values[(values["kind"] == "probe") & (values["status"] == "ok")]
    ends = runs.set_index("run_id")["output_times"].map(_t_end) if "output_times" in runs else pd.Series(dtype=float)
    several = ends.groupby(runs.set_index("run_id")["label"]).nunique().gt(1) if len(ends) else pd.Series(dtype=bool)
    for probe, g in pv.groupby("probe", sort=False):
        times = sorted(g["t"].unique())
        header = ["solver", "N"] + [f"t = {t:g}" for t in times]
        exact = g.groupby("t")["exact"].first()
        body, ebody = [], []
        for (label, n, run_id), h in g.groupby(["label", "resolution", "run_id"], sort=False):
            by_t = h.groupby("t")[["value", "abs_error"]].first()
            name = f"{label}, to t = {ends[run_id]:g}" if bool(several.get(label, False)) else label
            body.append([name, fmt(n)] + [fmt(by_t["value"].get(t)) for t in times])
            ebody.append([name, fmt(n)] + [fmt(by_t["abs_error"].get(t), "e") for t in times])
        body += _published_rows(pub, probe, "value", times)
        ebody += _published_rows(pub, probe, "abs_error", times, "e")
        if exact.notna().any():
            body.append(["exact / reference", ""] + [fmt(exact.get(t)) for t in times])
        blocks += [Heading(3, f"Temperature at probe `{probe}`"), _table(header, body)]
        if exact.notna().any():
            blocks += [Heading(3, f"Absolute error at probe `{probe}`"), _table(header, ebody)]
    return blocks


#: The convergence table's columns as the report names them; any other column is shown under its own name.
_CONV_NAMES = {"label": "solver", "resolutions": "N", "expected": "expected", "alpha": "alpha (least squares)",
               "C": "C", "pairwise": "pairwise", "verdict": "verdict"}


def _generic_table(table: pd.DataFrame, names: Mapping[str, str] | None = None, hide: Sequence[str] = (),
                   kinds: Mapping[str, str] | None = None) -> Table:
    """Every column of ``table`` but ``hide``: the named ones first, in ``names`` order, then the others."""
    names = dict(names or {})
    cols = [c for c in names if c in table] + [c for c in table.columns if c not in names and c not in hide]
    kinds = dict(kinds or {})
    rows = [[fmt(v, kinds.get(c, "t" if isinstance(v, (float, np.floating)) else "g")) for c, v in zip(cols, row)]
            for row in table[cols].itertuples(index=False)]
    return _table([names.get(c, c.replace("_", " ")) for c in cols], rows)


def _orders(conv: pd.DataFrame) -> list[Block]:
    table = _generic_table(conv, _CONV_NAMES, hide=("problem", "solver", "params"),
                           kinds={"alpha": "f2", "C": "t", "expected": "g"})
    norms = set(conv["norm"].dropna()) if "norm" in conv else {"max"}
    what = f"the {norms.pop()} error" if len(norms) == 1 else "the error (norm per row)"
    return [Heading(3, f"Observed order of {what} (e = C dx^alpha)"), table, Text(f"Verdicts: {metrics.VERDICTS}.")]


def _cost_section(cost: pd.DataFrame, scale: Scale, error: str) -> list[Block]:
    rels = list(dict.fromkeys(cost["relative"]))
    rows = []
    for label, g in cost.groupby("label", sort=False):
        cells = []
        for rel in rels:
            r = g[g["relative"] == rel].iloc[0]
            cells.append(f"**{r['cell']} (cheapest)**" if r["cheapest"] else r["cell"])
        rows.append([label, *cells])
    header = ["solver", *(f"{_tol_name(rel)} × S = {rel * scale.value:.3g}" for rel in rels)]
    return [Heading(3, "Cost to reach a tolerance"),
            Text(f"CPU time (set-up + solve) at which each method's {_words(error)} at the final time reaches "
                 f"a tolerance relative to the solution's scale S = {scale.value:.4g}, {scale.how} (at the probes "
                 "and lines, and at the finest run's points from their 1st to 99th percentile). Interpolated "
                 "log-log between the two runs, in resolution order, whose errors bracket the tolerance; ≤: the "
                 "coarsest run already reaches it; not reached: no run made does. The cheapest at each tolerance "
                 "(among the runs to the same final time) is in bold."),
            _table(header, rows)]


def _published_cpu(cpu: pd.DataFrame, runs: pd.DataFrame) -> list[Block]:
    """Published CPU times beside ours (set-up + solve) at the same N."""
    rows = []
    for method, g in cpu.groupby("method", sort=False):
        for n, h in g.groupby("N"):
            ours = runs[runs["solver"].isin(standing_for(h.iloc[0])) & (runs["resolution"] == n) & (runs["status"] == "ok")]
            mine = ", ".join(f"{r.label}: {r.total_s:.3g}" for r in ours.itertuples()) or "—"
            note = h["note"].dropna() if "note" in h else pd.Series(dtype=object)
            rows.append([method, int(n), fmt(float(h["value"].iloc[0])), mine, fmt(note.iloc[0]) if len(note) else "—"])
    return [Heading(3, "Published CPU time beside ours (seconds)"),
            _table(["published method", "N", "published (s)", "ours: set-up + solve (s)", "note"], rows)]


def standing_for(row: pd.Series) -> tuple[str, ...]:
    """The solvers a published row stands for: its ``solvers`` (space-separated), else its ``method``."""
    solvers = row.get("solvers")
    if isinstance(solvers, str) and solvers.strip():
        return tuple(solvers.split())
    return (str(row["method"]),)


def _published_rows(pub: pd.DataFrame | None, probe: str, what: str, times: Sequence[float], kind: str = "g") -> list:
    if pub is None or pub.empty:
        return []
    rows = []
    for (method, n), g in pub.groupby(["method", "N"], sort=False):
        picked = g[g["quantity"].map(lambda q: _published_probe(q) == (what, probe))]
        if picked.empty:
            continue
        by_t = {round(float(t), 12): float(v) for t, v in zip(picked["t"], picked["value"])}
        note = picked["note"].dropna()
        label = f"published: {method}" + (f" ({note.iloc[0]})" if len(note) else "")
        rows.append([label, str(int(n))] + [fmt(by_t.get(round(float(t), 12)), kind) for t in times])
    return rows


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s)


# -- figures ----------------------------------------------------------------------------------
def _hover(error: str) -> tuple[tuple[str, str], ...]:
    return (("solver", "solver"), ("label", "label"), ("N", "resolution"), ("dx", "dx"), ("parameters", "_params"),
            (_words(error), error), ("CPU time (s)", "total_s"), ("set-up (s)", "setup_s"),
            ("solve (s)", "solve_s"), ("repeats", "repeats"), ("seeds", "seeds"))


def _params_text(params: str) -> str:
    d = parse_params(params)
    items = [f"{k}={v}" for k, v in sorted(d.items())]
    return ", ".join(items) or "defaults"


def _curves(wp: pd.DataFrame, x: str, y: str) -> list[Curve]:
    st = plots.styles(list(zip(wp["label"], wp["solver"])))
    out = []
    table = wp.assign(_params=[_params_text(p) for p in wp["params"]])
    for label, g in table[(table[x] > 0) & (table[y] > 0)].groupby("label", sort=False):
        g = g.sort_values("resolution")
        s = st[label]
        out.append(Curve(str(label), tuple(map(float, g[x])), tuple(map(float, g[y])), s["color"],
                         dash=_DASH.get(s["ls"], "solid"), symbol=_SYMBOL.get(s["marker"], "circle"),
                         hover=frame_hover(g, _hover(y))))
    return out


_DASH = {"-": "solid", "--": "dash", "-.": "dashdot", ":": "dot"}
_SYMBOL = {"o": "circle", "s": "square", "D": "diamond", "^": "triangle-up", "v": "triangle-down", "<": "triangle-left",
           ">": "triangle-right", "p": "pentagon", "h": "hexagon", "*": "star", "X": "x"}


def _figures(out: Path, problem: str, runs: pd.DataFrame, values: pd.DataFrame, wp: pd.DataFrame, scale: Scale,
             error: str, store: Any, drawings: plots.Drawings) -> list[Block]:
    """A problem's figures, handed to ``drawings``, and their blocks."""
    blocks: list[Block] = []
    ok = runs[runs["status"] == "ok"]
    if ok.empty:
        return blocks
    multi = wp.groupby("label")["resolution"].nunique()
    conv = wp[wp["label"].isin(multi[multi > 1].index)]
    if not conv.empty:
        seeds = seed_medians(ok.assign(output_times=ok["output_times"].fillna("")), error, by=("output_times",))
        seeds = seeds[seeds["label"].isin(conv["label"])]
        name = f"{_slug(problem)}_convergence.png"
        drawings.submit(plots.convergence_figure, problem, seeds, out / name, error)
        plot = loglog_plot(_curves(conv, "dx", error), f"{problem}: convergence", "spacing dx",
                           f"{_words(error)} at the final time")
        blocks.append(Figure(out / name, f"{problem} convergence", plot))
    if not wp.empty and (wp["total_s"] > 0).any():
        tols = {f"{_tol_name(r)} S": r * scale.value for r in TOLERANCES} if math.isfinite(scale.value) else {}
        name = f"{_slug(problem)}_work_precision.png"
        drawings.submit(plots.work_precision_figure, problem, wp, out / name, error, tolerances=tols)
        plot = loglog_plot(_curves(wp, "total_s", error), f"{problem}: work-precision",
                           "CPU time: set-up + solve (s)", f"{_words(error)} at the final time", hlines=tols)
        blocks.append(Figure(out / name, f"{problem} work-precision", plot))
    finest = ok.sort_values(["resolution", "run_id"]).groupby("label", sort=False).tail(1)
    finest = finest.sort_values(["solver", "label"], kind="stable")
    lv = values[(values["kind"] == "line") & values["run_id"].isin(finest["run_id"])]
    for line, g in lv.groupby("probe", sort=False):
        name = f"{_slug(problem)}_profile_{_slug(line)}.png"
        drawings.submit(plots.profile_figure, problem, line,
                        g.assign(label=g["label"] + " N=" + g["resolution"].astype(str)), out / name)
        blocks.append(Figure(out / name, f"{problem} along {line}"))
    if store is not None:
        blocks += _error_maps(out, problem, finest, store, drawings)
    return blocks


def _error_maps(out: Path, problem: str, finest: pd.DataFrame, store: Any, drawings: plots.Drawings) -> list[Block]:
    """The error at the final time on each method's own points: a map in 2D, a curve in 1D."""
    maps = []
    for r in finest.itertuples():
        f = _fields(store, r.run_id)
        if f is None or "exact" not in f or "points" not in f:
            continue
        p = np.asarray(f["points"], dtype=float)
        err = np.asarray(f["values"], dtype=float)[-1] - np.asarray(f["exact"], dtype=float)[-1]
        if np.isfinite(err).any():
            maps.append((r, p, err))
    if not maps:
        return []
    dim = maps[0][1].shape[0]
    t_end = float(np.asarray(_fields(store, maps[0][0].run_id)["times"])[-1])  # type: ignore[index]
    total = len(maps)
    maps = _chosen(maps)
    note = [] if total == len(maps) else [Text(f"({len(maps)} of the {total} runs at the finest resolution: each "
                                               "solver's first, then the next in order.)")]
    if dim == 1:
        curves = pd.concat([pd.DataFrame({"label": f"{r.label} N={r.resolution}", "solver": r.solver, "x": p[0],
                                          "error": err}) for r, p, err in maps], ignore_index=True)
        name = f"{_slug(problem)}_errors.png"
        drawings.submit(plots.error_profile_figure, problem, curves, out / name, title=f"{problem}: error at t = {t_end:g}")
        return [Figure(out / name, f"{problem}: error at t = {t_end:g} on each method's points"), *note]
    if dim != 2:
        return [Text(f"(No error maps: {dim}D fields.)")]
    from .fields import Panel, contour_figure, triangulate

    inside = _inside(problem, maps)
    panels = []
    for r, p, err in maps:
        tri = triangulate(p, inside=inside) if inside is not None else \
            triangulate(p, max_circumradius=2.0 * float(r.dx))
        panels.append(Panel(p, err, f"{r.label} N={r.resolution}\nmax |e| = {np.nanmax(np.abs(err)):.2e}",
                            "T_h - T", symmetric=True, levels=0, robust=True, triangles=tri))
    name = f"{_slug(problem)}_error_maps.png"
    drawings.submit(contour_figure, panels, out / name, ncols=min(3, len(panels)),
                    title=f"{problem}: error at t = {t_end:g}", backend="matplotlib", axis_unit="")
    how = "the domain's own test" if inside is not None else "an alpha shape of radius 2 dx"
    return [Figure(out / name, f"{problem}: error at t = {t_end:g} on each method's own points (triangles outside "
                               f"the domain dropped by {how}; colours clipped at the 99th percentile)"), *note]


def _chosen(maps: list) -> list:
    """At most :data:`MAX_MAPS` of ``maps`` (rows with a ``solver``), in their order: each solver's
    first, then the others in order (a study of many seeds or parameters still shows every method)."""
    if len(maps) <= MAX_MAPS:
        return maps
    firsts = list({m[0].solver: k for k, m in reversed(list(enumerate(maps)))}.values())
    rest = [k for k in range(len(maps)) if k not in set(firsts)]
    keep = sorted((sorted(firsts) + rest)[:MAX_MAPS])
    return [maps[k] for k in keep]


def _inside(problem: str, maps: list) -> Any:
    """The registered problem's ``domain.contains``, when its spacing matches the runs' (else None)."""
    from .registry import get_problem

    try:
        domain = get_problem(problem).domain
    except Exception:  # a problem of a study file or a Python object: not registered
        return None
    r = maps[0][0]
    if not math.isclose(domain.spacing(int(r.resolution)), float(r.dx), rel_tol=1e-9):
        return None
    return lambda x: domain.contains(x, tol=1e-9 * max(domain.lengths))


def _machine_section(runs: pd.DataFrame) -> list[Block]:
    versions = runs["versions"].dropna()
    v = json.loads(versions.iloc[0]) if len(versions) else {}
    threads = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    lines = [f"- {platform.system()} {platform.machine()}, {os.cpu_count()} cores",
             "- " + ", ".join(f"{k} {val}" for k, val in sorted(v.items())),
             "- thread settings: " + ", ".join(f"{k}={val or 'unset'}" for k, val in threads.items())]
    at_once = concurrency_counts(runs)
    if at_once:
        lines.append("- runs at once: " + ", ".join(f"{k} ({n} runs)" for k, n in at_once.items())
                     + (". With more than one, each run had a core and one thread of its own and shared the memory "
                        "bandwidth with the others, which slows memory-bound solves (large LU and multigrid solves, "
                        "wide particle stencils) more than the others; `--executor serial` times each run alone."
                        if max(at_once) > 1 else " (each run alone)."))
    return [Heading(2, "Machine and versions"), Text("\n".join(lines))]


def concurrency_counts(runs: pd.DataFrame) -> dict[int, int]:
    """How many runs ran how many at once (``concurrent_runs``; runs stored before it existed are left out)."""
    if "concurrent_runs" not in runs:
        return {}
    c = pd.to_numeric(runs["concurrent_runs"], errors="coerce").dropna().astype(int)
    return {int(k): int(n) for k, n in c.value_counts().sort_index().items()}
