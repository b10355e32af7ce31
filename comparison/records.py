"""What a run is and what it leaves: plain records shared by the harness, the store and the reports.

This module imports nothing else of :mod:`comparison` at run time, so every other module
may import it (the harness and the store meet here instead of importing each other).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # annotations only
    from .problem import Problem
    from .solver import Solver

#: The ``runs`` table: the contract's columns, then the harness's own.
RUN_COLUMNS = [
    "run_id", "problem", "solver", "resolution", "params", "n_points", "status", "message",
    "setup_s", "solve_s", "jit_s", "total_s", "steps", "max_error", "l2_error", "versions", "host",
]
EXTRA_RUN_COLUMNS = ["expected_order", "truth", "dx", "counters", "code_version", "output_times",
                     "repeats", "setup_s_min", "setup_s_max", "solve_s_min", "solve_s_max", "total_s_min", "total_s_max",
                     "warmup_s", "concurrent_runs"]
#: The timing columns a run's repeats give (see :data:`TIMING_SCHEMA`).
TIMED_COLUMNS = ("setup_s", "solve_s", "total_s")
#: What the timing columns of a run hold.
#:
#: A finished run is set up and solved up to ``repeats`` times (fewer once its repeats took
#: :data:`REPEAT_BUDGET_S` seconds in all), each time by a new solver object, after
#: one untimed warm-up (see :func:`comparison.harness.warm_up`). ``setup_s``, ``solve_s`` and
#: ``total_s`` are the medians over the repeats, each taken on its own (the median total is not
#: the sum of the other two medians); ``<col>_min`` and ``<col>_max`` are their spread. ``jit_s`` is
#: the compile time this run needed in its process: the warm-up's and the median repeat's.
#: ``warmup_s`` is the wall time of the warm-up (None: the process had warmed this solver, problem
#: and parameters up before, or the warm-up was turned off). A run that fails or diverges is
#: recorded once, not repeated: its ``repeats`` is 1. Rows stored before repeats existed read as
#: one repeat whose spread is the single value (:func:`with_repeat_columns`).
TIMING_SCHEMA = {
    "setup_s": "set-up seconds (points, neighbours, assembly), compile time excluded: median over the repeats",
    "solve_s": "solve seconds (the march to the output times), compile time excluded: median over the repeats",
    "total_s": "set-up + solve seconds, compile time included: median over the repeats",
    "jit_s": "compile seconds (FFCx, numba) this run needed in its process, warm-up included",
    "repeats": "how many times the run was set up and solved (failed or diverged runs: once)",
    "setup_s_min": "fastest set-up of the repeats", "setup_s_max": "slowest set-up of the repeats",
    "solve_s_min": "fastest solve of the repeats", "solve_s_max": "slowest solve of the repeats",
    "total_s_min": "fastest set-up + solve of the repeats", "total_s_max": "slowest set-up + solve of the repeats",
    "warmup_s": "seconds of the untimed warm-up run before the first timed repeat (None: none)",
    "concurrent_runs": "runs the executor ran at the same time on this machine (1: alone; with more, each had "
                       "a core of its own and one thread, and they shared the memory bandwidth)",
}
#: The ``values`` table: one row per run x output time x probe (and line sample).
VALUE_COLUMNS = ["run_id", "t", "probe", "x", "y", "z", "value", "exact", "abs_error"]
EXTRA_VALUE_COLUMNS = ["kind", "s"]
#: Every status a run can end with.
STATUSES = ("ok", "skipped", "unavailable", "error", "diverged", "timeout", "crashed")
#: Statuses whose stored runs are reused; the others may succeed next time.
REUSED_STATUSES = ("ok", "skipped", "diverged")
#: Timed repeats of each run in a study whose report compares CPU times (``heatbench run``, ``run-all``).
REPORT_REPEATS = 3
#: A run is repeated only while its repeats so far took less than this many seconds in all: a long
#: run is timed once (its timing noise is a small fraction of it), so repeats cost a study at most
#: this much per run and the short, noisy runs get their median.
REPEAT_BUDGET_S = 0.5
#: Samples along each of a problem's lines.
LINE_SAMPLES = 101

#: The counters a :class:`~comparison.Solution` may carry, with one name each for every solver.
#: A solver may add its own, but never under another spelling of one of these.
COUNTERS: dict[str, str] = {
    "steps": "time steps taken",
    "dt": "the time step used (the one chosen for dt = 'auto'; the largest where steps vary)",
    "dofs": "unknowns (degrees of freedom or particles)",
    "nnz": "non-zeros of the operator or system matrix",
    "factorizations": "LU or Cholesky factorisations",
    "nonlinear_iterations": "Newton or Picard iterations, summed over the steps",
    "nonlinear_solver": "'newton' or 'picard'",
    "linear_iterations": "Krylov iterations, summed over the solves",
    "stability_s": "seconds of set-up spent finding the stable explicit step (not in solve)",
    "min_spacing_over_h": "the smallest distance between two points (particles, nodes) over the smoothing length h",
    "fill_distance_over_h": "the fill distance (largest distance from a point of the domain to the nearest particle "
                            "or node) over the smoothing length h",
}
#: The counters of :data:`COUNTERS` that are real numbers (the others count: non-negative integers).
REAL_COUNTERS = ("dt", "stability_s", "min_spacing_over_h", "fill_distance_over_h")
#: Spellings that :data:`COUNTERS` replaced; the contract test refuses them.
RETIRED_COUNTERS = ("lu_factorisations", "factorisations", "newton_iterations", "picard_iterations",
                    "n_dofs", "iterations")


class StudyInputError(ValueError):
    """Bad input to a study: unknown name, impossible parameter or resolution."""


class RunTimeout(Exception):
    """Raised inside a run when it exceeds its time limit."""


def json_default(o: Any) -> Any:
    """``json.dumps`` for numpy scalars, tuples and sets; anything else by ``repr``."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, (tuple, set)):
        return list(o)
    return repr(o)


@dataclass(frozen=True)
class Job:
    """One run: a problem, a solver, a resolution and the solver's resolved parameters."""

    problem: Problem
    solver: str
    resolution: int
    params: Mapping[str, Any]
    solver_class: type[Solver] | None = None  # an unregistered solver object passed in
    timeout: float | None = None
    line_samples: int = LINE_SAMPLES
    repeats: int = 1  # timed set-ups and solves (the medians are kept)
    warmup: bool = True  # one untimed warm-up per solver, problem and parameters in a process
    concurrency: int = 1  # runs executing at the same time (the executor's workers on one machine); not in the key

    @property
    def params_json(self) -> str:
        """The parameters as JSON with sorted keys (the ``params`` column)."""
        return json.dumps(dict(self.params), sort_keys=True, default=json_default)


@dataclass
class RunResult:
    """Plain data from one run: a ``runs`` row, its ``values`` rows, and its fields."""

    run: dict[str, Any]
    values: list[dict[str, Any]]
    fields: dict[str, np.ndarray] = field(default_factory=dict)


def empty_row() -> dict[str, Any]:
    """A ``runs`` row with every column and no values."""
    return dict.fromkeys(RUN_COLUMNS + EXTRA_RUN_COLUMNS)


def check_repeats(repeats: Any) -> int:
    """A number of timed repeats: a whole number of at least 1."""
    if isinstance(repeats, bool) or not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise StudyInputError(f"repeats={repeats!r} must be a whole number of at least 1")
    return int(repeats)


def with_repeat_columns(row: dict[str, Any]) -> dict[str, Any]:
    """A stored ``runs`` row with the repeat columns filled where it has none (a row written before
    repeats existed was timed once: ``repeats`` 1, its spread the single value); every other value
    is kept as it is."""
    if row.get("repeats") is not None:
        return row
    out = dict(row)
    timed = any(out.get(c) is not None for c in TIMED_COLUMNS)
    out["repeats"] = 1 if timed or out.get("status") == "ok" else None
    for c in TIMED_COLUMNS:
        for end in ("min", "max"):
            out.setdefault(f"{c}_{end}", None)
            if out[f"{c}_{end}"] is None:
                out[f"{c}_{end}"] = out.get(c)
    out.setdefault("warmup_s", None)
    out.setdefault("concurrent_runs", None)
    return out
