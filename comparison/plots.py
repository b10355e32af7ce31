"""Figures of a study (matplotlib, off-screen): profiles along lines, error against resolution."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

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
    from .registry import list_solvers

    registered = list_solvers()
    others = sorted(set(names) - set(registered))
    return {name: Style(_colour(i), MARKERS[i % len(MARKERS)]) for i, name in enumerate([*registered, *others])}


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
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.9 * nrow), squeeze=False, sharex=True)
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
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), frameon=False,
               bbox_to_anchor=(0.5, -0.02 - 0.03 * math.ceil(len(labels) / 4)))
    fig.suptitle(f"{problem}: profiles along {line}")
    fig.tight_layout()
    out = save(fig, path)
    plt.close(fig)
    return out


def _loglog_per_label(ax, table: pd.DataFrame, keep: pd.Series, x: str, y: str) -> None:
    """One log-log line of ``y`` against ``x`` per label for the rows ``keep``; styles from the whole table."""
    st = styles(list(zip(table["label"], table["solver"])))
    for label, c in table[keep].groupby("label", sort=False):
        c = c.sort_values(x)
        ax.loglog(c[x], c[y], label=label, ms=4, **st[label])


def convergence_figure(problem: str, table: pd.DataFrame, path: Path, error: str = "max_error") -> Path:
    """Error against spacing, log-log, one line per method and parameter set, with slopes 1 and 2.

    ``table`` has columns ``label, solver, dx, <error>``.
    """
    plt = pyplot()
    labels = table["label"].nunique() + 2
    wide = labels > 8  # a long legend goes beside the axes, not over the lines
    fig, ax = plt.subplots(figsize=(8.6 if wide else 5.2, max(3.9, 0.19 * labels) if wide else 3.9))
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
    ax.set_ylabel(error.replace("_", " ") + " at the final time")
    ax.set_title(f"{problem}: convergence" + (" (bands: range over the seeds)" if "seeds" in table and
                                              (table["seeds"] > 1).any() else ""))
    if wide:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    else:
        ax.legend(fontsize=7, loc="best", frameon=False)
    fig.tight_layout()
    out = save(fig, path)
    plt.close(fig)
    return out


def work_precision_figure(problem: str, table: pd.DataFrame, path: Path, error: str = "max_error") -> Path:
    """Error against CPU time (set-up + solve), log-log, one line per method and parameter set."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 3.9))
    _loglog_per_label(ax, table, (table[error] > 0) & (table["total_s"] > 0), "total_s", error)
    ax.set_xlabel("CPU time: set-up + solve (s)")
    ax.set_ylabel(error.replace("_", " "))
    ax.set_title(f"{problem}: work-precision")
    ax.legend(fontsize=7, loc="best", frameon=False)
    fig.tight_layout()
    out = save(fig, path)
    plt.close(fig)
    return out
