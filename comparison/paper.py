"""The report of the Jiang et al. (2011) reproduction: every table and figure, ours beside the paper's.

Named by ``cases/studies/jiang2011.toml`` (``report = "comparison.paper:write"``) and
called after the generic per-problem report (``all-runs.md``) as
``write(out, study, spec) -> out / "report.md"``.

Everything is computed from the data of the study — ``study.runs``, ``study.values`` and
the stored fields (``study.store.fields(run_id)``) — and the published tables
(``spec.published``), so it works for whichever solvers ran: a solver that is missing or
failed appears in each table cell as its run's status. Runs are found by their problem,
solver, resolution, parameters and output times, not by the study group, so
``heatbench report DIR`` rewrites the same files for a quick or a full study.

Files written (beside ``report.md``): one CSV per table (``table1.csv``,
``table1_fit.csv``, ``table2.csv``, ``table2_all.csv``, ``table3.csv``, ``fig7_steady.csv``,
``convergence_all.csv``, ``checks.csv``), the PNG figures, and ``fields/*.vtu`` (the 2D
fields of every method at the paper's resolution, every output time as a point array).
Apart from the timing columns (Table 3, ``total_s``) and the work-precision figures,
the files do not change from one run to the next: rows are sorted, numbers formatted with
fixed precision, and figures carry no dates.
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import metrics, plots
from .report import fmt, md_table, parse_params

# -- what the paper and the method spec say -------------------------------------------------
#: Paper method name -> our solvers standing for it (first: the one the summary checks).
PAPER_METHODS: dict[str, tuple[str, ...]] = {"fo-ssph": ("fo-ssph",), "efg": ("efg",),
                                              "fem": ("fem-dolfinx", "fem-skfem")}
PAPER_NAMES = {"fo-ssph": "FO-SSPH", "efg": "EFG", "fem": "FEM"}
#: Solvers in the order of every table (others follow alphabetically).
ORDER = ("fo-ssph", "sph", "sph-brookshaw", "cspm", "msph", "fem-dolfinx", "fem-skfem", "efg")
#: Spec 4.1: least-squares fit of the paper's Table 1, t -> (alpha, C), to check our fit code.
SPEC_TABLE1_FIT = {0.02: (1.64, 0.64), 0.05: (2.97, 11.2), 0.1: (1.34, 0.047), 0.5: (1.61, 0.019)}
#: Spec 4.3: the exact centre temperature of the plate (alpha = 1).
SPEC_PLATE_EXACT = {0.001: 5.7e-14, 0.01: 0.32543, 0.05: 80.70696, 0.1: 154.97233, 0.5: 199.98323, 10.0: 200.0}
#: Spec 4.1: exact slab values at x = 0.5.
SPEC_SLAB_EXACT = {0.02: 0.0124193307, 0.05: 0.1138441966, 0.1: 0.2627562698, 0.5: 0.4954215049}
#: Spec 5.2: exact values of the mixed cases (case 1 at the centre, case 2 at (0.5, 1)).
SPEC_MIXED = {("mixed-2d-dirichlet", "center"): {0.01: -0.99674571, 0.05: -0.19293044, 0.1: 0.54972330},
              ("mixed-2d-neumann", "top-center"): {0.01: -0.99837219, 0.05: -0.53978730, 0.1: 0.09913302}}
#: Spec 4.4: closed-form steady values at x = 0.25, 0.5, 0.75.
SPEC_STEADY = {"nonlinear-1d-a": (0.16282, 0.36020, 0.61671), "nonlinear-1d-b": (0.37199, 0.63240, 0.83394),
               "nonlinear-1d-c": (0.31945, 0.64780, 0.85567)}
NONLINEAR = ("nonlinear-1d-a", "nonlinear-1d-b", "nonlinear-1d-c")
SHAPES = {"nonlinear-1d-a": "concave (below T = x)", "nonlinear-1d-b": "bulging (above T = x)",
          "nonlinear-1d-c": "bulging, inflection at T = 1/3"}
#: Line styles for successive output times (Figs. 2, 3, 6).
TIME_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1)))
PAPER_N = {"slab-1d": 21, "mixed-2d-dirichlet": 51, "mixed-2d-neumann": 51, "plate": 81,
           "nonlinear-1d-a": 41, "nonlinear-1d-b": 41, "nonlinear-1d-c": 41}


# -- tolerances of the checks (stated in the summary; the test holds the report to them) ------
@dataclass(frozen=True)
class Tolerances:
    """How close ours must be for a check to count as reproduced."""

    plate_paper: float  # |ours - paper| of FO-SSPH and EFG at the centre, degC, t <= 0.5
    plate_exact: float  # |ours - exact| at the centre, degC, every method meeting its order
    steady_paper: float  # |ours - paper| at t = 10, degC (FO-SSPH, EFG)
    steady_transient: float  # |T(10) - T(5)|, degC
    fit_alpha: float  # our fit of the paper's Table 1 against the spec's alpha
    fit_C_rel: float  # ... and relative C
    exact_abs: float  # our exact solutions against the spec's printed digits
    nonlinear_steady: float  # FO-SSPH at t = 2 against the closed-form steady state
    mixed_line: float  # max |FO-SSPH - exact| on the paper's profile lines


FULL = Tolerances(plate_paper=0.1, plate_exact=0.2, steady_paper=0.05, steady_transient=1e-6,
                  fit_alpha=0.01, fit_C_rel=0.02, exact_abs=1e-5, nonlinear_steady=2e-3, mixed_line=0.02)
#: The quick study runs at N = 11 and 21, not the paper's 81: the comparisons with the
#: paper's 81 x 81 values hold only to what a 21 x 21 discretisation gives.
QUICK = Tolerances(plate_paper=3.0, plate_exact=3.0, steady_paper=0.5, steady_transient=1e-6,
                   fit_alpha=0.01, fit_C_rel=0.02, exact_abs=1e-5, nonlinear_steady=2e-2, mixed_line=0.1)


@dataclass
class Check:
    """One number of the paper (or of the spec) against ours."""

    section: str
    what: str
    ours: float
    reference: float
    tolerance: float
    relative: bool = False
    expected: bool = True  # whether the spec expects it to reproduce
    why: str = ""  # why not, with the spec's reference
    short: str = ""  # how the summary names it in a list of failures

    @property
    def difference(self) -> float:
        d = abs(self.ours - self.reference)
        return d / abs(self.reference) if self.relative and self.reference else d

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.difference) and self.difference <= self.tolerance)


# -- the data ------------------------------------------------------------------------------
class Data:
    """The runs and values of a study, indexed for the tables."""

    def __init__(self, study: Any) -> None:
        runs = study.runs.copy()
        runs = runs.drop_duplicates("run_id").reset_index(drop=True)
        runs["p"] = [parse_params(p) for p in runs["params"]]
        values = study.values.copy()
        times = values[values["kind"] == "probe"].groupby("run_id")["t"].apply(lambda s: tuple(sorted(set(s))))
        runs["times"] = runs["run_id"].map(times)
        runs["times"] = [t if isinstance(t, tuple) else () for t in runs["times"]]
        runs["t_final"] = [t[-1] if t else math.nan for t in runs["times"]]
        runs["_o"] = [_order_key(s) for s in runs["solver"]]
        runs = runs.sort_values(["problem", "_o", "solver", "params", "resolution"], kind="stable")
        self.runs = runs.drop(columns="_o").reset_index(drop=True)
        self.values = values
        self.store = study.store
        self._probe = values[values["kind"] == "probe"].set_index(["run_id", "probe", "t"]).sort_index()
        lines = values[values["kind"] == "line"]
        self._lines = {k: g.sort_values(["t", "s"]) for k, g in lines.groupby(["run_id", "probe"], sort=False)}
        self._by_problem = {p: g for p, g in self.runs.groupby("problem", sort=False)}
        self._fields: dict[str, Any] = {}

    # runs ---------------------------------------------------------------------------------
    def select(self, problem: str, solver: str | None = None, resolution: int | None = None,
               where: Callable[[Mapping[str, Any]], bool] | None = None, has_time: float | None = None,
               times: tuple[float, ...] | None = None) -> pd.DataFrame:
        r = self._by_problem.get(problem, self.runs.iloc[:0])
        if solver is not None:
            r = r[r["solver"] == solver]
        if resolution is not None:
            r = r[r["resolution"] == resolution]
        if where is not None:
            r = r[np.array([bool(where(p)) for p in r["p"]], dtype=bool)]
        if has_time is not None:  # runs without values (failures) are kept: their status fills the cell
            keep = [s != "ok" or any(abs(t - has_time) < 1e-12 for t in ts) for s, ts in zip(r["status"], r["times"])]
            r = r[np.array(keep, dtype=bool)]
        if times is not None:
            keep = [s != "ok" or ts == tuple(times) for s, ts in zip(r["status"], r["times"])]
            r = r[np.array(keep, dtype=bool)]
        return r

    def solvers(self, problem: str | None = None) -> list[str]:
        r = self.runs if problem is None else self.runs[self.runs["problem"] == problem]
        return sorted(r["solver"].unique(), key=_order_key)

    def probe(self, run_id: str, probe: str, t: float, column: str = "value") -> float:
        try:
            hit = self._probe.loc[(run_id, probe)]
        except KeyError:
            return math.nan
        near = hit[np.abs(hit.index.to_numpy(dtype=float) - t) < 1e-12]
        return float(near[column].iloc[0]) if len(near) else math.nan

    def line(self, run_id: str, line: str) -> pd.DataFrame:
        return self._lines.get((run_id, line), self.values.iloc[:0])

    def fields(self, run_id: str) -> dict[str, np.ndarray] | None:
        if self.store is None:
            return None
        if run_id not in self._fields:
            try:
                self._fields[run_id] = self.store.fields(run_id)
            except Exception:
                self._fields[run_id] = None
        return self._fields[run_id]


def _order_key(solver: str) -> tuple[int, str]:
    return (ORDER.index(solver), solver) if solver in ORDER else (len(ORDER), solver)


def _irregular(p: Mapping[str, Any]) -> bool:
    return p.get("distribution") == "irregular"


def _regular(p: Mapping[str, Any]) -> bool:
    return p.get("distribution", "regular") == "regular"


def _status(rows: pd.DataFrame) -> str:
    """The cell of a quantity no ok run gives: the status of the runs that tried, or 'not run'."""
    if rows.empty:
        return "not run"
    bad = [s for s in rows["status"] if s != "ok"]
    return "/".join(sorted(set(bad))) if bad else "—"


def _n(x: float, digits: int = 6) -> str:
    """A number for a table cell, or an em dash for NaN."""
    return fmt(float(x)) if digits == 6 else (fmt(None) if not np.isfinite(x) else f"{x:.{digits}g}")


def _e(x: float) -> str:
    return fmt(float(x), "e")


def _finest(rows: pd.DataFrame, prefer: int | None = None) -> int | None:
    """The paper's resolution if it ran, else the finest one there is."""
    ok = rows[rows["status"] == "ok"]
    if ok.empty:
        return None
    ns = sorted(ok["resolution"].unique())
    return int(prefer) if prefer in ns else int(ns[-1])


def _write_csv(df: pd.DataFrame, path: Path, float_format: str = "%.10g") -> None:
    df.to_csv(path, index=False, float_format=float_format)


def _img(lines: list[str], name: str, alt: str) -> None:
    lines += [f"![{alt}]({name})", ""]


# == Table 1 ====================================================================================
T1_TIMES = (0.02, 0.05, 0.1, 0.5)


def table1(d: Data, published: pd.DataFrame | None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Ae = |T - T_exact| at x = 0.5: per solver, N and t, the paper's value, our irregular
    statistics over seeds (median, min, max) and the regular-particle value; and the fits."""
    pub = _published(published, table=1)
    rows = []
    for solver in d.solvers("slab-1d"):
        ns = set(d.select("slab-1d", solver)["resolution"].unique())
        ns |= {n for (s, n, _t) in pub if s == solver}  # the paper's rows, run or not
        for n in sorted(ns):
            irr = d.select("slab-1d", solver, n, where=_irregular)
            reg = d.select("slab-1d", solver, n, where=_regular)
            for t in T1_TIMES:
                e_irr = np.array([d.probe(r, "x=0.5", t, "abs_error") for r in irr[irr.status == "ok"]["run_id"]])
                e_irr = e_irr[np.isfinite(e_irr)]
                e_reg = [d.probe(r, "x=0.5", t, "abs_error") for r in reg[reg.status == "ok"]["run_id"]]
                paper = pub.get((solver, int(n), t), math.nan)
                rows.append({
                    "solver": solver, "N": int(n), "dx": 1.0 / (int(n) - 1), "t": t, "paper": paper,
                    "median": float(np.median(e_irr)) if e_irr.size else math.nan,
                    "min": float(e_irr.min()) if e_irr.size else math.nan,
                    "max": float(e_irr.max()) if e_irr.size else math.nan, "seeds": int(e_irr.size),
                    "regular": float(e_reg[0]) if e_reg else math.nan,
                    "irregular_status": _status(irr) if not e_irr.size else "ok",
                    "regular_status": _status(reg) if not e_reg else "ok",
                })
    t1 = pd.DataFrame(rows, columns=["solver", "N", "dx", "t", "paper", "median", "min", "max", "seeds", "regular",
                                     "irregular_status", "regular_status"])
    fits = []
    for t in T1_TIMES:  # the paper's own numbers, at every N the paper has
        got = sorted((n, v) for (s, n, tt), v in pub.items() if s == "fo-ssph" and tt == t)
        if len(got) >= 2:
            f = metrics.observed_order([1.0 / (n - 1) for n, _ in got], [v for _, v in got])
            fits.append({"solver": "fo-ssph", "t": t, "source": "paper", "alpha": f.alpha, "C": f.C,
                         "pairwise": " ".join(f"{a:.2f}" for a in f.pairwise), "points": f.n})
    for solver, g in t1.groupby("solver", sort=False):
        for t, h in g.groupby("t", sort=True):
            h = h.sort_values("N")
            for source in ("median", "regular"):
                if h[source].notna().sum() >= 2:
                    f = metrics.observed_order(h["dx"], h[source])
                    fits.append({"solver": solver, "t": t, "source": source, "alpha": f.alpha, "C": f.C,
                                 "pairwise": " ".join(f"{a:.2f}" for a in f.pairwise), "points": f.n})
            # the scatter of alpha over the seeds
            seeds = _per_seed_alpha(d, solver, t)
            if seeds:
                fits.append({"solver": solver, "t": t, "source": "per seed", "alpha": min(seeds), "C": math.nan,
                             "pairwise": "", "points": len(seeds), "alpha_max": max(seeds)})
    fit = pd.DataFrame(fits, columns=["solver", "t", "source", "alpha", "C", "pairwise", "points", "alpha_max"])
    return t1, fit


def _per_seed_alpha(d: Data, solver: str, t: float) -> list[float]:
    irr = d.select("slab-1d", solver, where=_irregular)
    irr = irr[irr.status == "ok"]
    out = []
    for _seed, g in irr.groupby(irr["p"].map(lambda p: p.get("seed")), sort=True):
        if g["resolution"].nunique() >= 2:
            e = [d.probe(r, "x=0.5", t, "abs_error") for r in g["run_id"]]
            f = metrics.observed_order(g["dx"].astype(float), e)
            if np.isfinite(f.alpha):
                out.append(f.alpha)
    return out


def _published(published: pd.DataFrame | None, table: int) -> dict[tuple, float]:
    """{(our solver, N, t): value} of one of the paper's tables (FEM -> every FEM solver)."""
    if published is None:
        return {}
    out = {}
    for r in published[published["table"] == table].itertuples():
        for solver in PAPER_METHODS.get(r.method, (r.method,)):
            t = float(r.t) if pd.notna(r.t) else math.nan
            out[(solver, int(r.N), round(t, 12) if np.isfinite(t) else None)] = float(r.value)
    return out


def _alpha_C(f: pd.DataFrame, source: str) -> list[str]:
    """The cells alpha, C of one fit (rows indexed by source), or em dashes."""
    if source not in f.index:
        return ["—", "—"]
    return [f"{f.loc[source, 'alpha']:.2f}", f"{f.loc[source, 'C']:.3g}"]


def _table1_section(d: Data, t1: pd.DataFrame, fit: pd.DataFrame, out: Path, tol: Tolerances) -> list[str]:
    lines = ["## Table 1: the 1D slab on irregular particles (absolute error at x = 0.5)", ""]
    if t1.empty:
        return lines + ["No slab-1d runs in this study.", ""]
    n_seeds = int(t1["seeds"].max()) if len(t1) else 0
    lines += [f"`slab-1d`, particles x_i = (i + gamma (xi_i - 1/2)) dx with gamma = 0.5 and xi_i ~ U[0, 1) "
              "(spec 4.1 [A]; the particle at x = 0.5 and the ends stay fixed), h = dx, explicit Euler with "
              f"dt = 1e-5 [A]. Ours: median, min and max over {n_seeds} seeds; *regular*: the same method on "
              "regular particles. The paper's draw cannot be repeated (spec 7.3), so a single value of ours "
              "cannot match a single value of the paper's: what compares is whether the paper's error lies "
              "within the range of our draws.", ""]
    fo = t1[t1["solver"] == "fo-ssph"]
    if not fo.empty:
        rows = []
        for r in fo.itertuples():
            inside = (r.min <= r.paper <= r.max) if np.isfinite(r.paper) and np.isfinite(r.min) else None
            rows.append([r.N, f"{r.dx:.8f}", f"{r.t:g}", _e(r.paper),
                         _e(r.median) if np.isfinite(r.median) else r.irregular_status,
                         _e(r.min) if np.isfinite(r.min) else r.irregular_status,
                         _e(r.max) if np.isfinite(r.max) else r.irregular_status, r.seeds,
                         "—" if inside is None else ("yes" if inside else "no"),
                         _n(r.paper / r.median, 3) if np.isfinite(r.paper) and r.median > 0 else "—",
                         _e(r.regular) if np.isfinite(r.regular) else r.regular_status])
        lines += ["### FO-SSPH, paper and ours", "",
                  md_table(["N", "dx", "t", "paper Ae", "ours: median", "min", "max", "seeds", "paper in [min, max]",
                            "paper / median", "regular particles"], rows), ""]
    fo_fit = fit[fit["solver"] == "fo-ssph"]
    if not fo_fit.empty:
        rows = []
        for t in T1_TIMES:
            f = fo_fit[fo_fit["t"] == t].set_index("source")
            spec = SPEC_TABLE1_FIT.get(t, (math.nan, math.nan))
            rng = (f"{f.loc['per seed', 'alpha']:.2f} to {f.loc['per seed', 'alpha_max']:.2f}"
                   if "per seed" in f.index else "—")
            rows.append([f"{t:g}", *_alpha_C(f, "paper"), f"{spec[0]:.2f}", f"{spec[1]:.3g}", *_alpha_C(f, "median"),
                         rng, *_alpha_C(f, "regular")])
        lines += ["### The fit Ae = C dx^alpha per time (least squares over N)", "",
                  md_table(["t", "paper: alpha", "paper: C", "spec 4.1: alpha", "spec 4.1: C",
                            "ours (median): alpha", "ours (median): C", "ours: alpha per seed",
                            "regular: alpha", "regular: C"], rows), "",
                  "The first two columns are our fit of the paper's own numbers; spec 4.1 printed the same fit, "
                  "which checks the fitting code. The orders scatter from time to time because the particle "
                  "draw is random (spec 4.1); on regular particles FO-SSPH is second order (the wide central "
                  "difference of spec 2.1).", ""]
    others = [s for s in t1["solver"].unique() if s != "fo-ssph"]
    if others:
        lines += ["### The same table for every other solver", "",
                  "Cells: irregular particles (median [min, max] over the seeds; FEM runs on regular nodes "
                  "only) / regular particles. Fit: alpha of the median (irregular) and of the regular runs.", ""]
        for solver in others:
            g = t1[t1["solver"] == solver]
            rows = []
            for n, h in g.groupby("N", sort=True):
                cells = [str(n)]
                for t in T1_TIMES:
                    r = h[h["t"] == t]
                    if r.empty:
                        cells.append("not run")
                        continue
                    r = r.iloc[0]
                    irr = (f"{r['median']:.2e} [{r['min']:.1e}, {r['max']:.1e}]" if np.isfinite(r["median"])
                           else ("n/a" if r["irregular_status"] == "not run" else r["irregular_status"]))
                    reg = f"{r['regular']:.2e}" if np.isfinite(r["regular"]) else r["regular_status"]
                    cells.append(f"{irr} / {reg}")
                rows.append(cells)
            ff = fit[fit["solver"] == solver]
            fr = ["alpha"]
            for t in T1_TIMES:
                f = ff[ff["t"] == t].set_index("source")
                a = f"{f.loc['median', 'alpha']:.2f}" if "median" in f.index else "—"
                b = f"{f.loc['regular', 'alpha']:.2f}" if "regular" in f.index else "—"
                fr.append(f"{a} / {b}")
            rows.append(fr)
            lines += [f"**{solver}**", "", md_table(["N"] + [f"t = {t:g}" for t in T1_TIMES], rows), ""]
    return lines


# == Figure 2 ===================================================================================
def figure2(d: Data, out: Path) -> list[str]:
    lines = ["## Figure 2: slab profiles, FO-SSPH and SPH against the exact solution", ""]
    runs = d.select("slab-1d")
    ok = runs[runs["status"] == "ok"]
    n = _finest(ok, 21) if not ok.empty else None
    if n is None or 21 in set(ok["resolution"]):
        n = 21 if not ok.empty and 21 in set(ok["resolution"]) else n
    if n is None:
        return lines + ["No slab-1d runs finished.", ""]
    plt = plots._pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    styles = dict(zip(T1_TIMES, plots.LINESTYLES))
    drawn = []
    for col, (name, where) in enumerate((("regular particles", _regular),
                                         ("irregular particles (seed 0)", _irregular))):
        for solver in ("fo-ssph", "sph"):
            sel = d.select("slab-1d", solver, n, where=lambda p, w=where: w(p) and p.get("seed", 0) == 0)
            sel = sel[sel["status"] == "ok"]
            if sel.empty:
                continue
            f = d.fields(sel["run_id"].iloc[0])
            if f is None:
                continue
            x = f["points"][0]
            order = np.argsort(x)
            for k, t in enumerate(f["times"]):
                t = float(t)
                if not any(abs(t - s) < 1e-12 for s in T1_TIMES):
                    continue
                u, ex = f["values"][k][order], f["exact"][k][order]
                ls = styles.get(min(T1_TIMES, key=lambda s: abs(s - t)), "-")
                axes[0, col].plot(x[order], u, color=plots.colour(solver), ls=ls, marker="o", ms=3, lw=1.0)
                axes[1, col].plot(x[order], u - ex, color=plots.colour(solver), ls=ls, marker="o", ms=3, lw=1.0)
                if solver == "fo-ssph":
                    xs = np.linspace(0, 1, 201)
                    from .registry import get_problem

                    ext = get_problem("slab-1d").exact(xs.reshape(1, -1), t)
                    axes[0, col].plot(xs, ext, color="k", lw=2.0, alpha=0.3)
            drawn.append(solver)
        axes[0, col].set_title(f"{name}, N = {n}")
        axes[0, col].set_ylabel("T (-)")
        axes[1, col].set_ylabel("T - T_exact (-)")
        axes[1, col].set_xlabel("x (-)")
        axes[1, col].axhline(0, color="k", lw=0.6)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", lw=2, alpha=0.3, label="exact (eq. 21)")]
    handles += [Line2D([], [], color=plots.colour(s), marker="o", ms=3, label=s) for s in ("fo-ssph", "sph")]
    handles += [Line2D([], [], color="0.3", ls=styles[t], label=f"t = {t:g}") for t in T1_TIMES]
    fig.legend(handles=handles, loc="lower center", ncol=7, frameon=False, bbox_to_anchor=(0.5, -0.03))
    fig.suptitle("Figure 2: slab-1d, temperature and error at t = 0.02, 0.05, 0.1, 0.5")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    plots._save(fig, out / "fig2_slab_profiles.png")
    plt.close(fig)
    lines += [f"Particle values (markers at the particles) of FO-SSPH and SPH at N = {n}, on regular particles "
              "and on irregular ones (seed 0), with the exact series (grey); below, the error at each particle. "
              "SPH (the uncorrected split, spec 3.1) loses consistency at the boundaries and on irregular "
              "particles; FO-SSPH's corrected gradient is exact for linear fields.", ""]
    _img(lines, "fig2_slab_profiles.png", "Figure 2")
    return lines


# == Figures 3 and 4 ============================================================================
MIXED = (("mixed-2d-dirichlet", "y=0.5", "case 1: T = 1 on every side, along y = 0.5"),
         ("mixed-2d-neumann", "y=1", "case 2: insulated top, along y = 1"))
MIXED_TIMES = (0.01, 0.05, 0.1)


def figure3(d: Data, out: Path, checks: list[Check], tol: Tolerances) -> list[str]:
    lines = ["## Figure 3: profiles with mixed boundary conditions", ""]
    plt = plots._pyplot()
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.6), squeeze=False)
    any_drawn = False
    table = []
    for row, (problem, line, caption) in enumerate(MIXED):
        runs = d.select(problem)
        n = _finest(runs, PAPER_N[problem])
        if n is None:
            axes[row, 0].set_title(f"{problem}: no run finished")
            continue
        ax = axes[row, 0]
        exact_drawn = False
        for solver in d.solvers(problem):
            sel = d.select(problem, solver, n)
            sel = sel[sel["status"] == "ok"]
            if sel.empty:
                continue
            lv = d.line(sel["run_id"].iloc[0], line)
            for k, t in enumerate(MIXED_TIMES):
                c = lv[np.abs(lv["t"] - t) < 1e-12]
                if c.empty:
                    continue
                if not exact_drawn:  # once per time, from the first run
                    ax.plot(c["s"], c["exact"], color="k", lw=2.2, alpha=0.3)
                err = c["value"] - c["exact"]
                table.append({"problem": problem, "line": line, "solver": solver, "N": n, "t": t,
                              "max_abs_error": float(np.max(np.abs(err)))})
                if solver == "fo-ssph":
                    ax.plot(c["s"], c["value"], color=plots.colour(solver), ls=plots.LINESTYLES[k], lw=1.3)
                elif solver in ("fem-dolfinx", "fem-skfem", "efg"):
                    ax.plot(c["s"][::5], c["value"][::5], ls="none", marker=plots.MARKERS[solver], ms=4,
                            mfc="none", color=plots.colour(solver))
                axes[row, 1 + k].semilogy(c["s"], np.maximum(np.abs(err), 1e-7), color=plots.colour(solver), lw=1.0,
                                          marker=plots.MARKERS.get(solver), markevery=10, ms=3, mfc="none",
                                          label=solver)
            exact_drawn = True
            any_drawn = True
        ax.set_title(f"{caption}, N = {n}", fontsize=8)
        ax.set_xlabel("x (-)")
        ax.set_ylabel("T (-)")
        for k, t in enumerate(MIXED_TIMES):
            a = axes[row, 1 + k]
            a.set_title(f"{problem}: error along {line}, t = {t:g}", fontsize=8)
            a.set_xlabel("x (-)")
            a.set_ylabel("abs(T - T_exact) (-)")
            a.set_ylim(bottom=1e-6)
        # the check: FO-SSPH on the paper's line
        fo = [r for r in table if r["problem"] == problem and r["solver"] == "fo-ssph"]
        if fo:
            worst = max(fo, key=lambda r: r["max_abs_error"])
            checks.append(Check("Figure 3", f"{problem}: max abs(FO-SSPH - exact) along {line}, N = {n}, "
                                f"t = 0.01-0.1", worst["max_abs_error"], 0.0, tol.mixed_line))
    if not any_drawn:
        plt.close(fig)
        return lines + ["No mixed-boundary runs finished.", ""]
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", lw=2.2, alpha=0.3, label="exact (spec 5.2)")]
    handles += [Line2D([], [], color=plots.colour("fo-ssph"), ls=plots.LINESTYLES[k], label=f"fo-ssph, t = {t:g}")
                for k, t in enumerate(MIXED_TIMES)]
    handles += [Line2D([], [], color=plots.colour(s), ls="none", marker=plots.MARKERS[s], mfc="none", label=s)
                for s in ("fem-dolfinx", "fem-skfem", "efg")]
    others = [s for s in d.solvers() if s not in ("fo-ssph", "fem-dolfinx", "fem-skfem", "efg")]
    handles += [Line2D([], [], color=plots.colour(s), label=f"{s} (errors)") for s in others]
    fig.legend(handles=handles, loc="lower center", ncol=6, frameon=False, bbox_to_anchor=(0.5, -0.05))
    fig.suptitle("Figure 3: FO-SSPH lines, FEM and EFG markers, exact (grey); right: every method's abs(error), "
                 "log scale")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    plots._save(fig, out / "fig3_mixed_profiles.png")
    plt.close(fig)
    lines += ["Along y = 0.5 (case 1, eq. 23) and along the insulated edge y = 1 (case 2, eq. 24) at "
              "t = 0.01, 0.05, 0.1, at the paper's 51 x 51 (h = dx, dt = 1e-5 for the particle methods; "
              "FEM and EFG: backward Euler, dt = 1e-4). Left: temperatures as in the paper; right: the error of "
              "every method along the line.", ""]
    _img(lines, "fig3_mixed_profiles.png", "Figure 3")
    if table:
        tab = pd.DataFrame(table)
        _write_csv(tab, out / "fig3_line_errors.csv")
        rows = []
        for (problem, solver), g in tab.groupby(["problem", "solver"], sort=False):
            rows.append([problem, solver, int(g["N"].iloc[0])] + [_e(float(g[g["t"] == t]["max_abs_error"].iloc[0]))
                                                                   if (g["t"] == t).any() else "—"
                                                                   for t in MIXED_TIMES])
        lines += ["Max abs(error) along the profile line (`fig3_line_errors.csv`):", "",
                  md_table(["problem", "solver", "N"] + [f"t = {t:g}" for t in MIXED_TIMES], rows), ""]
    for (problem, probe), ref in SPEC_MIXED.items():
        runs = d.select(problem)
        ok = runs[runs["status"] == "ok"]
        if ok.empty:
            continue
        rid = ok["run_id"].iloc[0]
        for t, v in ref.items():
            ex = d.probe(rid, probe, t, "exact")
            checks.append(Check("Figure 3", f"{problem}: exact T at {probe}, t = {t:g} against spec 5.2", ex, v,
                                tol.exact_abs))
    return lines


def _field_panels(d: Data, problem: str, times: Sequence[float], solver: str, n: int) -> list:
    """The stored fields of the (first) ok run of ``solver`` at ``n`` that has every time of ``times``."""
    sel = d.select(problem, solver, n)
    sel = sel[sel["status"] == "ok"]
    if sel.empty:
        return []
    # the run that has every wanted time
    for rid in sel["run_id"]:
        f = d.fields(rid)
        if f is not None and all(any(abs(float(s) - t) < 1e-12 for s in f["times"]) for t in times):
            return [f]
    return []


def _at(f: Mapping[str, np.ndarray], t: float, key: str) -> np.ndarray:
    k = int(np.argmin(np.abs(np.asarray(f["times"], dtype=float) - t)))
    return np.asarray(f[key][k], dtype=float)


def field_figures(d: Data, out: Path, problem: str, times: Sequence[float], n: int, unit: str, figname: str,
                  caption: str, every_method: bool = True) -> list[str]:
    """FO-SSPH's field and error at every time; then every method's field and error at one time."""
    from .fields import Panel, contour_figure

    axis_unit = "m" if problem == "plate" else "-"

    lines: list[str] = []
    bar, ebar = f"T {unit}".strip(), f"T - T_exact {unit}".strip()
    got = _field_panels(d, problem, times, "fo-ssph", n)
    backend = None
    if got:
        f = got[0]
        panels = [Panel(f["points"], _at(f, t, "values"), f"fo-ssph N = {n}, t = {t:g}", bar) for t in times]
        panels += [Panel(f["points"], _at(f, t, "values") - _at(f, t, "exact"), f"fo-ssph - exact, t = {t:g}", ebar,
                         symmetric=True, levels=0, robust=True) for t in times]
        r = contour_figure(panels, out / f"{figname}_fo-ssph.png", ncols=len(times), title=f"{problem}: {caption}",
                           axis_unit=axis_unit)
        backend = r.backend
        _img(lines, r.path.name, f"{problem} FO-SSPH fields")
    t_err = 0.1
    panels = []
    for solver in d.solvers(problem) if every_method else ():
        got = _field_panels(d, problem, [t_err], solver, n)
        if got:
            f = got[0]
            panels.append(Panel(f["points"], _at(f, t_err, "values"), f"{solver}, N = {n}, t = {t_err:g}", bar))
            panels.append(Panel(f["points"], _at(f, t_err, "values") - _at(f, t_err, "exact"),
                                f"{solver} - exact, t = {t_err:g}", ebar, symmetric=True, levels=0,
                                robust=True))
    if panels:
        r = contour_figure(panels, out / f"{figname}_methods.png", ncols=4, axis_unit=axis_unit,
                           title=f"{problem}: every method's field and error at t = {t_err:g}, N = {n}")
        backend = backend or r.backend
        _img(lines, r.path.name, f"{problem} every method")
    elif not every_method:
        lines += ["(Quick study: the figure of every method's field and error is drawn by the full study only.)", ""]
    if backend:
        lines.insert(0, f"Rendered with {'pyvista (VTK, off-screen)' if backend == 'pyvista' else 'matplotlib'}; "
                        "each panel has its own colour scale; errors use a scale symmetric about zero, clipped at the 99th "
                        "percentile of abs(error) (arrows on the colour bar: a few points, such as the plate's "
                        "discontinuous corners, lie beyond it).")
        lines.insert(1, "")
    return lines


def figure4(d: Data, out: Path, quick: bool = False) -> list[str]:
    lines = ["## Figure 4: temperature fields with mixed boundary conditions", ""]
    for problem, _, caption in MIXED:
        n = _finest(d.select(problem), PAPER_N[problem])
        if n is None:
            lines += [f"`{problem}`: no run finished.", ""]
            continue
        lines += [f"### `{problem}` ({caption.split(',')[0]}), N = {n}", ""]
        lines += field_figures(d, out, problem, MIXED_TIMES, n, "(-)", f"fig4_{problem}",
                               f"FO-SSPH and its error, N = {n}", every_method=not quick)
    return lines


# == Table 2 and Figure 5 =======================================================================
T2_TIMES = (0.001, 0.01, 0.05, 0.1, 0.5, 10.0)


def table2(d: Data, published: pd.DataFrame | None) -> pd.DataFrame:
    """Centre temperature of the plate: every solver and resolution, t = 0.001 ... 10, and T(10) - T(5)."""
    pub = _published(published, table=2)
    rows = []
    for solver in d.solvers("plate"):
        for n in sorted(d.select("plate", solver)["resolution"].unique()):
            row: dict[str, Any] = {"solver": solver, "N": int(n)}
            for t in T2_TIMES:
                sel = d.select("plate", solver, n, has_time=t)
                ok = sel[sel["status"] == "ok"]
                if t == 10.0:  # the steady stand-in: whatever run reached t = 10, and its T(5)
                    row["transient_10_5"] = (abs(d.probe(ok["run_id"].iloc[0], "center", 10.0)
                                                 - d.probe(ok["run_id"].iloc[0], "center", 5.0))
                                             if not ok.empty else math.nan)
                v = d.probe(ok["run_id"].iloc[0], "center", t) if not ok.empty else math.nan
                row[f"T({t:g})"] = v
                row[f"status({t:g})"] = "ok" if np.isfinite(v) else _status(sel)
                row[f"exact({t:g})"] = d.probe(ok["run_id"].iloc[0], "center", t, "exact") if not ok.empty else math.nan
                row[f"paper({t:g})"] = pub.get((solver, int(n), t), math.nan)
            rows.append(row)
    return pd.DataFrame(rows)


def _table2_section(d: Data, t2: pd.DataFrame, published: pd.DataFrame | None, out: Path, checks: list[Check],
                    tol: Tolerances, quick: bool) -> list[str]:
    lines = ["## Table 2: plate centre temperature (degC)", ""]
    if t2.empty:
        return lines + ["No plate runs in this study.", ""]
    n_paper = PAPER_N["plate"]
    ns = sorted(t2["N"].unique())
    n = n_paper if n_paper in ns else ns[-1]
    exact = {t: t2[f"exact({t:g})"].dropna().iloc[0] if t2[f"exact({t:g})"].notna().any() else math.nan
             for t in T2_TIMES}
    pub = _published(published, table=2)
    header = ["method", "N"] + [f"t = {t:g} s" for t in T2_TIMES] + ["abs(T(10) - T(5))"]
    rows, csv = [], []

    def cells(r: pd.Series) -> list[str]:
        out_ = []
        for t in T2_TIMES:
            v = r[f"T({t:g})"]
            out_.append(fmt(v, "f2") if np.isfinite(v) and abs(v) >= 10 else (_n(v, 4) if np.isfinite(v)
                                                                             else r[f"status({t:g})"]))
        return out_

    at_n = t2[t2["N"] == n]
    for method, ours in PAPER_METHODS.items():
        prow = [f"paper: {PAPER_NAMES[method]}", str(n_paper)]
        pv = {t: pub.get((ours[0], n_paper, t), math.nan) for t in T2_TIMES}
        if any(np.isfinite(list(pv.values()))):
            rows.append(prow + [_n(pv[t], 5) for t in T2_TIMES] + ["—"])
            csv.append({"method": f"paper: {PAPER_NAMES[method]}", "N": n_paper, **{f"t={t:g}": pv[t] for t in T2_TIMES}})
        for solver in ours:
            r = at_n[at_n["solver"] == solver]
            if r.empty:
                rows.append([f"ours: {solver}", str(n)] + ["not run"] * len(T2_TIMES) + ["not run"])
                continue
            r = r.iloc[0]
            rows.append([f"**ours: {solver}**", str(n)] + cells(r) + [_e(r["transient_10_5"])])
    for solver in [s for s in d.solvers("plate") if s not in sum(PAPER_METHODS.values(), ())]:
        r = at_n[at_n["solver"] == solver]
        if r.empty:
            continue
        rows.append([f"ours: {solver}", str(n)] + cells(r.iloc[0]) + [_e(r.iloc[0]["transient_10_5"])])
    rows.append(["exact (spec 5.3-5.4, alpha = 1)", "—"] + [_n(exact[t], 8) for t in T2_TIMES] + ["—"])
    rows.append(["exact as printed in spec 4.3", "—"] + [_n(SPEC_PLATE_EXACT[t], 8) for t in T2_TIMES] + ["—"])
    lines += [f"Centre (0.5, 0.5) at N = {n} (the paper's 81 x 81{'' if n == n_paper else '; quick study: coarser'}), "
              "h = 1.1 dx, corners at 100 degC [A]. Particle methods: explicit Euler, dt = 1e-5 [A] up to t = 0.5; "
              "FEM and EFG: backward Euler, dt = 1e-4 [A]. **t = 10 s**: instead of 10^6 explicit steps every "
              "method marches its own semi-discrete system with backward Euler at dt = 0.01 s (the particle "
              "methods' `time_integrator = theta`, theta = 1), which converges to that system's steady state; the "
              "last column, abs(T(10) - T(5)), shows the transient has died out.", "",
              md_table(header, rows), ""]
    # differences
    drows = []
    for ours in PAPER_METHODS.values():
        for solver in ours:
            r = at_n[at_n["solver"] == solver]
            if r.empty:
                continue
            r = r.iloc[0]
            pv = [pub.get((solver, n_paper, t), math.nan) for t in T2_TIMES]
            drows.append([solver, "ours - paper"] + [_n(r[f"T({t:g})"] - p, 3) if np.isfinite(r[f"T({t:g})"] - p)
                                                      else "—" for t, p in zip(T2_TIMES, pv)])
            drows.append([solver, "ours - exact"] + [_n(r[f"T({t:g})"] - exact[t], 3)
                                                      if np.isfinite(r[f"T({t:g})"] - exact[t]) else "—"
                                                      for t in T2_TIMES])
            drows.append([solver, "paper - exact"] + [_n(p - exact[t], 3) if np.isfinite(p - exact[t]) else "—"
                                                       for t, p in zip(T2_TIMES, pv)])
    lines += ["Differences (degC; `table2_differences.csv`):", "",
              md_table(["solver", ""] + [f"t = {t:g}" for t in T2_TIMES], drows), ""]
    pd.DataFrame(drows, columns=["solver", "difference"] + [f"t={t:g}" for t in T2_TIMES]).to_csv(
        out / "table2_differences.csv", index=False)
    lines += ["Every solver at every resolution: `table2_all.csv`.", ""]
    _write_csv(t2, out / "table2_all.csv")
    tab = []
    for r in rows:
        tab.append(dict(zip(["method", "N"] + [f"t={t:g}" for t in T2_TIMES] + ["abs(T(10)-T(5))"],
                            [c.replace("**", "") for c in r])))
    pd.DataFrame(tab).to_csv(out / "table2.csv", index=False)
    # checks
    for solver, method in (("fo-ssph", "fo-ssph"), ("efg", "efg"), ("fem-dolfinx", "fem"), ("fem-skfem", "fem")):
        r = at_n[at_n["solver"] == solver]
        if r.empty:
            continue
        r = r.iloc[0]
        for t in T2_TIMES[1:]:
            p = pub.get((solver, n_paper, t), math.nan)
            if not np.isfinite(p):
                continue
            tl = tol.steady_paper if t == 10.0 else tol.plate_paper
            expected, why = True, ""
            if method == "fem":
                expected = False
                why = ("the paper's FEM column lies 0.09 to 0.30 degC above the exact values from t = 0.05 s on, "
                       "and its 200.30 at t = 10 s cannot come from an 81 x 81 mesh, which gives 199.98-200.02 "
                       "(spec 3.4: a ~21 x 21 Q4 mesh with hot 500 degC corners gives 200.37); ours, Q1/P1 on the "
                       "81 x 81 nodes, lies about 0.1 degC below the exact values at t = 0.05-0.1 s, the "
                       "backward-Euler error of dt = 1e-4 (it halves with dt)")
            checks.append(Check("Table 2", f"{solver} centre T at t = {t:g} s (N = {n}) against the paper's "
                                f"{PAPER_NAMES[method]}", float(r[f"T({t:g})"]), p, tl, expected=expected, why=why,
                                short=f"{solver} at t = {t:g} s: ours {float(r[f'T({t:g})']):.2f}, paper {p:g}"))
        for t in T2_TIMES[1:]:
            checks.append(Check("Table 2", f"{solver} centre T at t = {t:g} s (N = {n}) against the exact value",
                                float(r[f"T({t:g})"]), exact[t], tol.plate_exact if t < 10 else tol.steady_paper))
        if np.isfinite(r["transient_10_5"]):
            split = solver in ("fo-ssph", "sph")
            checks.append(Check("Table 2", f"{solver}: abs(T(10) - T(5)) at the centre (steady stand-in)",
                                float(r["transient_10_5"]), 0.0, tol.steady_transient, expected=not split,
                                short=f"{solver}: abs(T(10) - T(5)) = {float(r['transient_10_5']):.2e} degC at the "
                                      "centre",
                                why="the two-pass split operator (G G, spec 2.3) has slowly decaying odd-even "
                                    "modes (in 1D it is the wide stencil (T[i+2] - 2 T[i] + T[i-2]) / (4 dx^2) of "
                                    "spec 2.1, blind to the checkerboard): what still changes between 5 and 10 s "
                                    "is a (-1)^(i+j) checkerboard over the whole plate, so the t = 10 value is the "
                                    "backward-Euler transient at 10 s, not yet the steady state" if split else ""))
    for t in T2_TIMES[1:]:
        checks.append(Check("Table 2", f"exact centre T at t = {t:g} s against spec 4.3", exact[t], SPEC_PLATE_EXACT[t],
                            tol.exact_abs * max(1.0, abs(SPEC_PLATE_EXACT[t])) if t >= 0.05 else tol.exact_abs))
    return lines


def figure5(d: Data, out: Path, quick: bool = False) -> list[str]:
    lines = ["## Figure 5: plate temperature fields", ""]
    times = (0.01, 0.05, 0.1, 0.5)
    n = _finest(d.select("plate", has_time=0.001), PAPER_N["plate"])
    if n is None:
        return lines + ["No plate run finished.", ""]
    lines += [f"FO-SSPH at N = {n} at t = 0.01, 0.05, 0.1, 0.5 s (the paper's Fig. 5) and "
              "FO-SSPH's error; then every method's field and error at t = 0.1 s. The largest errors sit at the two top "
              "corners, where 500 degC meets 100 degC (the exact series has a Gibbs effect there, spec 5.3).", ""]
    lines += field_figures(d, out, "plate", times, n, "(degC)", "fig5_plate", f"FO-SSPH and its error, N = {n}",
                           every_method=not quick)
    return lines


# == Table 3 ====================================================================================
def table3(d: Data, published: pd.DataFrame | None) -> pd.DataFrame:
    pub = _published(published, table=3)
    rows = []
    for solver in d.solvers("plate"):
        sel_all = d.select("plate", solver, times=(0.1,))
        for n in sorted(d.select("plate", solver)["resolution"].unique()):
            sel = sel_all[sel_all["resolution"] == n]
            ok = sel[sel["status"] == "ok"]
            r = ok.iloc[0] if not ok.empty else None
            paper = pub.get((solver, int(n), None), math.nan)
            rows.append({"solver": solver, "N": int(n), "points": int(n) ** 2,
                         "status": "ok" if r is not None else _status(sel),
                         "setup_s": r["setup_s"] if r is not None else math.nan,
                         "solve_s": r["solve_s"] if r is not None else math.nan,
                         "jit_s": r["jit_s"] if r is not None else math.nan,
                         "total_s": r["total_s"] if r is not None else math.nan,
                         "steps": r["steps"] if r is not None else math.nan, "paper_s": paper})
    t3 = pd.DataFrame(rows, columns=["solver", "N", "points", "status", "setup_s", "solve_s", "jit_s", "total_s",
                                     "steps", "paper_s"])
    if t3.empty:
        return t3
    t3 = t3[(t3["status"] != "not run") | t3["paper_s"].notna()].reset_index(drop=True)
    t3["ours_over_paper"] = t3["total_s"] / t3["paper_s"]
    fo = t3[t3["solver"] == "fo-ssph"].set_index("N")
    t3["ours_over_fo_ssph"] = [r.total_s / fo.loc[r.N, "total_s"] if r.N in fo.index else math.nan
                               for r in t3.itertuples()]
    t3["paper_over_fo_ssph"] = [r.paper_s / fo.loc[r.N, "paper_s"] if r.N in fo.index else math.nan
                                for r in t3.itertuples()]
    return t3


def _table3_section(t3: pd.DataFrame, d: Data, out: Path) -> list[str]:
    lines = ["## Table 3: CPU time on the plate (seconds)", ""]
    if t3.empty:
        return lines + ["No timing runs (plate to t = 0.1 s) in this study.", ""]
    t3.to_csv(out / "table3.csv", index=False, float_format="%.6g")
    rows = []
    for r in t3.itertuples():
        missing = r.status if r.status != "ok" else "—"  # a time a failed run does not have: its status
        rows.append([r.solver, f"{r.N} x {r.N}"]
                    + [_time(v, missing) for v in (r.setup_s, r.solve_s, r.jit_s, r.total_s)]
                    + [fmt(r.steps) if np.isfinite(r.steps) else missing, _time(r.paper_s, "—"),
                       _time(r.ours_over_paper, missing if np.isfinite(r.paper_s) else "—"),
                       _time(r.ours_over_fo_ssph, missing), _time(r.paper_over_fo_ssph, "—")])
    lines += ["The plate to t_end = 0.1 s [A] (the paper's end time is not legible), the paper's dt = 1e-5 [A] "
              "for the explicit particle methods, backward Euler with dt = 1e-4 for FEM and EFG. Set-up: points, "
              "neighbours, assembly; solve: the time loop; JIT: FFCx compilation (DOLFINx only; cached after the "
              "first run). Measured by the harness with `time.perf_counter`, one run at a time. The paper's times "
              "come from unknown hardware; what carries over is the ratio between methods. Ours differ from "
              "the paper's in kind: our FEM and EFG use sparse LU factorised once, while the paper's times grow "
              "as N^3 in the number of unknowns, i.e. dense solves (spec 3.4), so the paper's FEM / FO-SSPH "
              "ratio of about 260 at 81 x 81 is not expected to hold.", "",
              md_table(["solver", "N", "set-up", "solve", "JIT", "total", "steps", "paper", "ours / paper",
                        "ours / ours fo-ssph", "paper / paper FO-SSPH"], rows), ""]
    lines += _machine(d)
    return lines


def _time(v: float, missing: str) -> str:
    return fmt(float(v), "t") if np.isfinite(v) else missing


def _machine(d: Data) -> list[str]:
    versions = d.runs["versions"].dropna()
    v = json.loads(versions.iloc[0]) if len(versions) else {}
    for pkg in ("matplotlib", "pyvista", "vtk", "meshio", "petsc4py"):
        try:
            from importlib import metadata

            v.setdefault(pkg, metadata.version(pkg))
        except Exception:
            pass
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    threads = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    pools = ""
    try:
        from threadpoolctl import threadpool_info

        pools = ", ".join(sorted({f"{p['internal_api']} {p['num_threads']} threads" for p in threadpool_info()}))
    except Exception:
        pass
    return ["### Machine, versions, threads", "",
            f"- CPU: {cpu}; {os.cpu_count()} logical cores; {platform.system()} {platform.release().split('-')[0]}",
            "- " + ", ".join(f"{k} {val}" for k, val in sorted(v.items())),
            "- thread settings: " + ", ".join(f"{k}={val or 'unset'}" for k, val in threads.items())
            + (f"; BLAS/OpenMP pools: {pools}" if pools else "")
            + "; every run is serial (one process, DOLFINx on one MPI rank)", ""]


# == Figures 6 and 7 ============================================================================
def figure6_7(d: Data, out: Path, checks: list[Check], tol: Tolerances) -> list[str]:
    from .registry import get_problem

    lines = ["## Figures 6 and 7: nonlinear conduction, k(T) = 1 + beta T + gamma T^2", ""]
    present = [p for p in NONLINEAR if not d.select(p).empty]
    if not present:
        return lines + ["No nonlinear runs in this study.", ""]
    plt = plots._pyplot()
    fig6, ax6 = plt.subplots(1, len(present), figsize=(4.6 * len(present), 3.8), squeeze=False)
    fig7, ax7 = plt.subplots(2, len(present), figsize=(4.6 * len(present), 6.4), squeeze=False, sharex=True)
    steady_rows = []
    truth = ""
    for j, problem in enumerate(present):
        prob = get_problem(problem)
        beta, gamma = prob.info["coefficients"]["beta"], prob.info["coefficients"]["gamma"]
        n = _finest(d.select(problem), PAPER_N[problem])
        t_end = max(prob.output_times)
        xs = np.linspace(0.0, 1.0, 201)
        closed = prob.info["steady"](xs.reshape(1, -1))
        ax7[0, j].plot(xs, closed, color="k", lw=2.4, alpha=0.3, label="closed form (spec 4.4)")
        ax7[0, j].plot(xs, xs, color="0.5", lw=0.8, ls=":", label="T = x")
        if n is None:
            continue
        for solver in d.solvers(problem):
            sel = d.select(problem, solver, n)
            sel = sel[sel["status"] == "ok"]
            if sel.empty:
                continue
            rid = sel["run_id"].iloc[0]
            truth = sel["truth"].iloc[0] or truth
            lv = d.line(rid, "x")
            times = sorted(lv["t"].unique())
            for k, t in enumerate(times):
                c = lv[lv["t"] == t]
                if solver == "fo-ssph":
                    ax6[0, j].plot(c["s"], c["exact"], color="k", lw=2.2, alpha=0.3)
                    ax6[0, j].plot(c["s"], c["value"], color=plots.colour(solver), lw=1.2,
                                   ls=TIME_STYLES[k % len(TIME_STYLES)])
                elif solver in ("fem-dolfinx", "fem-skfem", "efg"):
                    ax6[0, j].plot(c["s"][::6], c["value"][::6], ls="none", marker=plots.MARKERS[solver], ms=4,
                                   mfc="none", color=plots.colour(solver))
            c = lv[np.abs(lv["t"] - t_end) < 1e-12]
            if not c.empty:
                cf = prob.info["steady"](c["s"].to_numpy().reshape(1, -1))
                ax7[0, j].plot(c["s"], c["value"], color=plots.colour(solver), lw=1.0,
                               marker=plots.MARKERS.get(solver), markevery=10, ms=3, mfc="none", label=solver)
                ax7[1, j].plot(c["s"], c["value"].to_numpy() - cf, color=plots.colour(solver), lw=1.0,
                               marker=plots.MARKERS.get(solver), markevery=10, ms=3, mfc="none", label=solver)
                row = {"problem": problem, "solver": solver, "N": n, "t": t_end,
                       "max_abs_vs_closed_form": float(np.max(np.abs(c["value"].to_numpy() - cf)))}
                for x in (0.25, 0.5, 0.75):
                    row[f"T(x={x:g})"] = d.probe(rid, f"x={x:g}", t_end)
                steady_rows.append(row)
                if solver == "fo-ssph":
                    checks.append(Check("Figure 7", f"{problem}: max abs(FO-SSPH - closed-form steady state) at "
                                        f"t = {t_end:g}, N = {n}", row["max_abs_vs_closed_form"], 0.0,
                                        tol.nonlinear_steady))
        ax6[0, j].set_title(f"{problem} (beta = {beta:g}, gamma = {gamma:g}), N = {n}", fontsize=8)
        ax7[0, j].set_title(f"{problem}: steady state at t = {t_end:g}, N = {n}\n{SHAPES[problem]}", fontsize=8)
        for a in (ax6[0, j], ax7[1, j]):
            a.set_xlabel("x (-)")
        ax6[0, j].set_ylabel("T (-)")
        ax7[0, j].set_ylabel("T (-)")
        ax7[1, j].set_ylabel("T - closed form (-)")
        ax7[1, j].axhline(0, color="k", lw=0.5)
        cf3 = prob.info["steady"](np.array([[0.25, 0.5, 0.75]]))
        for x, v, spec in zip((0.25, 0.5, 0.75), cf3, SPEC_STEADY[problem]):
            checks.append(Check("Figure 7", f"{problem}: closed-form steady T at x = {x:g} against spec 4.4",
                                float(v), spec, tol.exact_abs))
    from matplotlib.lines import Line2D

    used = d.runs[d.runs["problem"].isin(present)]
    n_shown = _finest(used, PAPER_N[present[0]])
    dts = _dt_text(used)
    times = sorted({t for p in present for t in get_problem(p).output_times})
    handles = [Line2D([], [], color="k", lw=2.2, alpha=0.3, label="reference")]
    handles += [Line2D([], [], color=plots.colour("fo-ssph"), ls=TIME_STYLES[k % len(TIME_STYLES)],
                       label=f"fo-ssph, t = {t:g}") for k, t in enumerate(times)]
    handles += [Line2D([], [], color=plots.colour(s), ls="none", marker=plots.MARKERS[s], mfc="none", label=s)
                for s in ("fem-dolfinx", "fem-skfem", "efg")]
    fig6.legend(handles=handles, loc="lower center", ncol=5, frameon=False, bbox_to_anchor=(0.5, -0.1))
    fig6.suptitle("Figure 6: transient profiles, FO-SSPH (lines), FEM and EFG (markers), reference (grey)")
    fig6.tight_layout(rect=(0, 0.06, 1, 1))
    plots._save(fig6, out / "fig6_nonlinear_transient.png")
    plt.close(fig6)
    h, lab = ax7[0, 0].get_legend_handles_labels()
    fig7.legend(h, lab, loc="lower center", ncol=6, frameon=False, bbox_to_anchor=(0.5, -0.04))
    fig7.suptitle("Figure 7: steady states against the closed form F(T) = F(1) x (spec 4.4); below: the difference")
    fig7.tight_layout(rect=(0, 0.05, 1, 1))
    plots._save(fig7, out / "fig7_nonlinear_steady.png")
    plt.close(fig7)
    lines += [f"`nonlinear-1d-a/-b/-c`: (beta, gamma) = (-1, 0.3), (1, 1), (-2, 3), the equation of spec 4.4 [A] "
              f"(conductivity k(T)), T(x, 0) = 0, T(0) = 0, T(1) = 1, at N = {n_shown} (the paper's: 41). The reference is: "
              f"{truth or 'the problem reference'}. Time steps (explicit Euler for the particle methods, backward "
              f"Euler with Newton for FEM and EFG): {dts}.", ""]
    _img(lines, "fig6_nonlinear_transient.png", "Figure 6")
    _img(lines, "fig7_nonlinear_steady.png", "Figure 7")
    if steady_rows:
        st = pd.DataFrame(steady_rows)
        _write_csv(st, out / "fig7_steady.csv")
        rows = []
        for problem in present:
            g = st[st["problem"] == problem]
            rows.append([problem, "closed form, spec 4.4", "—"] + [f"{v:.5f}" for v in SPEC_STEADY[problem]] + ["—"])
            for _, r in g.iterrows():
                rows.append([problem, r["solver"], str(r["N"])] + [f"{r[f'T(x={x:g})']:.5f}" for x in (0.25, 0.5, 0.75)]
                            + [_e(r["max_abs_vs_closed_form"])])
        lines += ["Steady values (t = 2) at x = 0.25, 0.5, 0.75 (`fig7_steady.csv`):", "",
                  md_table(["problem", "method", "N", "x = 0.25", "x = 0.5", "x = 0.75",
                            "max abs(T - closed form)"], rows), ""]
    return lines


def _dt_text(runs: pd.DataFrame) -> str:
    """``"fo-ssph dt = 1e-4, ..."``: the time steps the runs used, per solver."""
    parts = []
    for solver, g in runs.groupby("solver", sort=False):
        dts = sorted({float(p["dt"]) for p in g["p"] if p.get("dt") is not None})
        if dts:
            parts.append(f"{solver} dt = {' and '.join(f'{v:g}' for v in dts)}")
    return ", ".join(parts) or "the solvers' defaults"


# == convergence and work-precision =============================================================
def convergence(d: Data) -> pd.DataFrame:
    """Observed orders of every solver on every problem.

    Error: the max error at the final time on the solver's own points (``max_error``),
    except on the plate, whose max error sits at the discontinuous top corners and does
    not converge: there the centre-probe error at the final time. Irregular particles:
    the median over seeds at each N. Among runs that differ only in their output times
    (the plate's Table 2 and Table 3 groups) the one with the most output times is used.
    """
    rows = []
    ok = d.runs[d.runs["status"] == "ok"].copy()
    if ok.empty:
        return pd.DataFrame()
    ok["variant"] = [json.dumps({k: v for k, v in p.items() if k != "seed"}, sort_keys=True) for p in ok["p"]]
    ok["ntimes"] = [len(t) for t in ok["times"]]
    for (problem, solver, variant), g in ok.groupby(["problem", "solver", "variant"], sort=False):
        # runs that differ only in their output times: the set with the most resolutions
        sets = {t: h for t, h in g.groupby("times", sort=False)}
        g = max(sets.values(), key=lambda h: (h["resolution"].nunique(), len(h["times"].iloc[0])))
        if g["resolution"].nunique() < 2:
            continue
        if problem == "plate":
            err = [d.probe(r.run_id, "center", r.t_final, "abs_error") for r in g.itertuples()]
            what = "centre error"
        else:
            err = list(g["max_error"].astype(float))
            what = "max error"
        g = g.assign(err=err)
        g = g.assign(cpu=g["setup_s"].astype(float) + g["solve_s"].astype(float))  # without JIT (compile once)
        per_n = g.groupby("resolution").agg(dx=("dx", "first"), err=("err", "median"), total_s=("cpu", "median"),
                                            seeds=("run_id", "count"))
        if len(per_n) < 1:
            continue
        f = metrics.observed_order(per_n["dx"], per_n["err"]) if len(per_n) >= 2 else None
        exp = g["expected_order"].dropna()
        exp = float(exp.iloc[0]) if len(exp) else None
        p = json.loads(variant)
        label = solver + ("" if p.get("distribution", "regular") == "regular" else " (irregular, median over "
                          f"{int(per_n['seeds'].max())} seeds)")
        if p.get("time_integrator") not in (None, "euler") and "time_integrator" in p:
            label += f" ({p['time_integrator']})"
        rows.append({"problem": problem, "solver": solver, "label": label, "error": what,
                     "t_final": float(g["t_final"].iloc[0]),
                     "resolutions": " ".join(str(int(n)) for n in per_n.index),
                     "dx": list(per_n["dx"]), "errors": list(per_n["err"]), "total_s": list(per_n["total_s"]),
                     "expected": exp, "alpha": f.alpha if f else math.nan, "C": f.C if f else math.nan,
                     "pairwise": " ".join(f"{a:.2f}" for a in f.pairwise) if f else "",
                     "verdict": _verdict(f, exp, p, per_n["err"]), "finest_error": float(per_n["err"].iloc[-1])})
    return pd.DataFrame(rows)


def _verdict(fit: metrics.OrderFit | None, expected: float | None, params: Mapping[str, Any],
             errors: pd.Series) -> str:
    """:func:`metrics.convergence_verdict`, implicit unless the solver steps explicitly."""
    if fit is None:
        return "n/a"
    return metrics.convergence_verdict(fit, expected, errors, metrics.implicit(params))


def _convergence_section(d: Data, conv: pd.DataFrame, out: Path, problems: Sequence[str],
                         quick: bool = False) -> list[str]:
    lines = ["## Beyond the paper: convergence and work-precision of every solver on every problem", ""]
    if conv.empty:
        return lines + ["No finished runs.", ""]
    lines += ["Observed order alpha of e = C dx^alpha (least squares over N, and between successive N) against each "
              "method's expected order; verdict `meets` when alpha >= expected - 0.3, `below` otherwise, `floor` for "
              "an implicit method whose error does not change with N (within a factor 2) or stays below 1e-6, "
              "`meets, then floor` when it reaches its order between two N and then levels off: at t = 0.1 the "
              "backward-Euler error of dt = 1e-4 (about 1e-3 on the mixed cases, 0.1 degC on the plate) is larger "
              "than the spatial error, and the 1D FEM steady states are nodally exact (errors of 1e-8 to 1e-15). "
              "Error: the max error at the "
              "final time on the method's own points against the exact solution or the reference; on the plate "
              "the centre error (its max error sits at the discontinuous corners and does not converge). Most "
              "problems end at a time where the error is small and the steady state is exact for linear "
              "elements, so a low order there can mean the error has reached the time-discretisation floor: "
              "the pairwise orders show where. Work-precision: the same error against set-up + solve time "
              "(timing figures change from run to run).", ""]
    csv = conv.drop(columns=["dx", "errors", "total_s"]).copy()
    csv["errors"] = [" ".join(f"{e:.4e}" for e in es) for es in conv["errors"]]
    _write_csv(csv, out / "convergence_all.csv")
    shown = [p for p in problems if (conv["problem"] == p).any()]
    _grid_figure(conv, shown, out / "convergence.png", "convergence")
    lines += ["![convergence of every solver on every problem](convergence.png)", ""]
    if quick:  # two resolutions and sub-second runs: the timings say little
        lines += ["(Quick study: the work-precision figure is drawn by the full study only.)", ""]
    else:
        _grid_figure(conv, shown, out / "work_precision.png", "work-precision")
        lines += ["![work-precision of every solver on every problem](work_precision.png)", ""]
    for problem in shown:
        g = conv[conv["problem"] == problem]
        rows = [[r.label, r.resolutions, f"{r.t_final:g}", fmt(r.expected), _n(r.alpha, 3), r.pairwise,
                 _e(r.finest_error), r.verdict] for r in g.itertuples()]
        lines += [f"### `{problem}`", "",
                  md_table(["solver", "N", "t", "expected", "alpha", "pairwise", f"{g['error'].iloc[0]} at finest N",
                            "verdict"], rows), ""]
    return lines


def _grid_figure(conv: pd.DataFrame, problems: Sequence[str], path: Path, kind: str) -> Path:
    """One log-log panel per problem: error against dx (with slopes 1 and 2) or against CPU time."""
    plt = plots._pyplot()
    ncol = min(4, max(1, len(problems)))
    nrow = math.ceil(len(problems) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.7 * ncol, 3.1 * nrow), squeeze=False)
    st = plots.styles(list(zip(conv["label"], conv["solver"])))
    seen: dict[str, Any] = {}
    for ax, problem in zip(axes.flat, problems):
        g = conv[conv["problem"] == problem]
        for r in g.itertuples():
            x = np.asarray(r.dx if kind == "convergence" else r.total_s, dtype=float)
            e = np.asarray(r.errors, dtype=float)
            keep = (e > 0) & (x > 0) & np.isfinite(e)
            if keep.sum() == 0:
                continue
            style = {**st[r.label], "marker": st[r.label]["marker"] or "o"}
            (h,) = ax.loglog(x[keep], e[keep], ms=3.5, lw=1.1, mfc="none", **style)
            seen.setdefault(r.label, h)
        if kind == "convergence" and len(g):
            dx = np.array(sorted({v for r in g.itertuples() for v in r.dx}))
            if dx.size >= 2:
                e0 = float(np.nanmedian([r.errors[-1] for r in g.itertuples() if r.errors[-1] > 0] or [1.0]))
                h = np.array([dx.min(), dx.max()])
                for slope, ls in ((1, ":"), (2, "--")):
                    (line,) = ax.loglog(h, e0 * (h / h[0]) ** slope, "k" + ls, lw=0.8)
                    seen.setdefault(f"slope {slope}", line)
        if kind == "convergence" and len(g):
            from matplotlib.ticker import FixedLocator, NullLocator

            dx = sorted({v for r in g.itertuples() for v in r.dx})
            ax.xaxis.set_major_locator(FixedLocator(dx))
            ax.xaxis.set_minor_locator(NullLocator())
            ax.set_xticklabels([f"1/{round(1 / v):d}" if abs(1 / v - round(1 / v)) < 1e-6 else f"{v:.3g}"
                                for v in dx], fontsize=7)
        else:
            from matplotlib.ticker import NullFormatter

            ax.xaxis.set_minor_formatter(NullFormatter())
        what = g["error"].iloc[0] if len(g) else "error"
        ax.set_title(f"{problem} (t = {g['t_final'].iloc[0]:g})" if len(g) else problem, fontsize=8)
        ax.set_xlabel("spacing dx" + (" (m)" if problem == "plate" else "") if kind == "convergence"
                      else "CPU time, set-up + solve without JIT (s)")
        ax.set_ylabel(f"{what} at the final time")
    for ax in list(axes.flat)[len(problems):]:
        ax.set_visible(False)
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=4, frameon=False, fontsize=7,
               bbox_to_anchor=(0.5, -0.02 - 0.022 * math.ceil(len(seen) / 4)))
    fig.suptitle("Observed convergence of every solver" if kind == "convergence"
                 else "Work-precision: error against CPU time (timings vary from run to run)")
    fig.tight_layout()
    plots._save(fig, path)
    plt.close(fig)
    return path


# == VTU ==========================================================================================
def write_fields(d: Data, out: Path) -> list[str]:
    """The final field of every 2D run at its problem's paper resolution: ``fields/<problem>_<solver>_N<n>.vtu``."""
    from .fields import write_vtu

    written = []
    for problem in ("mixed-2d-dirichlet", "mixed-2d-neumann", "plate"):
        runs = d.select(problem)
        ok = runs[runs["status"] == "ok"]
        n = _finest(ok, PAPER_N[problem])
        if n is None:
            continue
        for solver in d.solvers(problem):
            sel = ok[(ok["solver"] == solver) & (ok["resolution"] == n)]
            if sel.empty:
                continue
            # the run with the most output times (the plate's Table 2 group)
            rid = sel.loc[sel["times"].map(len).idxmax(), "run_id"]
            f = d.fields(rid)
            if f is None or np.asarray(f["points"]).shape[0] != 2:
                continue
            t_end = float(f["times"][-1])
            data = {f"T t={t_end:g}": f["values"][-1]}
            if "exact" in f:
                data[f"exact t={t_end:g}"] = f["exact"][-1]
                data[f"error t={t_end:g}"] = f["values"][-1] - f["exact"][-1]
            name = f"fields/{problem}_{solver}_N{n}.vtu"
            write_vtu(out / name, f["points"], data)
            written.append(name)
    if not written:
        return []
    return ["## Fields for ParaView", "",
            "The final 2D field of every method at the paper's resolution (point arrays `T t=...`, `exact t=...`, "
            "`error t=...`), on the Delaunay triangulation of the method's points (VTU via meshio):", "",
            ", ".join(f"[`{Path(w).name}`]({w})" for w in written), ""]


# == the summary ==================================================================================
def _summary(checks: list[Check], d: Data, quick: bool, tol: Tolerances, early: str = "",
             conv: pd.DataFrame | None = None) -> list[str]:
    counts = d.runs["status"].value_counts()
    parts = ", ".join(f"{int(counts[s])} {s}" for s in ("ok", "skipped", "unavailable", "error", "diverged", "timeout")
                      if s in counts)
    good = [c for c in checks if c.passed]
    bad_expected = [c for c in checks if not c.passed and c.expected]
    bad_known = [c for c in checks if not c.passed and not c.expected]
    lines = ["## Summary", "",
             f"{len(d.runs)} runs ({parts}); the generic per-problem tables of every run are in "
             "[`all-runs.md`](all-runs.md). "
             + ("**Quick study**: coarse resolutions (N = 11, 21), fewer seeds; the comparisons with the paper's "
                "81 x 81 numbers then hold only to the wider tolerances below." if quick else ""), ""]
    sections = list(dict.fromkeys(c.section for c in checks))
    n_inside = sum(1 for c in checks if c.section == "Table 1" and "range" in c.what and c.passed)
    n_cells = sum(1 for c in checks if c.section == "Table 1" and "range" in c.what)
    tol_text = {
        "Table 1": f"our least-squares fit of the paper's own Table 1 gives spec 4.1's alpha (to {tol.fit_alpha:g}) "
                   f"and C (to {100 * tol.fit_C_rel:g} %, plus the rounding of the printed digit); the paper's Ae "
                   f"lies inside the range of our draws of the irregular particles in {n_inside} of {n_cells} "
                   "cells (N x t)",
        "Table 2": f"the plate centre of FO-SSPH and EFG against the paper's to {tol.plate_paper:g} degC for "
                   f"t <= 0.5 s and {tol.steady_paper:g} degC at t = 10 s; every paper method against the exact "
                   f"value to {tol.plate_exact:g} degC (for t = 10 s: {tol.steady_paper:g}); the t = 10 s stand-in "
                   f"settled, abs(T(10) - T(5)) <= {tol.steady_transient:g} degC; our exact values against "
                   "spec 4.3's digits",
        "Figure 3": f"FO-SSPH along the paper's profile lines within {tol.mixed_line:g} of the exact solution "
                    "(max over the line and the three times); the exact values against spec 5.2",
        "Figure 7": f"the steady states: FO-SSPH within {tol.nonlinear_steady:g} of the closed form (max over "
                    "the line); the closed form against spec 4.4's digits, i.e. the concave (a) and bulging (b, c) "
                    "shapes of the paper's Fig. 7",
    }
    lines += [f"**What reproduces** ({len(good)} of {len(checks)} checks pass; each one with its numbers in "
              "[`checks.csv`](checks.csv)):", ""]
    for section in sections:
        cs = [c for c in checks if c.section == section]
        k = sum(c.passed for c in cs)
        lines.append(f"- {section} ({k} of {len(cs)} checks pass): {tol_text.get(section, '')}.")
    lines.append("")
    if bad_expected:
        lines += ["**What does not reproduce although it should** (a bug to find, not a tolerance to widen):", ""]
        lines += [f"- {c.section}: {c.what}: ours {_n(c.ours, 6)}, reference {_n(c.reference, 6)}, difference "
                  f"{_n(c.difference, 3)} > {c.tolerance:g}" for c in bad_expected]
        lines.append("")
    if conv is not None and not conv.empty:
        counts = conv["verdict"].value_counts()
        below = conv[conv["verdict"] == "below"]
        lines += ["**Beyond the paper**: observed orders of every solver on every problem (section at the end): "
                  + ", ".join(f"{int(counts[v])} {v}" for v in ("meets", "meets, then floor", "below", "floor", "n/a")
                        if v in counts)
                  + ". `below`: " + ("; ".join(f"{r.label} on {r.problem} (alpha {r.alpha:.2f}, expected "
                                               f"{r.expected:g})" for r in below.itertuples()) or "none")
                  + " (the pairwise orders in the section show where a time-step error takes over).", ""]
    lines += ["**What does not reproduce, and why** (failed checks the spec does not expect to pass, then the "
              "known differences):", ""]
    grouped: dict[tuple[str, str], list[Check]] = {}
    for c in bad_known:
        grouped.setdefault((c.section, c.why), []).append(c)
    for (section, why), cs in grouped.items():
        items = "; ".join(c.short or (f"{c.what.split(':')[0]}: ours {_n(c.ours, 6)}"
                                      + (f", paper {_n(c.reference, 6)}" if c.reference else "")) for c in cs)
        lines.append(f"- {section}: {items}. Why: {why}.")
    lines += [
        "- Table 2 at t = 0.01 s: the paper's FO-SSPH (0.358) and EFG (0.365) lie above the exact 0.325; "
        + (f"ours do too ({early})" if early else "ours were not run")
        + ": at t = 0.01 s the front is steep and the error is the discretisation's, not a misprint.",
        "- Table 2 at t = 10 s comes from backward Euler at dt = 0.01 s on each method's own semi-discrete "
        "system, not from 10^6 explicit steps: the fast modes are gone in either, and the slow ones that the "
        "split methods keep (above) are integrated accurately at that step.",
        "- Table 3: other hardware and, above all, other linear algebra (sparse LU here; dense solves in the "
        "paper, whose times grow as N^3, spec 3.4): the absolute times and the FEM / FO-SSPH ratio do not carry "
        "over; see the Table 3 section for the measured split.",
        "- Parameters the paper does not state are the spec's assumptions [A]: dt = 1e-5 (spec 2.4), the cubic "
        "spline kernel and uniform volumes (2.1), corner values of the plate (4.3), FEM/EFG meshes and dt "
        "(3.4, 3.5), the nonlinear equation (4.4).", ""]
    return lines


def _checks_table1(t1: pd.DataFrame, fit: pd.DataFrame, checks: list[Check], tol: Tolerances) -> None:
    fo = t1[(t1["solver"] == "fo-ssph") & t1["paper"].notna()]
    for r in fo.itertuples():
        if r.seeds == 0:
            continue
        # inside the range of our draws: distance 0; else the factor by which it lies outside, minus 1
        outside = max(r.min / r.paper, r.paper / r.max, 1.0) - 1.0 if r.paper > 0 and r.max > 0 else math.inf
        checks.append(Check("Table 1", f"FO-SSPH irregular, N = {r.N}, t = {r.t:g}: the paper's Ae "
                            f"{r.paper:.3e} against the range [{r.min:.2e}, {r.max:.2e}] of our {r.seeds} draws "
                            "(factor outside it, minus 1)", outside, 0.0, 0.0, expected=False,
                            short=f"N = {r.N}, t = {r.t:g}: paper {r.paper:.2e} outside our [{r.min:.2e}, {r.max:.2e}]",
                            why="the irregular-particle recipe and the paper's draw are not legible (spec 4.1 [A], "
                                "open item 7.3), and which cells fall outside the range of a handful of draws "
                                "changes with the draws; the fits below compare the trends"))
    pf = fit[(fit["solver"] == "fo-ssph") & (fit["source"] == "paper")]
    for r in pf.itertuples():
        a, c = SPEC_TABLE1_FIT[round(r.t, 12)]
        checks.append(Check("Table 1", f"fit of the paper's Table 1 at t = {r.t:g}: alpha against spec 4.1", r.alpha, a,
                            tol.fit_alpha + 0.005))
        checks.append(Check("Table 1", f"fit of the paper's Table 1 at t = {r.t:g}: C against spec 4.1", r.C, c,
                            tol.fit_C_rel + 0.5 * 10 ** (math.floor(math.log10(c)) - 1) / c, relative=True))


# == the entry point ==============================================================================
def write(out: str | Path, study: Any, spec: Any) -> Path:
    """Write ``report.md`` and its tables, figures and fields into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    d = Data(study)
    published = None
    if spec is not None and getattr(spec, "published", None) is not None and Path(spec.published).exists():
        published = pd.read_csv(spec.published)
    quick = _is_quick(out, d)
    tol = QUICK if quick else FULL
    checks: list[Check] = []
    body: list[str] = []
    problems = [p for p in ("slab-1d", "mixed-2d-dirichlet", "mixed-2d-neumann", "plate", *NONLINEAR)
                if p in set(d.runs["problem"])] + sorted(set(d.runs["problem"]) - set(PAPER_N))

    t1, fit = table1(d, published)
    if not t1.empty:
        _write_csv(t1, out / "table1.csv")
        _write_csv(fit, out / "table1_fit.csv")
        _checks_table1(t1, fit, checks, tol)
    body += _table1_section(d, t1, fit, out, tol)
    body += figure2(d, out)
    body += figure3(d, out, checks, tol)
    body += figure4(d, out, quick)
    t2 = table2(d, published)
    body += _table2_section(d, t2, published, out, checks, tol, quick)
    body += figure5(d, out, quick)
    body += _table3_section(table3(d, published), d, out)
    body += figure6_7(d, out, checks, tol)
    conv = convergence(d)
    body += _convergence_section(d, conv, out, problems, quick)
    body += write_fields(d, out)

    pd.DataFrame([{"section": c.section, "check": c.what, "ours": c.ours, "reference": c.reference,
                   "difference": c.difference, "relative": c.relative, "tolerance": c.tolerance,
                   "passed": c.passed, "expected": c.expected, "why_not": c.why} for c in checks]
                 ).to_csv(out / "checks.csv", index=False, float_format="%.10g")
    title = getattr(spec, "title", "Jiang et al. (2011) reproduced") + (" (quick)" if quick else "")
    head = [f"# {title}", ""]
    if getattr(spec, "intro", ""):
        head += [spec.intro, ""]
    head += ["Paper: Jiang T., Ouyang J., Li X.-J., Zhang L., Ren J.-L., *Acta Phys. Sin.* 60(9) 090206 (2011). "
             "Method specification with every assumption [A]: `shared/paper/method-spec.md` (\"spec\" below). "
             "Regenerate with `make run-all` (or `heatbench report DIR` from `results.sqlite`).", ""]
    early = ""
    if not t2.empty and "T(0.01)" in t2:
        n2 = PAPER_N["plate"] if PAPER_N["plate"] in set(t2["N"]) else int(t2["N"].max())
        at = t2[(t2["N"] == n2) & t2["solver"].isin(["fo-ssph", "efg"])]
        early = ", ".join(f"{s_} {v:.3f}" for s_, v in zip(at["solver"], at["T(0.01)"]) if np.isfinite(v))
        early = f"{early} at N = {n2}" if early else ""
    lines = head + _summary(checks, d, quick, tol, early, conv) + body
    path = out / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def _is_quick(out: Path, d: Data) -> bool:
    """A quick study: its title says so (study.json), or the slab never ran at the paper's N = 121."""
    meta = out / "study.json"
    if meta.exists():
        try:
            return "(quick)" in json.loads(meta.read_text()).get("title", "")
        except (OSError, ValueError):
            pass
    slab = d.runs[d.runs["problem"] == "slab-1d"]
    return not slab.empty and int(slab["resolution"].max()) < 121
