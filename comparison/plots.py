"""Figures of a study (matplotlib, off-screen): profiles along lines, error against resolution
(convergence) and against CPU time (work-precision), errors along 1D domains.

A report draws its figures through :class:`Drawings`: each one in a small pool of worker
processes (:func:`workers`: two where the machine has two cores or more), or at once in this
process where it has one. A figure depends only on its arguments, so the files are the same
either way.
"""

from __future__ import annotations

import atexit
import math
import os
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .executors import default_workers

#: The palette: the i-th solver (registered solvers by sorted name, then any other name) gets
#: ``COLOURS[i]`` (beyond them, a hue a golden angle from the last) and ``MARKERS[i % len(MARKERS)]``.
COLOURS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#e6550d", "#31a354", "#756bb1", "#636363",
)
MARKERS = ("o", "s", "D", "^", "v", "<", ">", "p", "h", "*", "X")
LINESTYLES = ("-", "--", "-.", ":")


@dataclass(frozen=True)
class Style:
    """The colour and marker of one solver, the same in every figure."""

    colour: str
    marker: str


def palette(names: Iterable[str] = ()) -> dict[str, Style]:
    """A distinct style per solver: every registered one (plugins included) by its place in the
    sorted names, then the other ``names`` (unregistered), sorted, after them."""
    registered = _registered()
    others = sorted(set(names) - set(registered))
    return {name: Style(_colour(i), MARKERS[i % len(MARKERS)]) for i, name in enumerate([*registered, *others])}


#: The registered solvers of the process that asked for a figure (set in a worker, see :class:`_Context`).
_REGISTERED: tuple[str, ...] | None = None


def _registered() -> list[str]:
    """The registered solvers' names: this process's, or, in a worker, those of the process it draws for."""
    if _REGISTERED is not None:
        return list(_REGISTERED)
    from .registry import list_solvers

    return list(list_solvers())


def _colour(i: int) -> str:
    if i < len(COLOURS):
        return COLOURS[i]
    import colorsys

    hue = (i - len(COLOURS)) * 0.618033988749895 % 1.0  # the golden angle: successive hues far apart
    return "#{:02x}{:02x}{:02x}".format(*(round(255 * c) for c in colorsys.hsv_to_rgb(hue, 0.75, 0.8)))


def styles(labels_and_solvers: list[tuple[str, str]]) -> dict[str, dict]:
    """Matplotlib keywords per label: the solver's colour and marker, and a line style per variant of it."""
    pal = palette(solver for _, solver in labels_and_solvers)
    out: dict[str, dict] = {}
    seen: dict[str, int] = {}
    for label, solver in labels_and_solvers:
        if label in out:
            continue
        k = seen.get(solver, 0)
        seen[solver] = k + 1
        out[label] = {"color": pal[solver].colour, "ls": LINESTYLES[k % len(LINESTYLES)], "marker": pal[solver].marker}
    return out


def colour(solver: str) -> str:
    """The colour of a solver (see :func:`palette`)."""
    return palette([solver])[solver].colour


def marker(solver: str) -> str:
    """The marker of a solver (see :func:`palette`)."""
    return palette([solver])[solver].marker


def pyplot():
    """``matplotlib.pyplot`` on the off-screen Agg back end, in the style of every heatbench figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 110, "font.size": 9, "axes.grid": True,
                         "grid.alpha": 0.3, "svg.hashsalt": "heatbench"})
    return plt


def save(fig, path: Path) -> Path:
    """Write a figure as PNG without a date or software stamp (the same figure gives the same bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight", metadata={"Software": None})
    return path


def profile_figure(problem: str, line: str, curves: pd.DataFrame, path: Path, unit: str = "") -> Path:
    """Temperature along ``line`` at every output time: one panel per time.

    ``curves`` has columns ``label, solver, t, s, value, exact``; one curve per label and time.
    """
    plt = pyplot()
    times = sorted(curves["t"].unique())
    ncol = min(len(times), 3)
    nrow = math.ceil(len(times) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.9 * nrow), squeeze=False)
    for ax, t in zip(axes.flat, times):
        at = curves[curves["t"] == t]
        ex = at.drop_duplicates("s").sort_values("s")
        if ex["exact"].notna().any():
            ax.plot(ex["s"], ex["exact"], "k-", lw=2.2, alpha=0.35, label="exact / reference")
        st = styles(list(zip(curves["label"], curves["solver"])))
        for label, c in at.groupby("label", sort=False):
            c = c.sort_values("s")
            every = max(1, len(c) // 12)
            ax.plot(c["s"], c["value"], lw=1.2, markevery=every, ms=4, mfc="none", label=label, **st[label])
        ax.set_title(f"t = {t:g}")
        ax.set_xlabel(f"arc length along {line}")
        ax.set_ylabel(f"T {unit}".strip())
    for ax in list(axes.flat)[len(times):]:
        ax.set_visible(False)
    share_x(axes)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), frameon=False,
               bbox_to_anchor=(0.5, -0.02 - 0.03 * math.ceil(len(labels) / 4)))
    fig.suptitle(f"{problem}: profiles along {line}")
    fig.tight_layout()
    out = save(fig, path)
    plt.close(fig)
    return out


def share_x(axes: np.ndarray) -> None:
    """What ``plt.subplots(..., sharex=True)`` shows, on a grid of linear axes drawn unlinked: one x range
    on every panel (the union of their data, widened by the margins as autoscaling does) and x tick
    labels on the bottom row only.

    Linked axes pass every change of limits on to each other, which costs time quadratic in the
    panels (seconds for a grid of 80); set once, after the data, the limits cost nothing.
    """
    import matplotlib as mpl

    flat = list(np.asarray(axes).flat)
    ends = [v for ax in flat for v in ax.dataLim.intervalx if np.isfinite(v)]
    if ends:
        x0, x1 = flat[0].xaxis.get_major_locator().nonsingular(min(ends), max(ends))
        pad = mpl.rcParams["axes.xmargin"] * (x1 - x0)
        for ax in flat:
            ax.set_xlim(x0 - pad, x1 + pad)
    for ax in flat:
        if not ax.get_subplotspec().is_last_row():
            ax.xaxis.set_tick_params(which="both", labelbottom=False)
            ax.xaxis.offsetText.set_visible(False)


def readable_log_axis(ax, axis: str = "both") -> None:
    """Log-axis ticks that can be read on any span: decades (10^k) where the data span several,
    1-2-5 steps labelled in plain numbers where they span less than two, minor ticks unlabelled."""
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    for name in ("x", "y") if axis == "both" else (axis,):
        a = ax.xaxis if name == "x" else ax.yaxis
        lo, hi = (ax.get_xlim() if name == "x" else ax.get_ylim())
        if not (lo > 0 and hi > 0):
            continue
        decades = math.log10(hi / lo)
        if decades < 2.0:
            a.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0), numticks=12))
            fmt = ScalarFormatter()
            fmt.set_scientific(True)
            fmt.set_powerlimits((-3, 4))
            a.set_major_formatter(fmt)
        else:
            a.set_major_locator(LogLocator(base=10, numticks=12 if decades < 10 else 6))
        a.set_minor_locator(LogLocator(base=10, subs=tuple(range(2, 10)), numticks=12))
        a.set_minor_formatter(NullFormatter())


def _words(error: str) -> str:
    """An error column in words: ``max_error`` -> ``max error``, ``l2_error`` -> ``L2 error``."""
    return {"max_error": "max error", "l2_error": "L2 error"}.get(error, error.replace("_", " "))


def _loglog_per_label(ax, table: pd.DataFrame, keep: pd.Series, x: str, y: str) -> None:
    """One log-log line of ``y`` against ``x`` per label for the rows ``keep``, its points joined in
    resolution order (coarse to fine) where the table has resolutions, else in ``x`` order; styles
    from the whole table."""
    st = styles(list(zip(table["label"], table["solver"])))
    for label, c in table[keep].groupby("label", sort=False):
        c = c.sort_values("resolution" if "resolution" in c else x, kind="stable")
        ax.loglog(c[x], c[y], label=label, ms=4, **st[label])


#: Axes of a log-log figure (inches); the legend goes beside them, however long it is.
AXES_SIZE = (4.2, 3.1)


def _loglog_axes(plt, entries: int):
    """A figure whose axes are :data:`AXES_SIZE` whatever the legend: the figure is the axes plus
    margins, and the legend beside it is kept by ``bbox_inches="tight"`` when saved."""
    rows = math.ceil(entries / (1 if entries <= 24 else 2))
    w, h = AXES_SIZE
    height = max(h + 1.0, min(0.15 * rows + 0.6, 9.0))
    fig = plt.figure(figsize=(w + 1.2, height))
    ax = fig.add_axes((0.9 / (w + 1.2), (height - h - 0.5) / height, w / (w + 1.2), h / height))
    return fig, ax


def _legend_beside(fig, ax, entries: int) -> None:
    """The legend to the right of the axes, outside them: never over a curve or an axis label."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False, borderaxespad=0.0,
              ncol=1 if entries <= 24 else 2)


def convergence_figure(problem: str, table: pd.DataFrame, path: Path, error: str = "max_error") -> Path:
    """Error against spacing, log-log, one line per method and parameter set, with slopes 1 and 2.

    ``table`` has columns ``label, solver, dx, <error>`` (and ``resolution``: points joined coarse
    to fine). The legend stands beside the axes.
    """
    plt = pyplot()
    labels = table["label"].nunique() + 2
    fig, ax = _loglog_axes(plt, labels)
    _loglog_per_label(ax, table, table[error] > 0, "dx", error)
    if {"error_lo", "error_hi"} <= set(table.columns):  # the range over seeds
        st = styles(list(zip(table["label"], table["solver"])))
        for label, c in table[(table["error_lo"] > 0) & (table["seeds"] > 1)].groupby("label", sort=False):
            c = c.sort_values("dx")
            ax.fill_between(c["dx"], c["error_lo"], c["error_hi"], color=st[label]["color"], alpha=0.15, lw=0)
    if not table.empty and (table[error] > 0).any():
        good = table[table[error] > 0]
        h = np.array([good["dx"].min(), good["dx"].max()])
        e0 = float(good[error].median())
        for slope, style in ((1, ":"), (2, "--")):
            ax.loglog(h, e0 * (h / h[-1]) ** slope, "k" + style, lw=0.8, label=f"slope {slope}")
    ax.set_xlabel("spacing dx")
    ax.set_ylabel(_words(error) + " at the final time")
    ax.set_title(f"{problem}: convergence" + ("\n(bands: range over the seeds)" if "seeds" in table and
                                              (table["seeds"] > 1).any() else ""))
    readable_log_axis(ax)
    _legend_beside(fig, ax, labels)
    out = save(fig, path)
    plt.close(fig)
    return out


def work_precision_figure(problem: str, table: pd.DataFrame, path: Path, error: str = "max_error",
                          tolerances: dict[str, float] | None = None, time: str = "total_s") -> Path:
    """Error against CPU time, log-log, one line per method and parameter set, its points joined in
    resolution order (coarse to fine) and the finest labelled with its N.

    ``table`` has columns ``label, solver, resolution, <time>, <error>``; ``<time>_min`` and
    ``<time>_max`` (the range over the timing repeats), where present, are drawn as horizontal
    bars. ``tolerances`` (name to error) are dotted horizontal lines. A line going right and down
    is the usual way: more time, less error; the cheapest method at an error is the leftmost.
    """
    plt = pyplot()
    keep = (table[error] > 0) & (table[time] > 0)
    labels = table["label"].nunique()
    fig, ax = _loglog_axes(plt, labels)
    _loglog_per_label(ax, table, keep, time, error)
    st = styles(list(zip(table["label"], table["solver"])))
    lo, hi = f"{time}_min", f"{time}_max"
    good = table[keep]
    if {lo, hi} <= set(table.columns):
        for label, c in good.groupby("label", sort=False):
            c = c[c[lo].notna() & c[hi].notna() & (c[hi] > c[lo])]
            if len(c):
                ax.errorbar(c[time], c[error], xerr=[c[time] - c[lo], c[hi] - c[time]], fmt="none",
                            ecolor=st[label]["color"], elinewidth=0.8, capsize=2, alpha=0.7)
    for label, c in good.groupby("label", sort=False) if labels <= 8 else ():  # many: the page's hover tells
        last = c.sort_values("resolution" if "resolution" in c else time).iloc[-1]
        if "resolution" in c:
            ax.annotate(f"N={int(last['resolution'])}", (last[time], last[error]), textcoords="offset points",
                        xytext=(4, -9), fontsize=6, color=st[label]["color"])
    if len(good):
        for name, y in (tolerances or {}).items():
            ax.axhline(y, color="0.55", lw=0.8, ls=":", zorder=0)
            ax.annotate(name, (0.0, y), xycoords=("axes fraction", "data"), xytext=(2, 2),
                        textcoords="offset points", ha="left", fontsize=6, color="0.4")
    many = "repeats" in table and bool((pd.to_numeric(table["repeats"], errors="coerce") > 1).any())
    ax.set_xlabel(f"CPU time: set-up + solve (s){', median of the repeats' if many else ''}")
    ax.set_ylabel(_words(error) + " at the final time")
    ax.set_title(f"{problem}: work-precision")
    readable_log_axis(ax)
    _legend_beside(fig, ax, labels)
    out = save(fig, path)
    plt.close(fig)
    return out


def error_profile_figure(problem: str, curves: pd.DataFrame, path: Path, unit: str = "", title: str = "") -> Path:
    """1D: the error ``T_h - T`` on each method's own points, one panel per label, each with its own
    scale (errors of different methods can differ by orders of magnitude).

    ``curves`` has columns ``label, solver, x, error``.
    """
    plt = pyplot()
    labels = list(dict.fromkeys(curves["label"]))
    ncol = min(3, len(labels))
    nrow = math.ceil(len(labels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.5 * nrow), squeeze=False)
    st = styles(list(zip(curves["label"], curves["solver"])))
    for ax, label in zip(axes.flat, labels):
        c = curves[curves["label"] == label].sort_values("x")
        ax.plot(c["x"], c["error"], lw=1.0, ms=3, mfc="none", markevery=max(1, len(c) // 25), **st[label])
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(f"{label}\nmax |e| = {np.nanmax(np.abs(c['error'])):.2e}", fontsize=8)
        ax.set_xlabel("x")
        ax.set_ylabel(f"T_h - T {unit}".strip())
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    for ax in list(axes.flat)[len(labels):]:
        ax.set_visible(False)
    share_x(axes)
    fig.suptitle(title or f"{problem}: error on each method's points")
    fig.tight_layout()
    out = save(fig, path)
    plt.close(fig)
    return out


# -- drawing in worker processes ------------------------------------------------------------
#: The environment variable that sets the number of drawing processes (0 or 1: draw in this process).
WORKERS_ENV = "HEATBENCH_FIGURE_WORKERS"
_POOL: Executor | None = None


def workers() -> int:
    """How many worker processes draw figures: ``HEATBENCH_FIGURE_WORKERS`` where it is set, else two,
    never more than the cores this process may use; 1 or fewer: the figures are drawn in this process."""
    usable = default_workers()
    wanted = os.environ.get(WORKERS_ENV, "").strip()
    return min(int(wanted), usable) if wanted.isdigit() else min(2, usable)


@dataclass(frozen=True)
class _Context:
    """What a figure drawn in a worker needs of the process that asked for it: the working directory
    (relative paths), the ``HEATBENCH_*`` environment (the fields' back end) and the registered
    solvers (the palette: a solver registered at run time, as a plugin of a test, keeps its colour)."""

    cwd: str
    env: tuple[tuple[str, str], ...]
    solvers: tuple[str, ...]

    @classmethod
    def here(cls) -> _Context:
        env = tuple(sorted((k, v) for k, v in os.environ.items() if k.startswith("HEATBENCH_")))
        return cls(os.getcwd(), env, tuple(_registered()))

    def enter(self) -> None:
        global _REGISTERED
        os.chdir(self.cwd)
        for k in [k for k in os.environ if k.startswith("HEATBENCH_")]:
            del os.environ[k]
        os.environ.update(self.env)
        _REGISTERED = self.solvers


def _draw_in(context: _Context, fn: Callable[..., Any], args: tuple, kwargs: dict) -> Any:
    """A worker's task: ``fn(*args, **kwargs)`` in the asking process's ``context``."""
    context.enter()
    return fn(*args, **kwargs)


def _warm() -> None:
    """A new worker's first step: the imports the figures need (pyvista's for the field maps, where it
    is installed), while the report computes its tables."""
    pyplot()
    try:
        import pyvista  # noqa: F401  (0.9 s, once a worker)
    except Exception:  # no pyvista (or no VTK): the field maps fall back to matplotlib
        pass


def _pool(fresh: bool = False) -> Executor:
    """The drawing processes, started once (``spawn``: nothing of this process's state is copied) and
    shared by every report of this process; they end with it. ``fresh``: new ones, in place of a pool
    whose worker died (killed, out of memory)."""
    global _POOL
    if _POOL is not None and fresh:
        _POOL.shutdown(wait=False, cancel_futures=True)
        _POOL = None
    if _POOL is None:
        import multiprocessing

        n = workers()
        _POOL = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"), initializer=_warm)
        atexit.register(_POOL.shutdown)
        for _ in range(n):  # start every worker now (a pool starts them one task at a time)
            _POOL.submit(int)
    return _POOL


class Drawings:
    """The figures of a report being drawn.

    :meth:`submit` hands a figure function and its arguments to the drawing processes
    (:func:`workers`), or calls it at once where there are none (or ``here`` is true); :meth:`wait`
    returns when every figure is written (and raises the first figure's error, as drawing here would
    have).

    Examples
    --------
    >>> drawings = Drawings()
    >>> done = drawings.submit(convergence_figure, "slab", table, out / "slab.png")  # doctest: +SKIP
    >>> drawings.wait()  # doctest: +SKIP
    """

    def __init__(self, here: bool = False) -> None:
        self._futures: list[Future] = []
        self._after: list[Callable[[], Any]] = []
        self._parallel = not here and workers() > 1
        if self._parallel:
            _pool()  # the workers start while the figures' data are gathered

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        """Draw ``fn(*args, **kwargs)``; the future holds what it returns."""
        if self._parallel:
            try:
                future = _pool().submit(_draw_in, _Context.here(), fn, args, kwargs)
            except BrokenProcessPool:  # an earlier report's worker died: this one draws in new workers
                future = _pool(fresh=True).submit(_draw_in, _Context.here(), fn, args, kwargs)
        else:
            future = Future()
            try:
                future.set_result(fn(*args, **kwargs))
            except Exception as exc:  # raised by wait(), as from a worker
                future.set_exception(exc)
        self._futures.append(future)
        return future

    def after(self, fn: Callable[[], Any]) -> None:
        """Call ``fn()`` in :meth:`wait`, once every figure is drawn (a page that holds the PNGs)."""
        self._after.append(fn)

    def wait(self) -> None:
        """Return once every figure submitted is drawn and every :meth:`after` callback has run;
        raise the first error in the order submitted."""
        for future in self._futures:
            future.result()
        while self._after:
            self._after.pop(0)()
