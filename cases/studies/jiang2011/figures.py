"""The figures of the reproduction: the paper's Figs. 2-7, the 2D fields and the convergence grid.

Each function draws from a :class:`~comparison.query.RunQuery` (and, for the convergence
grid, the table of :func:`.tables.convergence`) into PNG files under ``out`` and returns what
the report needs to cite them; the captions are the report's. Colours and markers are the
framework's palette (:func:`comparison.plots.palette`); the line style tells the output times
apart. The figures carry no dates: the same results give the same files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from comparison import plots
from comparison.fields import Panel, contour_figure, triangulate, write_vtu
from comparison.query import RunQuery, finest

from .tables import MIXED, MIXED_TIMES, PAPER_N, T1_TIMES, field_runs, has_times, irregular, regular

#: Line styles for successive output times (Figs. 2, 3, 6).
TIME_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1)))
#: The methods drawn as markers over FO-SSPH's lines (Figs. 3 and 6).
MARKED = ("fem-dolfinx", "fem-skfem", "efg")
SHAPES = {"nonlinear-1d-a": "concave (below T = x)", "nonlinear-1d-b": "bulging (above T = x)",
          "nonlinear-1d-c": "bulging, inflection at T = 1/3"}


def _line2d(**kw: Any) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([], [], **kw)


def _write(fig: Any, path: Path) -> Path:
    plots.save(fig, path)
    plots.pyplot().close(fig)
    return path


# == Figure 2 ===================================================================================
#: The particle sets of Fig. 2's columns: (title, which runs).
_FIG2_COLUMNS = (("regular particles", regular), ("irregular particles (seed 0)", irregular))


def figure2(q: RunQuery, out: Path, drawings: plots.Drawings | None = None) -> int | None:
    """FO-SSPH and SPH on the slab at N = 21 (regular and irregular particles, seed 0): temperature
    and error at the particles, with the exact series. Returns the N drawn (None: no slab run finished).

    The fields are read here; the figure goes to ``drawings`` (None: drawn here, at once)."""
    n = finest(q.select("slab-1d"), PAPER_N["slab-1d"])
    if n is None:
        return None
    fields: dict[tuple[str, str], Mapping[str, np.ndarray] | None] = {}
    for name, where in _FIG2_COLUMNS:
        for solver in ("fo-ssph", "sph"):
            sel = q.ok("slab-1d", solver, n, where=lambda p, w=where: w(p) and p.get("seed", 0) == 0)
            fields[name, solver] = q.fields(sel["run_id"].iloc[0]) if not sel.empty else None
    (drawings or plots.Drawings(here=True)).submit(_draw_figure2, n, fields, out)
    return n


def _draw_figure2(n: int, fields: Mapping[tuple[str, str], Mapping[str, np.ndarray] | None], out: Path) -> Path:
    """Fig. 2 from the fields of each (column title, solver)."""
    plt = plots.pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    styles = dict(zip(T1_TIMES, plots.LINESTYLES))
    for col, (name, _) in enumerate(_FIG2_COLUMNS):
        for solver in ("fo-ssph", "sph"):
            f = fields[name, solver]
            if f is not None:
                _slab_profiles(axes[:, col], f, solver, styles)
        axes[0, col].set_title(f"{name}, N = {n}")
        axes[0, col].set_ylabel("T (-)")
        axes[1, col].set_ylabel("T - T_exact (-)")
        axes[1, col].set_xlabel("x (-)")
        axes[1, col].axhline(0, color="k", lw=0.6)
    handles = [_line2d(color="k", lw=2, alpha=0.3, label="exact (eq. 21)")]
    handles += [_line2d(color=plots.colour(s), marker="o", ms=3, label=s) for s in ("fo-ssph", "sph")]
    handles += [_line2d(color="0.3", ls=styles[t], label=f"t = {t:g}") for t in T1_TIMES]
    fig.legend(handles=handles, loc="lower center", ncol=7, frameon=False, bbox_to_anchor=(0.5, -0.03))
    fig.suptitle("Figure 2: slab-1d, temperature and error at t = 0.02, 0.05, 0.1, 0.5")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _write(fig, out / "fig2_slab_profiles.png")


def _slab_profiles(axes: Any, f: Mapping[str, np.ndarray], solver: str, styles: Mapping[float, str]) -> None:
    """One solver's particle values (top) and errors (bottom) at the times of Table 1; the exact series under FO-SSPH."""
    from comparison.registry import get_problem

    x = f["points"][0]
    order = np.argsort(x)
    for k, t in enumerate(f["times"]):
        t = float(t)
        if not any(abs(t - s) < 1e-12 for s in T1_TIMES):
            continue
        u, ex = f["values"][k][order], f["exact"][k][order]
        ls = styles.get(min(T1_TIMES, key=lambda s: abs(s - t)), "-")
        axes[0].plot(x[order], u, color=plots.colour(solver), ls=ls, marker="o", ms=3, lw=1.0)
        axes[1].plot(x[order], u - ex, color=plots.colour(solver), ls=ls, marker="o", ms=3, lw=1.0)
        if solver == "fo-ssph":
            xs = np.linspace(0, 1, 201)
            axes[0].plot(xs, get_problem("slab-1d").exact(xs.reshape(1, -1), t), color="k", lw=2.0, alpha=0.3)


# == Figure 3 ===================================================================================
def figure3(q: RunQuery, out: Path, drawings: plots.Drawings | None = None) -> Path | None:
    """Profiles of the mixed cases along the paper's lines: FO-SSPH's lines, FEM and EFG markers and the exact
    solution (left), every method's error per time (right). None: no mixed-boundary run finished.

    The profiles are read here; the figure goes to ``drawings`` (None: drawn here, at once)."""
    rows = [_mixed_profiles(q, problem, line, caption) for problem, line, caption in MIXED]
    if not any(profiles for *_, profiles in rows):
        return None
    (drawings or plots.Drawings(here=True)).submit(_draw_figure3, rows, q.solvers(), out)
    return out / "fig3_mixed_profiles.png"


#: One row of Fig. 3: problem, line, caption, the N shown (None: no run finished) and each solver's profile.
MixedRow = tuple[str, str, str, int | None, list[tuple[str, pd.DataFrame]]]


def _mixed_profiles(q: RunQuery, problem: str, line: str, caption: str) -> MixedRow:
    """A row of Fig. 3: at the paper's N (or the finest), the first ok run of each solver along ``line``."""
    n = finest(q.select(problem), PAPER_N[problem])
    profiles = []
    for solver in q.solvers(problem) if n is not None else ():
        sel = q.ok(problem, solver, n)
        if not sel.empty:
            profiles.append((solver, q.line(sel["run_id"].iloc[0], line)))
    return problem, line, caption, n, profiles


def _draw_figure3(rows: Sequence[MixedRow], solvers: Sequence[str], out: Path) -> Path:
    """Fig. 3 from the rows of :func:`_mixed_profiles`; ``solvers``: every solver of the study (the legend)."""
    plt = plots.pyplot()
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.6), squeeze=False)
    for row, data in enumerate(rows):
        _mixed_row(axes[row], *data)
    handles = [_line2d(color="k", lw=2.2, alpha=0.3, label="exact (spec 5.2)")]
    handles += [_line2d(color=plots.colour("fo-ssph"), ls=plots.LINESTYLES[k], label=f"fo-ssph, t = {t:g}")
                for k, t in enumerate(MIXED_TIMES)]
    handles += [_line2d(color=plots.colour(s), ls="none", marker=plots.marker(s), mfc="none", label=s) for s in MARKED]
    others = [s for s in solvers if s not in ("fo-ssph", *MARKED)]
    handles += [_line2d(color=plots.colour(s), label=f"{s} (errors)") for s in others]
    fig.legend(handles=handles, loc="lower center", ncol=6, frameon=False, bbox_to_anchor=(0.5, -0.05))
    fig.suptitle("Figure 3: FO-SSPH lines, FEM and EFG markers, exact (grey); right: every method's abs(error), "
                 "log scale")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _write(fig, out / "fig3_mixed_profiles.png")


def _mixed_row(axes: Any, problem: str, line: str, caption: str, n: int | None,
               profiles: Sequence[tuple[str, pd.DataFrame]]) -> None:
    """One row of Fig. 3: the profiles at the paper's N (or the finest) and the errors."""
    if n is None:
        axes[0].set_title(f"{problem}: no run finished")
        return
    for j, (solver, lv) in enumerate(profiles):
        for k, t in enumerate(MIXED_TIMES):
            c = lv[np.abs(lv["t"] - t) < 1e-12]
            if not c.empty:
                _mixed_curves(axes[0], axes[1 + k], c, solver, k, exact=j == 0)
    axes[0].set_title(f"{caption}, N = {n}", fontsize=8)
    axes[0].set_xlabel("x (-)")
    axes[0].set_ylabel("T (-)")
    for k, t in enumerate(MIXED_TIMES):
        axes[1 + k].set_title(f"{problem}: error along {line}, t = {t:g}", fontsize=8)
        axes[1 + k].set_xlabel("x (-)")
        axes[1 + k].set_ylabel("abs(T - T_exact) (-)")
        axes[1 + k].set_ylim(bottom=1e-6)


def _mixed_curves(ax: Any, ax_err: Any, c: pd.DataFrame, solver: str, k: int, exact: bool) -> None:
    """A solver's profile at the k-th time (FO-SSPH as a line, FEM and EFG as markers) and its error."""
    if exact:  # once per time, from the first run
        ax.plot(c["s"], c["exact"], color="k", lw=2.2, alpha=0.3)
    if solver == "fo-ssph":
        ax.plot(c["s"], c["value"], color=plots.colour(solver), ls=plots.LINESTYLES[k], lw=1.3)
    elif solver in MARKED:
        ax.plot(c["s"][::5], c["value"][::5], ls="none", marker=plots.marker(solver), ms=4, mfc="none",
                color=plots.colour(solver))
    err = np.maximum(np.abs(c["value"] - c["exact"]), 1e-7)
    ax_err.semilogy(c["s"], err, color=plots.colour(solver), lw=1.0, marker=plots.marker(solver), markevery=10, ms=3,
                    mfc="none", label=solver)


# == Figures 4 and 5: fields ====================================================================
@dataclass(frozen=True)
class FieldFigures:
    """The field figures of one problem: ``(file name, alt text)`` each, and the drawings of them."""

    images: list[tuple[str, str]] = field(default_factory=list)
    #: the figures being drawn (:func:`comparison.fields.contour_figure`'s results)
    drawn: tuple[Future, ...] = ()
    #: whether the figure of every method was left out (the quick study draws FO-SSPH only)
    quick: bool = False

    @property
    def backend(self) -> str | None:
        """The back end that drew the first figure (None: no figure); waits for it to be drawn."""
        return self.drawn[0].result().backend if self.drawn else None


def field_figures(q: RunQuery, out: Path, problem: str, times: Sequence[float], n: int, unit: str, figname: str,
                  caption: str, every_method: bool = True, drawings: plots.Drawings | None = None) -> FieldFigures:
    """FO-SSPH's field and error at every time of ``times``; then every method's field and error at t = 0.1.

    The figures go to ``drawings`` (None: drawn here, at once)."""
    drawings = drawings or plots.Drawings(here=True)
    axis_unit = "m" if problem == "plate" else "-"
    bar, ebar = f"T {unit}".strip(), f"T - T_exact {unit}".strip()
    images, drawn = [], []
    f = _fields_with(q, problem, times, "fo-ssph", n)
    if f is not None:
        tri = triangulate(f["points"])
        panels = [Panel(f["points"], _at(f, t, "values"), f"fo-ssph N = {n}, t = {t:g}", bar, triangles=tri)
                  for t in times]
        panels += [_error_panel(f, t, f"fo-ssph - exact, t = {t:g}", ebar, tri) for t in times]
        name = f"{figname}_fo-ssph.png"
        drawn.append(drawings.submit(contour_figure, panels, out / name, ncols=len(times),
                                     title=f"{problem}: {caption}", axis_unit=axis_unit))
        images.append((name, f"{problem} FO-SSPH fields"))
    t_err = 0.1
    panels = []
    for solver in q.solvers(problem) if every_method else ():
        f = _fields_with(q, problem, [t_err], solver, n)
        if f is not None:
            tri = triangulate(f["points"])
            panels += [Panel(f["points"], _at(f, t_err, "values"), f"{solver}, N = {n}, t = {t_err:g}", bar,
                             triangles=tri),
                       _error_panel(f, t_err, f"{solver} - exact, t = {t_err:g}", ebar, tri)]
    if panels:
        name = f"{figname}_methods.png"
        drawn.append(drawings.submit(contour_figure, panels, out / name, ncols=4, axis_unit=axis_unit,
                                     title=f"{problem}: every method's field and error at t = {t_err:g}, N = {n}"))
        images.append((name, f"{problem} every method"))
    return FieldFigures(images, tuple(drawn), quick=not panels and not every_method)


def _error_panel(f: Mapping[str, np.ndarray], t: float, title: str, bar: str,
                 triangles: np.ndarray | None = None) -> Panel:
    return Panel(f["points"], _at(f, t, "values") - _at(f, t, "exact"), title, bar, symmetric=True, levels=0,
                 robust=True, triangles=triangles)


def _fields_with(q: RunQuery, problem: str, times: Sequence[float], solver: str, n: int) -> dict[str, np.ndarray] | None:
    """The stored fields of the first ok run of ``solver`` at ``n`` that has every time of ``times``."""
    for rid in q.ok(problem, solver, n)["run_id"]:
        f = q.fields(rid)
        if f is not None and has_times(f, times):
            return f
    return None


def _at(f: Mapping[str, np.ndarray], t: float, key: str) -> np.ndarray:
    k = int(np.argmin(np.abs(np.asarray(f["times"], dtype=float) - t)))
    return np.asarray(f[key][k], dtype=float)


# == Figures 6 and 7 ============================================================================
def figures6_7(q: RunQuery, out: Path, problems: Sequence[str],
               drawings: plots.Drawings | None = None) -> tuple[Path, Path]:
    """Fig. 6: transient profiles of the nonlinear cases (FO-SSPH lines, FEM and EFG markers, the reference);
    Fig. 7: every method's steady state against the closed form, and the difference.

    The profiles are read here; the figures go to ``drawings`` (None: drawn here, at once)."""
    columns = []
    for problem in problems:
        n = finest(q.select(problem), PAPER_N[problem])
        profiles = []
        for solver in q.solvers(problem) if n is not None else ():
            sel = q.ok(problem, solver, n)
            if not sel.empty:
                profiles.append((solver, q.line(sel["run_id"].iloc[0], "x")))
        columns.append((problem, n, profiles))
    (drawings or plots.Drawings(here=True)).submit(_draw_figures6_7, columns, out)
    return out / "fig6_nonlinear_transient.png", out / "fig7_nonlinear_steady.png"


def _draw_figures6_7(columns: Sequence[tuple[str, int | None, list[tuple[str, pd.DataFrame]]]],
                     out: Path) -> tuple[Path, Path]:
    """Figs. 6 and 7 from each problem's N shown (None: no run finished) and its solvers' profiles along x."""
    from comparison.registry import get_problem

    problems = [problem for problem, _, _ in columns]
    plt = plots.pyplot()
    fig6, ax6 = plt.subplots(1, len(problems), figsize=(4.6 * len(problems), 3.8), squeeze=False)
    fig7, ax7 = plt.subplots(2, len(problems), figsize=(4.6 * len(problems), 6.4), squeeze=False, sharex=True)
    for j, (problem, n, profiles) in enumerate(columns):
        _nonlinear_column(get_problem(problem), n, profiles, ax6[0, j], ax7[:, j])
    times = sorted({t for p in problems for t in get_problem(p).output_times})
    handles = [_line2d(color="k", lw=2.2, alpha=0.3, label="reference")]
    handles += [_line2d(color=plots.colour("fo-ssph"), ls=TIME_STYLES[k % len(TIME_STYLES)], label=f"fo-ssph, t = {t:g}")
                for k, t in enumerate(times)]
    handles += [_line2d(color=plots.colour(s), ls="none", marker=plots.marker(s), mfc="none", label=s) for s in MARKED]
    fig6.legend(handles=handles, loc="lower center", ncol=5, frameon=False, bbox_to_anchor=(0.5, -0.1))
    fig6.suptitle("Figure 6: transient profiles, FO-SSPH (lines), FEM and EFG (markers), reference (grey)")
    fig6.tight_layout(rect=(0, 0.06, 1, 1))
    h, lab = ax7[0, 0].get_legend_handles_labels()
    fig7.legend(h, lab, loc="lower center", ncol=6, frameon=False, bbox_to_anchor=(0.5, -0.04))
    fig7.suptitle("Figure 7: steady states against the closed form F(T) = F(1) x (spec 4.4); below: the difference")
    fig7.tight_layout(rect=(0, 0.05, 1, 1))
    return _write(fig6, out / "fig6_nonlinear_transient.png"), _write(fig7, out / "fig7_nonlinear_steady.png")


def _nonlinear_column(prob: Any, n: int | None, profiles: Sequence[tuple[str, pd.DataFrame]], ax6: Any,
                      ax7: Any) -> None:
    """One nonlinear case: its transient profiles (Fig. 6) and steady states (Fig. 7, two rows)."""
    problem = prob.name
    beta, gamma = prob.info["coefficients"]["beta"], prob.info["coefficients"]["gamma"]
    t_end = max(prob.output_times)
    xs = np.linspace(0.0, 1.0, 201)
    ax7[0].plot(xs, prob.info["steady"](xs.reshape(1, -1)), color="k", lw=2.4, alpha=0.3, label="closed form (spec 4.4)")
    ax7[0].plot(xs, xs, color="0.5", lw=0.8, ls=":", label="T = x")
    if n is None:
        return
    for solver, lv in profiles:
        _transient(ax6, lv, solver)
        _steady(ax7, lv[np.abs(lv["t"] - t_end) < 1e-12], solver, prob.info["steady"])
    ax6.set_title(f"{problem} (beta = {beta:g}, gamma = {gamma:g}), N = {n}", fontsize=8)
    ax7[0].set_title(f"{problem}: steady state at t = {t_end:g}, N = {n}\n{SHAPES[problem]}", fontsize=8)
    for a in (ax6, ax7[1]):
        a.set_xlabel("x (-)")
    ax6.set_ylabel("T (-)")
    ax7[0].set_ylabel("T (-)")
    ax7[1].set_ylabel("T - closed form (-)")
    ax7[1].axhline(0, color="k", lw=0.5)


def _transient(ax: Any, lv: pd.DataFrame, solver: str) -> None:
    """Fig. 6: FO-SSPH's profile at every output time over the reference, FEM and EFG as markers."""
    for k, t in enumerate(sorted(lv["t"].unique())):
        c = lv[lv["t"] == t]
        if solver == "fo-ssph":
            ax.plot(c["s"], c["exact"], color="k", lw=2.2, alpha=0.3)
            ax.plot(c["s"], c["value"], color=plots.colour(solver), lw=1.2, ls=TIME_STYLES[k % len(TIME_STYLES)])
        elif solver in MARKED:
            ax.plot(c["s"][::6], c["value"][::6], ls="none", marker=plots.marker(solver), ms=4, mfc="none",
                    color=plots.colour(solver))


def _steady(ax7: Any, c: pd.DataFrame, solver: str, steady: Any) -> None:
    """Fig. 7: a solver's profile at the final time (top) and its difference from the closed form (bottom)."""
    if c.empty:
        return
    closed = steady(c["s"].to_numpy().reshape(1, -1))
    style = {"color": plots.colour(solver), "lw": 1.0, "marker": plots.marker(solver), "markevery": 10, "ms": 3,
             "mfc": "none", "label": solver}
    ax7[0].plot(c["s"], c["value"], **style)
    ax7[1].plot(c["s"], c["value"].to_numpy() - closed, **style)


# == convergence and work-precision =============================================================
def convergence_grid(conv: pd.DataFrame, problems: Sequence[str], path: Path, kind: str) -> Path:
    """One log-log panel per problem: error against dx (``kind = "convergence"``, with slopes 1 and 2) or
    against CPU time (``"work-precision"``)."""
    plt = plots.pyplot()
    ncol = min(4, max(1, len(problems)))
    nrow = math.ceil(len(problems) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.7 * ncol, 3.1 * nrow), squeeze=False)
    st = plots.styles(list(zip(conv["label"], conv["solver"])))
    seen: dict[str, Any] = {}
    for ax, problem in zip(axes.flat, problems):
        _grid_panel(ax, conv[conv["problem"] == problem], problem, kind, st, seen)
    for ax in list(axes.flat)[len(problems):]:
        ax.set_visible(False)
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=4, frameon=False, fontsize=7,
               bbox_to_anchor=(0.5, -0.02 - 0.022 * math.ceil(len(seen) / 4)))
    fig.suptitle("Observed convergence of every solver" if kind == "convergence"
                 else "Work-precision: error against CPU time (timings vary from run to run)")
    fig.tight_layout()
    return _write(fig, path)


def _grid_panel(ax: Any, g: pd.DataFrame, problem: str, kind: str, st: Mapping[str, dict], seen: dict[str, Any]) -> None:
    """One problem's panel of the grid; ``seen`` collects the legend's handles by label."""
    for r in g.itertuples():
        x = np.asarray(r.dx if kind == "convergence" else r.total_s, dtype=float)
        e = np.asarray(r.errors, dtype=float)
        keep = (e > 0) & (x > 0) & np.isfinite(e)
        if keep.sum():
            (h,) = ax.loglog(x[keep], e[keep], ms=3.5, lw=1.1, mfc="none", **st[r.label])
            seen.setdefault(r.label, h)
    if kind == "convergence" and len(g):
        _slopes(ax, g, seen)
        _dx_ticks(ax, sorted({v for r in g.itertuples() for v in r.dx}))
    else:
        from matplotlib.ticker import NullFormatter

        ax.xaxis.set_minor_formatter(NullFormatter())
    what = g["error"].iloc[0] if len(g) else "error"
    ax.set_title(f"{problem} (t = {g['t_final'].iloc[0]:g})" if len(g) else problem, fontsize=8)
    ax.set_xlabel("spacing dx" + (" (m)" if problem == "plate" else "") if kind == "convergence"
                  else "CPU time, set-up + solve without JIT (s)")
    ax.set_ylabel(f"{what} at the final time")


def _slopes(ax: Any, g: pd.DataFrame, seen: dict[str, Any]) -> None:
    """Reference lines of slope 1 and 2 through the median finest error."""
    dx = np.array(sorted({v for r in g.itertuples() for v in r.dx}))
    if dx.size >= 2:
        e0 = float(np.nanmedian([r.errors[-1] for r in g.itertuples() if r.errors[-1] > 0] or [1.0]))
        h = np.array([dx.min(), dx.max()])
        for slope, ls in ((1, ":"), (2, "--")):
            (line,) = ax.loglog(h, e0 * (h / h[0]) ** slope, "k" + ls, lw=0.8)
            seen.setdefault(f"slope {slope}", line)


def _dx_ticks(ax: Any, dx: Sequence[float]) -> None:
    """Ticks at the spacings that ran, labelled 1/N - 1 where they are such."""
    from matplotlib.ticker import FixedLocator, NullLocator

    ax.xaxis.set_major_locator(FixedLocator(dx))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticklabels([f"1/{round(1 / v):d}" if abs(1 / v - round(1 / v)) < 1e-6 else f"{v:.3g}" for v in dx],
                       fontsize=7)


# == VTU ==========================================================================================
def write_fields(q: RunQuery, out: Path) -> list[str]:
    """The final field of every 2D run at its problem's paper resolution: ``fields/<problem>_<solver>_N<n>.vtu``.
    Returns the names written, relative to ``out``."""
    written = []
    for problem, solver, n, rid in field_runs(q):
        f = q.fields(rid)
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
    return written
