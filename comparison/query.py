"""Find a study's runs and read their values: by problem, solver, resolution, parameters and times.

:class:`RunQuery` indexes the ``runs`` and ``values`` tables of a study (and its store, for
the fields) once, so that a report's tables can ask for "the ok runs of this solver at
this resolution on irregular particles" and "its value at this probe and time" without
knowing how the study was grouped: the same query answers for a quick and a full study.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .convergence import parse_params

if TYPE_CHECKING:  # annotations only
    from .harness import Study

#: Two output times closer than this are the same time.
TIME_TOL = 1e-12

Params = Mapping[str, Any]


def same_time(a: float, b: float) -> bool:
    """Whether two output times are the same (to :data:`TIME_TOL`)."""
    return abs(a - b) < TIME_TOL


class RunQuery:
    """The runs and values of a study, indexed by problem, run, probe and time.

    Parameters
    ----------
    study
        A :class:`~comparison.harness.Study` (``runs``, ``values`` and ``store``).
    order
        Solvers in the order every answer lists them; others follow alphabetically.

    Attributes
    ----------
    runs
        One row per run, with the parsed parameters ``p``, the probe output times
        ``times`` (a sorted tuple; empty for a run without values) and ``t_final``.
    """

    def __init__(self, study: Study, order: Sequence[str] = ()) -> None:
        self.order = tuple(order)
        runs = study.runs.drop_duplicates("run_id").reset_index(drop=True)
        runs["p"] = [parse_params(p) for p in runs["params"]]
        values = study.values.copy()
        probes = values[values["kind"] == "probe"]
        times = probes.groupby("run_id")["t"].apply(lambda s: tuple(sorted(set(s))))
        runs["times"] = [t if isinstance(t, tuple) else () for t in runs["run_id"].map(times)]
        runs["t_final"] = [t[-1] if t else math.nan for t in runs["times"]]
        runs["_o"] = [self.order_key(s) for s in runs["solver"]]
        runs = runs.sort_values(["problem", "_o", "solver", "params", "resolution"], kind="stable")
        self.runs = runs.drop(columns="_o").reset_index(drop=True)
        self.values = values
        self.store = study.store
        probes = probes.sort_values(["run_id", "probe", "t"], kind="stable")
        self._probe_t = probes["t"].to_numpy(dtype=float)
        self._probe_columns = {c: probes[c].to_numpy() for c in probes.columns if c not in ("run_id", "probe", "t")}
        #: (run_id, probe) -> the slice of its rows in the sorted probe columns
        self._probe_rows = {key: slice(int(rows[0]), int(rows[-1]) + 1)
                            for key, rows in probes.groupby(["run_id", "probe"], sort=False).indices.items()}
        lines = values[values["kind"] == "line"]
        self._lines = {k: g.sort_values(["t", "s"]) for k, g in lines.groupby(["run_id", "probe"], sort=False)}
        self._by_problem = {p: g for p, g in self.runs.groupby("problem", sort=False)}
        self._by_solver = {key: g for key, g in self.runs.groupby(["problem", "solver"], sort=False)}
        self._fields: dict[str, dict[str, np.ndarray] | None] = {}

    def order_key(self, solver: str) -> tuple[int, str]:
        """Sort key of a solver: its place in ``order``, then its name."""
        return (self.order.index(solver), solver) if solver in self.order else (len(self.order), solver)

    # -- runs ---------------------------------------------------------------------------
    def select(self, problem: str, solver: str | None = None, resolution: int | None = None,
               where: Callable[[Params], bool] | None = None, has_time: float | None = None,
               times: tuple[float, ...] | None = None) -> pd.DataFrame:
        """The runs of ``problem``, optionally of one solver and resolution, whose parameters
        pass ``where``, that have the output time ``has_time`` or exactly the output times
        ``times``. Runs without values (failures) pass the time filters, so that their
        status can fill a table's cell."""
        empty = self.runs.iloc[:0]
        r = self._by_problem.get(problem, empty) if solver is None else self._by_solver.get((problem, solver), empty)
        if resolution is not None:
            r = r[r["resolution"] == resolution]
        if where is not None:
            r = r[np.array([bool(where(p)) for p in r["p"]], dtype=bool)]
        if has_time is not None:
            keep = [s != "ok" or any(same_time(t, has_time) for t in ts) for s, ts in zip(r["status"], r["times"])]
            r = r[np.array(keep, dtype=bool)]
        if times is not None:
            keep = [s != "ok" or ts == tuple(times) for s, ts in zip(r["status"], r["times"])]
            r = r[np.array(keep, dtype=bool)]
        return r

    def ok(self, problem: str, solver: str | None = None, resolution: int | None = None,
           where: Callable[[Params], bool] | None = None) -> pd.DataFrame:
        """:meth:`select`, the runs that finished ``ok`` only."""
        r = self.select(problem, solver, resolution, where)
        return r[r["status"] == "ok"]

    def solvers(self, problem: str | None = None) -> list[str]:
        """The solvers that ran (on ``problem``), in order."""
        r = self.runs if problem is None else self.runs[self.runs["problem"] == problem]
        return sorted(r["solver"].unique(), key=self.order_key)

    # -- values -------------------------------------------------------------------------
    def probe(self, run_id: str, probe: str, t: float, column: str = "value") -> float:
        """``column`` (``value``, ``exact``, ``abs_error``) of a run at a probe and time; NaN if absent."""
        rows = self._probe_rows.get((run_id, probe))
        if rows is None:
            return math.nan
        if column not in self._probe_columns:
            raise KeyError(column)
        near = np.flatnonzero(np.abs(self._probe_t[rows] - t) < TIME_TOL)
        return float(self._probe_columns[column][rows][near[0]]) if near.size else math.nan

    def line(self, run_id: str, line: str) -> pd.DataFrame:
        """The samples of a run along a line (columns ``t, s, value, exact``...), by time and arc length."""
        return self._lines.get((run_id, line), self.values.iloc[:0])

    def fields(self, run_id: str) -> dict[str, np.ndarray] | None:
        """The stored fields of a run (``points``, ``times``, ``values``, ``exact``), or None."""
        if self.store is None:
            return None
        if run_id not in self._fields:
            try:
                self._fields[run_id] = self.store.fields(run_id)
            except Exception:
                self._fields[run_id] = None
        return self._fields[run_id]


def status(rows: pd.DataFrame) -> str:
    """What a table shows for a quantity no ok run gives: the statuses of the runs that tried,
    ``"not run"`` if none did, an em dash if they all finished."""
    if rows.empty:
        return "not run"
    bad = [s for s in rows["status"] if s != "ok"]
    return "/".join(sorted(set(bad))) if bad else "—"


def finest(rows: pd.DataFrame, prefer: int | None = None) -> int | None:
    """The resolution ``prefer`` if an ok run has it, else the finest an ok run has (None: no ok run)."""
    ok = rows[rows["status"] == "ok"]
    if ok.empty:
        return None
    ns = sorted(int(n) for n in ok["resolution"].unique())
    return prefer if prefer is not None and prefer in ns else ns[-1]
