"""The report of the reproduction: every table and figure of the paper, ours beside the paper's.

Registered as the report writer ``"jiang2011"`` (``report = "jiang2011"`` in ``study.toml``)
and called after the generic per-problem report (``all-runs.md``) as
``write(out, study, spec) -> out / "report.md"``.

Markdown only: the numbers come from :mod:`.tables`, the verdicts from :mod:`.checks`, the
figures from :mod:`.figures` and the prose from ``text.md``. Everything is computed from the
data of the study (``study.runs``, ``study.values``, the stored fields) and the published
tables (``spec.published``), so it works for whichever solvers ran, and ``heatbench report
DIR`` rewrites the same files for a quick or a full study.

Files written beside ``report.md``: one CSV per table (``table1.csv``, ``table1_fit.csv``,
``table2.csv``, ``table2_all.csv``, ``table2_differences.csv``, ``table3.csv``,
``fig3_line_errors.csv``, ``fig7_steady.csv``, ``convergence_all.csv``, ``checks.csv``), the
PNG figures, and ``fields/*.vtu`` (the final 2D field of every method at the paper's
resolution). Apart from the timing columns (Table 3, ``total_s``) and the work-precision
figure, the files do not change from one run to the next: rows are sorted, numbers
formatted with fixed precision, and figures carry no dates.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from comparison import metrics, plots
from comparison.checks import Check, checks_frame
from comparison.query import RunQuery, finest
from comparison.registry import get_problem, register_report
from comparison.report import (
    TOLERANCES,
    concurrency_counts,
    cost_table,
    fmt,
    md_table,
    solution_scale,
    work_precision_table,
)

from . import figures, tables
from .checks import FULL, QUICK, Tolerances, figure3_checks, figure7_checks, table1_checks, table2_checks
from .tables import (
    MIXED,
    MIXED_TIMES,
    PAPER_N,
    PROBLEMS,
    SPEC_STEADY,
    SPEC_TABLE1_FIT,
    STEADY_X,
    T1_TIMES,
    T2_COLUMNS,
    T2_TIMES,
    num,
    sci,
)
from .text import text

if TYPE_CHECKING:  # annotations only
    from comparison.harness import Study
    from comparison.studyfile import StudySpec

Lines = list[str]


@register_report("jiang2011")
def write(out: Path, study: Study, spec: StudySpec) -> Path:
    """Write ``report.md`` and its tables, figures and fields into ``out``; return the path of ``report.md``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paper, beyond = tables.split(study, spec)  # the paper's groups, and the groups beyond it
    q, b = tables.query(paper), tables.query(beyond)
    published = _published(spec)
    quick = _is_quick(out, q)
    tol = QUICK if quick else FULL
    # the figures drawn in other processes first, so that they are drawn while the tables are made
    drawings = plots.Drawings()
    figure2 = _figure2_section(q, out, drawings)
    figure4, figure5 = _figure4_section(q, out, quick, drawings), _figure5_section(q, out, quick, drawings)
    conv = tables.convergence(q)
    space = tables.convergence(b) if not b.runs.empty else pd.DataFrame()
    space_lines = _space_section(space, out, _problems(b) if not b.runs.empty else [], drawings)
    conv_lines = _convergence_section(conv, out, _problems(q), quick, drawings)
    checks: list[Check] = []
    t1, fit, t2 = tables.table1(q, published), pd.DataFrame(), tables.table2(q, published)
    if not t1.empty:
        fit = tables.table1_fit(q, t1, published)
        _csv(t1, out / "table1.csv")
        _csv(fit, out / "table1_fit.csv")
        checks += table1_checks(t1, fit, tol)
    errors = tables.line_errors(q)
    checks += figure3_checks(q, errors, tol)
    checks += table2_checks(t2, published, tol)
    steady = tables.steady_states(q)
    checks += figure7_checks(q, steady, tol)
    temporal = tables.temporal(beyond)
    matched = tables.table3_matched(q, b, published)
    body = [*_table1_section(t1, fit), *figure2, *_figure3_section(q, out, errors, drawings), *figure4,
            *_table2_section(q, t2, published, out), *figure5,
            *_table3_section(tables.table3(q, published), q, out), *_table3_matched_section(matched, out),
            *_figures6_7_section(q, out, steady, drawings), *space_lines,
            *_cost_section(beyond, out), *_temporal_section(temporal, out), *conv_lines, *_fields_section(q, out)]
    checks_frame(checks).to_csv(out / "checks.csv", index=False, float_format="%.10g")
    drawings.wait()  # the page made of report.md holds the PNGs
    lines = (_head(spec, quick) + _summary(checks, q, quick, tol, tables.plate_early(t2), conv, space, temporal, b.runs)
             + _resolved(body))
    path = out / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path


def _published(spec: StudySpec | None) -> pd.DataFrame | None:
    path = getattr(spec, "published", None)
    return pd.read_csv(path) if path is not None and Path(path).exists() else None


def _is_quick(out: Path, q: RunQuery) -> bool:
    """A quick study: its title says so (study.json), or the slab never ran at the paper's N = 121."""
    meta = out / "study.json"
    if meta.exists():
        try:
            return "(quick)" in json.loads(meta.read_text()).get("title", "")
        except (OSError, ValueError):
            pass
    slab = q.runs[q.runs["problem"] == "slab-1d"]
    return not slab.empty and int(slab["resolution"].max()) < 121


def _problems(q: RunQuery) -> list[str]:
    """The problems that ran: the paper's in its order, then any other."""
    ran = set(q.runs["problem"])
    return [p for p in PROBLEMS if p in ran] + sorted(ran - set(PAPER_N))


def _csv(df: pd.DataFrame, path: Path, float_format: str = "%.10g") -> None:
    df.to_csv(path, index=False, float_format=float_format)


def _img(name: str, alt: str) -> Lines:
    return [f"![{alt}]({name})", ""]


def _convergence_grid(conv: pd.DataFrame, out: Path, problems: Sequence[str], stem: str, drawings: plots.Drawings,
                      alt: str, csv: str | None = None) -> tuple[list[str], Lines]:
    """The printed convergence table as ``{csv or stem}.csv`` and the grid of every problem that has rows as
    ``{stem}.png`` (drawn by ``drawings``): the problems shown, and the figure's lines."""
    _csv(tables.convergence_printed(conv), out / f"{csv or stem}.csv")
    shown = [p for p in problems if (conv["problem"] == p).any()]
    drawings.submit(figures.convergence_grid, conv, shown, out / f"{stem}.png", "convergence")
    return shown, _img(f"{stem}.png", alt)


@dataclass(frozen=True)
class _Later:
    """Lines that tell how figures still being drawn came out: made by ``make()`` once they are."""

    make: Callable[[], Lines]


def _resolved(body: Sequence[str | _Later]) -> Lines:
    """The lines of ``body``, each :class:`_Later` made in its place (call once the figures are drawn)."""
    return [line for item in body for line in (item.make() if isinstance(item, _Later) else [item])]


# == head and summary =============================================================================
def _head(spec: StudySpec | None, quick: bool) -> Lines:
    title = getattr(spec, "title", "Jiang et al. (2011) reproduced") + (" (quick)" if quick else "")
    head = [f"# {title}", ""]
    if getattr(spec, "intro", ""):
        head += [spec.intro, ""]
    return head + [text("head"), ""]


def _summary(checks: list[Check], q: RunQuery, quick: bool, tol: Tolerances, early: str, conv: pd.DataFrame,
             space: pd.DataFrame | None = None, temporal: pd.DataFrame | None = None,
             space_runs: pd.DataFrame | None = None) -> Lines:
    """The summary; ``space_runs``: the runs beyond the paper (counted with the paper's)."""
    every = q.runs if space_runs is None else pd.concat([q.runs, space_runs], ignore_index=True)
    counts = every["status"].value_counts()
    statuses = ", ".join(f"{int(counts[s])} {s}" for s in ("ok", "skipped", "unavailable", "error", "diverged",
                                                           "timeout") if s in counts)
    lines = ["## Summary", "",
             text("summary-runs", runs=len(every), statuses=statuses) + " " + (text("summary-quick") if quick else ""),
             ""]
    lines += _reproduces(checks, tol)
    failed = [c for c in checks if not c.passed and c.expected]
    if failed:
        lines += ["**What does not reproduce although it should** (a bug to find, not a tolerance to widen):", ""]
        lines += [f"- {c.section}: {c.what}: ours {num(c.ours, 6)}, reference {num(c.reference, 6)}, difference "
                  f"{num(c.difference, 3)} > {c.tolerance:g}" for c in failed]
        lines.append("")
    if space is not None and not space.empty:
        lines += [_beyond_space(space), ""]
    if temporal is not None and not temporal.empty:
        lines += [_beyond_time(temporal), ""]
    if not conv.empty:
        lines += [_beyond(conv), ""]
    return lines + _known_differences(checks, early)


def _reproduces(checks: list[Check], tol: Tolerances) -> Lines:
    """What reproduces: per section, the checks that pass and the tolerances they use."""
    cells = [c for c in checks if c.section == "Table 1" and "range" in c.what]
    values = dataclasses.asdict(tol) | {"fit_C_percent": 100 * tol.fit_C_rel, "inside": sum(c.passed for c in cells),
                                        "cells": len(cells)}
    good = sum(c.passed for c in checks)
    lines = [f"**What reproduces** ({good} of {len(checks)} checks pass; each one with its numbers in "
             "[`checks.csv`](checks.csv)):", ""]
    for section in dict.fromkeys(c.section for c in checks):
        cs = [c for c in checks if c.section == section]
        name = "tolerance-" + section.lower().replace(" ", "")
        lines.append(f"- {section} ({sum(c.passed for c in cs)} of {len(cs)} checks pass): {text(name, **values)}.")
    return lines + [""]


def _verdict_counts(conv: pd.DataFrame) -> str:
    counts = conv["verdict"].value_counts()
    return ", ".join(f"{int(counts[v])} {v}" for v in ("meets", "still rising", "meets, then floor", "below", "floor",
                                                       "n/a") if v in counts)


def _beyond(conv: pd.DataFrame) -> str:
    below = conv[conv["verdict"] == "below"]
    named = "; ".join(f"{r.label} on {r.problem} (alpha {r.alpha:.2f}, expected {r.expected:g})"
                      for r in below.itertuples()) or "none"
    return (f"**Beyond the paper, at the paper's time steps**: observed orders of every solver on every problem "
            f"(section at the end): {_verdict_counts(conv)}. `below`: {named} (the pairwise orders in the section show "
            "where a time-step error takes over).")


def _beyond_space(space: pd.DataFrame) -> str:
    claimed = space[space["expected"].notna()]
    named = "; ".join(f"{r.label} on {r.problem} ({r.verdict}, alpha {r.alpha:.2f}, expected {r.expected:g})"
                      for r in claimed.itertuples() if r.verdict != "meets") or "none"
    return (f"**Beyond the paper, time-converged**: every method at its spatial order, its time error kept below the "
            f"spatial one (section \"time-converged spatial orders\"): {_verdict_counts(space)}; of the "
            f"{len(claimed)} with an expected order, not `meets`: {named}.")


def _beyond_time(temporal: pd.DataFrame) -> str:
    items = "; ".join(f"{r.label}: {r.alpha:.2f} (expected {r.expected:g}, {r.verdict})" for r in temporal.itertuples())
    return f"**Temporal orders** (dt sweeps at one resolution, section \"temporal orders\"): {items}."


def _known_differences(checks: list[Check], early: str) -> Lines:
    """The failed checks not expected to pass, grouped by their reason; then the known differences."""
    lines = ["**What does not reproduce, and why** (failed checks the spec does not expect to pass, then the "
             "known differences):", ""]
    grouped: dict[tuple[str, str], list[Check]] = {}
    for c in checks:
        if not c.passed and not c.expected:
            grouped.setdefault((c.section, c.why), []).append(c)
    for (section, why), cs in grouped.items():
        items = "; ".join(c.short or (f"{c.what.split(':')[0]}: ours {num(c.ours, 6)}"
                                      + (f", paper {num(c.reference, 6)}" if c.reference else "")) for c in cs)
        lines.append(f"- {section}: {items}. Why: {why}.")
    ours = f"ours do too ({early})" if early else "ours were not run"
    return lines + text("known-differences", ours=ours).splitlines() + [""]


# == Table 1 and Figure 2 =========================================================================
def _table1_section(t1: pd.DataFrame, fit: pd.DataFrame) -> Lines:
    lines = ["## Table 1: the 1D slab on irregular particles (absolute error at x = 0.5)", ""]
    if t1.empty:
        return lines + ["No slab-1d runs in this study.", ""]
    lines += [text("table1", seeds=int(t1["seeds"].max())), ""]
    fo = t1[t1["solver"] == "fo-ssph"]
    if not fo.empty:
        lines += ["### FO-SSPH, paper and ours", "",
                  md_table(["N", "dx", "t", "paper Ae", "ours: median", "min", "max", "seeds", "paper in [min, max]",
                            "paper / median", "regular particles"], [_table1_row(r) for r in fo.itertuples()]), ""]
    if not fit[fit["solver"] == "fo-ssph"].empty:
        lines += ["### The fit Ae = C dx^alpha per time (least squares over N)", "",
                  md_table(["t", "paper: alpha", "paper: C", "spec 4.1: alpha", "spec 4.1: C", "ours (median): alpha",
                            "ours (median): C", "ours: alpha per seed", "regular: alpha", "regular: C"],
                           _fit_rows(fit[fit["solver"] == "fo-ssph"])), "",
                  text("table1-fit"), ""]
    others = [s for s in t1["solver"].unique() if s != "fo-ssph"]
    if others:
        lines += ["### The same table for every other solver", "", text("table1-others"), ""]
        for solver in others:
            lines += [f"**{solver}**", "", md_table(["N"] + [f"t = {t:g}" for t in T1_TIMES],
                                                    _other_rows(t1[t1["solver"] == solver], fit[fit["solver"] == solver])),
                      ""]
    return lines


def _table1_row(r: tuple) -> list:
    inside = (r.min <= r.paper <= r.max) if np.isfinite(r.paper) and np.isfinite(r.min) else None
    return [r.N, f"{r.dx:.8f}", f"{r.t:g}", sci(r.paper),
            *[sci(v) if np.isfinite(v) else r.irregular_status for v in (r.median, r.min, r.max)], r.seeds,
            "—" if inside is None else ("yes" if inside else "no"),
            num(r.paper / r.median, 3) if np.isfinite(r.paper) and r.median > 0 else "—",
            sci(r.regular) if np.isfinite(r.regular) else r.regular_status]


def _alpha_C(f: pd.DataFrame, source: str) -> list[str]:
    """The cells alpha, C of one fit (rows indexed by source), or em dashes."""
    if source not in f.index:
        return ["—", "—"]
    return [f"{f.loc[source, 'alpha']:.2f}", f"{f.loc[source, 'C']:.3g}"]


def _fit_rows(fo_fit: pd.DataFrame) -> list[list]:
    rows = []
    for t in T1_TIMES:
        f = fo_fit[fo_fit["t"] == t].set_index("source")
        alpha, c = SPEC_TABLE1_FIT.get(t, (np.nan, np.nan))
        seeds = (f"{f.loc['per seed', 'alpha']:.2f} to {f.loc['per seed', 'alpha_max']:.2f}"
                 if "per seed" in f.index else "—")
        rows.append([f"{t:g}", *_alpha_C(f, "paper"), f"{alpha:.2f}", f"{c:.3g}", *_alpha_C(f, "median"), seeds,
                     *_alpha_C(f, "regular")])
    return rows


def _other_rows(g: pd.DataFrame, fit: pd.DataFrame) -> list[list]:
    """Per N: median [min, max] / regular per time; then the orders of the median and the regular runs."""
    rows = []
    for n, h in g.groupby("N", sort=True):
        rows.append([str(n)] + [_other_cell(h[h["t"] == t]) for t in T1_TIMES])
    orders = ["alpha"]
    for t in T1_TIMES:
        f = fit[fit["t"] == t].set_index("source")
        a, b = (f"{f.loc[s, 'alpha']:.2f}" if s in f.index else "—" for s in ("median", "regular"))
        orders.append(f"{a} / {b}")
    return rows + [orders]


def _other_cell(r: pd.DataFrame) -> str:
    if r.empty:
        return "not run"
    r = r.iloc[0]
    irr = (f"{r['median']:.2e} [{r['min']:.1e}, {r['max']:.1e}]" if np.isfinite(r["median"])
           else ("n/a" if r["irregular_status"] == "not run" else r["irregular_status"]))
    reg = f"{r['regular']:.2e}" if np.isfinite(r["regular"]) else r["regular_status"]
    return f"{irr} / {reg}"


def _figure2_section(q: RunQuery, out: Path, drawings: plots.Drawings) -> Lines:
    lines = ["## Figure 2: slab profiles, FO-SSPH and SPH against the exact solution", ""]
    n = figures.figure2(q, out, drawings)
    if n is None:
        return lines + ["No slab-1d runs finished.", ""]
    return lines + [text("figure2", n=n), ""] + _img("fig2_slab_profiles.png", "Figure 2")


# == Figures 3 and 4 ==============================================================================
def _figure3_section(q: RunQuery, out: Path, errors: pd.DataFrame, drawings: plots.Drawings) -> Lines:
    lines = ["## Figure 3: profiles with mixed boundary conditions", ""]
    if figures.figure3(q, out, drawings) is None:
        return lines + ["No mixed-boundary runs finished.", ""]
    lines += [text("figure3"), ""] + _img("fig3_mixed_profiles.png", "Figure 3")
    if errors.empty:
        return lines
    _csv(errors, out / "fig3_line_errors.csv")
    rows = []
    for (problem, solver), g in errors.groupby(["problem", "solver"], sort=False):
        at = {float(t): v for t, v in zip(g["t"], g["max_abs_error"])}
        rows.append([problem, solver, int(g["N"].iloc[0])] + [sci(at[t]) if t in at else "—" for t in MIXED_TIMES])
    return lines + ["Max abs(error) along the profile line (`fig3_line_errors.csv`):", "",
                    md_table(["problem", "solver", "N"] + [f"t = {t:g}" for t in MIXED_TIMES], rows), ""]


def _figure4_section(q: RunQuery, out: Path, quick: bool, drawings: plots.Drawings) -> list[str | _Later]:
    lines: list[str | _Later] = ["## Figure 4: temperature fields with mixed boundary conditions", ""]
    for problem, _, caption in MIXED:
        n = finest(q.select(problem), PAPER_N[problem])
        if n is None:
            lines += [f"`{problem}`: no run finished.", ""]
            continue
        lines += [f"### `{problem}` ({caption.split(',')[0]}), N = {n}", ""]
        drawn = figures.field_figures(q, out, problem, MIXED_TIMES, n, "(-)", f"fig4_{problem}",
                                      f"FO-SSPH and its error, N = {n}", every_method=not quick, drawings=drawings)
        lines.append(_Later(partial(_fields_lines, drawn)))
    return lines


def _fields_lines(drawn: figures.FieldFigures) -> Lines:
    """The back end's note (once the figures are drawn), the field figures, and what the quick study leaves out."""
    backend = "pyvista (VTK, off-screen)" if drawn.backend == "pyvista" else "matplotlib"
    lines = [text("fields-rendered", backend=backend), ""] if drawn.backend else []
    for name, alt in drawn.images:
        lines += _img(name, alt)
    return lines + ([text("fields-quick"), ""] if drawn.quick else [])


# == Table 2 and Figure 5 =========================================================================
def _table2_section(q: RunQuery, t2: pd.DataFrame, published: pd.DataFrame | None, out: Path) -> Lines:
    lines = ["## Table 2: plate centre temperature (degC)", ""]
    if t2.empty:
        return lines + ["No plate runs in this study.", ""]
    n = tables.table2_resolution(t2)
    printed = tables.table2_printed(q, t2, published)
    rows = [[f"**{r.method}**" if r.highlight else r.method, *list(r)[2:-1]] for r in printed.itertuples()]
    coarser = "" if n == PAPER_N["plate"] else "; quick study: coarser"
    lines += [text("table2", n=n, coarser=coarser), "",
              md_table(["method", "N"] + [f"t = {t:g} s" for t in T2_TIMES] + ["abs(T(10) - T(5))"], rows), ""]
    differences = tables.table2_differences(t2, published)
    lines += ["Differences (degC; `table2_differences.csv`):", "",
              md_table(["solver", ""] + [f"t = {t:g}" for t in T2_TIMES], differences.to_numpy().tolist()), "",
              "Every solver at every resolution: `table2_all.csv`.", ""]
    differences.to_csv(out / "table2_differences.csv", index=False)
    _csv(t2, out / "table2_all.csv")
    printed[T2_COLUMNS].to_csv(out / "table2.csv", index=False)
    return lines


def _figure5_section(q: RunQuery, out: Path, quick: bool, drawings: plots.Drawings) -> list[str | _Later]:
    lines = ["## Figure 5: plate temperature fields", ""]
    n = finest(q.select("plate", has_time=0.001), PAPER_N["plate"])
    if n is None:
        return lines + ["No plate run finished.", ""]
    drawn = figures.field_figures(q, out, "plate", (0.01, 0.05, 0.1, 0.5), n, "(degC)", "fig5_plate",
                                  f"FO-SSPH and its error, N = {n}", every_method=not quick, drawings=drawings)
    return [*lines, text("figure5", n=n), "", _Later(partial(_fields_lines, drawn))]


# == Table 3 ======================================================================================
def _table3_section(t3: pd.DataFrame, q: RunQuery, out: Path) -> Lines:
    lines = ["## Table 3: CPU time on the plate (seconds)", ""]
    if t3.empty:
        return lines + ["No timing runs (plate to t = 0.1 s) in this study.", ""]
    t3.to_csv(out / "table3.csv", index=False, float_format="%.6g")
    rows = []
    for r in t3.itertuples():
        missing = r.status if r.status != "ok" else "—"  # a time a failed run does not have: its status
        rows.append([r.solver, f"{r.N} x {r.N}", *[_time(v, missing) for v in (r.setup_s, r.solve_s, r.jit_s, r.total_s)],
                     fmt(r.steps) if np.isfinite(r.steps) else missing, _time(r.paper_s, "—"),
                     _time(r.ours_over_paper, missing if np.isfinite(r.paper_s) else "—"),
                     _time(r.ours_over_fo_ssph, missing), _time(r.paper_over_fo_ssph, "—")])
    return lines + [text("table3"), "",
                    md_table(["solver", "N", "set-up", "solve", "JIT", "total", "steps", "paper", "ours / paper",
                              "ours / ours fo-ssph", "paper / paper FO-SSPH"], rows), ""] + _machine(q)


def _table3_matched_section(t: pd.DataFrame, out: Path) -> Lines:
    lines = ["### Table 3 at matched accuracy: the CPU time to reach FO-SSPH's Table 2 error", ""]
    if t.empty:
        return lines + ["No FO-SSPH plate run at t = 0.1 s to match.", ""]
    t.to_csv(out / "table3_matched.csv", index=False, float_format="%.6g")
    rows = []
    for r in t.itertuples():
        found = r.reached != "not reached"
        rows.append([r.solver, r.variant, r.runs, r.errors, r.cpu, r.reached,
                     fmt(r.N, "f2") if found and r.reached == "interpolated" else (fmt(int(r.N)) if found else "—"),
                     sci(r.dt) if found and np.isfinite(r.dt) else "—", _time(r.cpu_s, "—"), _time(r.paper_s, "—"),
                     _time(r.ours_over_fo_ssph, "—"), _time(r.paper_over_fo_ssph, "—")])
    return lines + [text("table3-matched", target=sci(float(t["target"].iloc[0]))), "",
                    md_table(["solver", "time stepping", "N run", "centre error at t = 0.1", "CPU (s)", "target",
                              "N at target", "dt at target", "CPU at target (s)", "paper (81 x 81, s)",
                              "ours / ours fo-ssph", "paper / paper FO-SSPH"], rows), ""]


def _space_section(space: pd.DataFrame, out: Path, problems: Sequence[str], drawings: plots.Drawings) -> Lines:
    lines = ["## Beyond the paper: time-converged spatial orders", ""]
    if space.empty:
        return lines + ["No time-converged runs in this study.", ""]
    lines += [text("beyond-space"), ""]
    shown, grid = _convergence_grid(space, out, problems, "convergence_time_converged", drawings,
                                    "time-converged convergence of every solver on every problem")
    lines += grid
    for problem in shown:
        lines += [f"### `{problem}` (time-converged)", "", _order_table(space[space["problem"] == problem]), ""]
    return lines


def _order_table(g: pd.DataFrame) -> str:
    """One problem's rows of :func:`tables.convergence` as a markdown table."""
    rows = [[r.label, r.resolutions, f"{r.t_final:g}", fmt(r.expected), num(r.alpha, 3), r.pairwise,
             sci(r.finest_error), sci(r.gci), num(r.asymptotic, 3), r.verdict] for r in g.itertuples()]
    return md_table(["solver", "N", "t", "expected", "alpha", "pairwise", f"{g['error'].iloc[0]} at finest N",
                     "GCI (finest pair)", "asymptotic ratio", "verdict"], rows)


def _cost_section(beyond: Study, out: Path) -> Lines:
    """Per problem of the time-converged groups, the CPU time each method needs to reach 1e-2, 1e-3 and
    1e-4 of the solution's scale (``comparison.report.cost_table`` on its work-precision curve)."""
    lines = ["## Beyond the paper: cost to reach a tolerance", ""]
    runs = beyond.runs[beyond.runs["status"] == "ok"] if not beyond.runs.empty else beyond.runs
    if runs.empty:
        return lines + ["No time-converged runs in this study.", ""]
    lines += [text("beyond-cost"), ""]
    frames = []
    for problem, g in runs.groupby("problem", sort=False):
        error = metrics.error_norm(get_problem(problem))
        g = g[g.groupby(["solver", "params"])["resolution"].transform("nunique") > 1]  # dt sweeps at one N: no curve
        wp = work_precision_table(g, error)
        wp = wp[wp.groupby("label")["resolution"].transform("nunique") > 1]  # a curve needs two resolutions
        if wp.empty:
            continue
        scale = solution_scale(beyond.values[beyond.values["run_id"].isin(g["run_id"])])
        cost = cost_table(wp, scale.value, TOLERANCES, error)
        frames.append(cost.assign(problem=problem, scale=scale.value, error=error))
        rows = []
        for label, c in cost.groupby("label", sort=False):
            rows.append([label, *(f"**{r.cell}**" if r.cheapest else r.cell for r in c.itertuples())])
        header = ["solver", *(f"{rel:g} x S = {rel * scale.value:.3g}" for rel in TOLERANCES)]
        lines += [f"### `{problem}` ({metrics.NORMS[error]} error at t = {wp['output_times'].map(_last).max():g}, "
                  f"S = {scale.value:.4g})", "", md_table(header, rows), ""]
    if frames:
        _csv(pd.concat(frames, ignore_index=True), out / "cost_time_converged.csv")
    return lines


def _last(output_times: str) -> float:
    return float(json.loads(output_times)[-1]) if isinstance(output_times, str) and output_times else float("nan")


def _temporal_section(temporal: pd.DataFrame, out: Path) -> Lines:
    lines = ["## Beyond the paper: temporal orders", ""]
    if temporal.empty:
        return lines + ["No dt sweeps in this study.", ""]
    temporal.to_csv(out / "temporal_orders.csv", index=False, float_format="%.6g")
    rows = [[r.label, r.problem, r.resolution, r.dts, r.errors, r.measured, fmt(r.expected), num(r.alpha, 3), r.pairwise,
             r.verdict] for r in temporal.itertuples()]
    return lines + [text("beyond-time"), "",
                    md_table(["solver", "problem", "N", "dt", "difference", "measured", "expected", "alpha", "pairwise",
                              "verdict"], rows), ""]


def _time(v: float, missing: str) -> str:
    return fmt(float(v), "t") if np.isfinite(v) else missing


def _machine(q: RunQuery) -> Lines:
    """CPU, versions and thread settings of the machine that timed the runs."""
    versions = q.runs["versions"].dropna()
    v = json.loads(versions.iloc[0]) if len(versions) else {}
    for pkg in ("matplotlib", "pyvista", "vtk", "meshio", "petsc4py"):
        try:
            from importlib import metadata

            v.setdefault(pkg, metadata.version(pkg))
        except Exception:
            pass
    threads = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    pools = _thread_pools()
    return ["### Machine, versions, threads", "",
            f"- CPU: {_cpu()}; {os.cpu_count()} logical cores; {platform.system()} {platform.release().split('-')[0]}",
            "- " + ", ".join(f"{k} {val}" for k, val in sorted(v.items())),
            "- thread settings: " + ", ".join(f"{k}={val or 'unset'}" for k, val in threads.items())
            + (f"; BLAS/OpenMP pools: {pools}" if pools else ""),
            "- " + _at_once(q.runs), ""]


def _at_once(runs: pd.DataFrame) -> str:
    """How the runs shared the machine (``concurrent_runs``), in words."""
    most = max(concurrency_counts(runs), default=1)
    if most <= 1:
        return "every run alone (one process, one MPI rank for DOLFINx)"
    return (f"{most} runs at a time (the process pool of `run-all`, one per core), each on one thread and one MPI "
            "rank: the CPU times of memory-bound solves (EFG's and FEM's LU solves, FO-SSPH's wide stencils) include "
            "sharing the memory bandwidth; `heatbench run-all --executor serial` times each run alone")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _thread_pools() -> str:
    try:
        from threadpoolctl import threadpool_info

        return ", ".join(sorted({f"{p['internal_api']} {p['num_threads']} threads" for p in threadpool_info()}))
    except Exception:
        return ""


# == Figures 6 and 7 ==============================================================================
def _figures6_7_section(q: RunQuery, out: Path, steady: pd.DataFrame, drawings: plots.Drawings) -> Lines:
    lines = ["## Figures 6 and 7: nonlinear conduction, k(T) = 1 + beta T + gamma T^2", ""]
    present = tables.nonlinear_problems(q)
    if not present:
        return lines + ["No nonlinear runs in this study.", ""]
    figures.figures6_7(q, out, present, drawings)
    used = q.runs[q.runs["problem"].isin(present)]
    lines += [text("figures6-7", n=finest(used, PAPER_N[present[0]]), reference=_reference(q, present) or
                   "the problem reference", steps=tables.time_steps(used)), ""]
    lines += _img("fig6_nonlinear_transient.png", "Figure 6") + _img("fig7_nonlinear_steady.png", "Figure 7")
    if steady.empty:
        return lines
    _csv(steady, out / "fig7_steady.csv")
    rows = []
    for problem in present:
        rows.append([problem, "closed form, spec 4.4", "—"] + [f"{v:.5f}" for v in SPEC_STEADY[problem]] + ["—"])
        rows += [[problem, r["solver"], str(r["N"])] + [f"{r[f'T(x={x:g})']:.5f}" for x in STEADY_X]
                 + [sci(r["max_abs_vs_closed_form"])] for _, r in steady[steady["problem"] == problem].iterrows()]
    return lines + ["Steady values (t = 2) at x = 0.25, 0.5, 0.75 (`fig7_steady.csv`):", "",
                    md_table(["problem", "method", "N", "x = 0.25", "x = 0.5", "x = 0.75", "max abs(T - closed form)"],
                             rows), ""]


def _reference(q: RunQuery, problems: Sequence[str]) -> str:
    """What the nonlinear runs measured their errors against (the last run at the shown N that says)."""
    truth = ""
    for problem in problems:
        n = finest(q.select(problem), PAPER_N[problem])
        for solver in q.solvers(problem) if n is not None else ():
            sel = q.ok(problem, solver, n)
            if not sel.empty:
                truth = sel["truth"].iloc[0] or truth
    return truth


# == convergence and fields =======================================================================
def _convergence_section(conv: pd.DataFrame, out: Path, problems: Sequence[str], quick: bool,
                         drawings: plots.Drawings) -> Lines:
    lines = ["## Beyond the paper: convergence and work-precision at the paper's time steps", ""]
    if conv.empty:
        return lines + ["No finished runs.", ""]
    lines += [text("convergence"), ""]
    shown, grid = _convergence_grid(conv, out, problems, "convergence", drawings,
                                    "convergence of every solver on every problem", csv="convergence_all")
    lines += grid
    if quick:  # two resolutions and sub-second runs: the timings say little
        lines += [text("convergence-quick"), ""]
    else:
        drawings.submit(figures.convergence_grid, conv, shown, out / "work_precision.png", "work-precision")
        lines += _img("work_precision.png", "work-precision of every solver on every problem")
    for problem in shown:
        lines += [f"### `{problem}`", "", _order_table(conv[conv["problem"] == problem]), ""]
    return lines


def _fields_section(q: RunQuery, out: Path) -> Lines:
    written = figures.write_fields(q, out)
    if not written:
        return []
    return ["## Fields for ParaView", "", text("fields"), "",
            ", ".join(f"[`{Path(w).name}`]({w})" for w in written), ""]
