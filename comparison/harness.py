"""The harness: runs problems x solvers x resolutions x parameters, with one yardstick.

The harness owns the clock and the norms. For every run it resolves the parameters,
asks the solver whether it supports the problem, times ``setup`` and ``solve`` (compile
time apart), checks the values are finite, and measures the errors at the final output
time on the solver's own points and at the probes, against the exact solution or the
problem's reference. Every outcome is a row: one run's failure never stops the others.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import platform
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import metrics, references
from .executors import check_executor, default_workers, execute
from .fingerprint import code_version, problem_fingerprint, run_key
from .jobs import estimated_steps, expand_params, make_jobs, registered_class
from .problem import Problem, evaluate_field, line_points
from .records import (
    EXTRA_RUN_COLUMNS,
    EXTRA_VALUE_COLUMNS,
    LINE_SAMPLES,
    REPEAT_BUDGET_S,
    RUN_COLUMNS,
    STATUSES,
    VALUE_COLUMNS,
    Job,
    RunResult,
    RunTimeout,
    StudyInputError,
    check_repeats,
    empty_row,
    json_default,
)
from .registry import UnknownNameError, get_reference, get_solver
from .solution import Solution
from .solver import Solver
from .store import Store

__all__ = [
    "EXTRA_RUN_COLUMNS", "EXTRA_VALUE_COLUMNS", "LINE_SAMPLES", "RUN_COLUMNS", "STATUSES", "VALUE_COLUMNS",
    "Batch", "Job", "RunResult", "RunTimeout", "Study", "StudyInputError", "code_version", "expand_params", "make_jobs",
    "plan_study", "problem_fingerprint", "run_batches", "run_job", "run_key", "run_study", "truth_for", "warm_up",
]

#: A field ``f(x, t)``: the exact solution or a reference.
Field = Callable[[np.ndarray, float], Any]

_VERSION_PACKAGES = ("numpy", "scipy", "scikit-fem", "fenics-dolfinx", "dolfinx-solver-real", "pandas")


@functools.cache
def library_versions() -> str:
    """JSON of the Python and library versions that produced a run (read once per process:
    ``importlib.metadata`` scans the installed distributions at every call, about 2 ms)."""
    out = {"python": platform.python_version(), "heatbench": _version("heatbench")}
    for pkg in _VERSION_PACKAGES:
        v = _version(pkg)
        if v:
            out[pkg] = v
    return json.dumps(out, sort_keys=True)


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


# -- the truth a run is measured against ---------------------------------------------------
def truth_for(problem: Problem) -> tuple[Field | None, str]:
    """The field errors are measured against, and a description of it.

    A reference is built once per problem (by fingerprint) and process, through the one
    reference cache (:mod:`comparison.references`).
    """
    if problem.exact is not None:
        return problem.exact, "exact"
    if problem.reference:
        name = problem.reference
        ref = references.cached(name, "harness", problem, {}, lambda: get_reference(name)(problem))
        desc = getattr(ref, "description", None) or f"reference {problem.reference}"
        return ref, str(desc)
    return None, "none"


# -- running one job -----------------------------------------------------------------------
class _TimeLimit:
    """Raise :class:`RunTimeout` after ``seconds`` (SIGALRM; main thread only). ``fired`` says
    whether it did, for the library that catches the exception and raises another in its place."""

    def __init__(self, seconds: float | None) -> None:
        self.seconds = seconds
        self.fired = False
        self.message = f"run exceeded its time limit of {seconds:g} s" if seconds else ""
        self._old: Any = None

    def _enabled(self) -> bool:
        return bool(self.seconds) and threading.current_thread() is threading.main_thread() \
            and hasattr(signal, "setitimer")

    def _handler(self, signum: int, frame: Any) -> None:
        self.fired = True
        raise RunTimeout(self.message)

    def __enter__(self) -> _TimeLimit:
        if self._enabled():
            self._old = signal.signal(signal.SIGALRM, self._handler)
            signal.setitimer(signal.ITIMER_REAL, float(self.seconds or 0))
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._enabled():
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self._old)


def _mpi_world() -> tuple[int, int]:
    """``(rank, size)`` of MPI_COMM_WORLD if mpi4py is loaded, else ``(0, 1)``."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is None:
        return 0, 1
    return int(mpi.COMM_WORLD.rank), int(mpi.COMM_WORLD.size)


def _is_root() -> bool:
    return _mpi_world()[0] == 0


def run_job(job: Job) -> RunResult:
    """Run one job and measure it; never raises for a failure of the solver.

    After one untimed warm-up (:func:`warm_up`), the run is set up and solved ``job.repeats``
    times, each time by a new solver object; the row keeps the median and the range of the
    set-up, solve and total times (:data:`comparison.records.TIMING_SCHEMA`) and the errors of
    the first solution. A run that fails or diverges is recorded at its first try, not repeated.
    """
    problem = job.problem
    row = empty_row()
    row.update(problem=problem.name, solver=job.solver, resolution=int(job.resolution),
               params=job.params_json, versions=library_versions(), host=socket.gethostname(),
               dx=problem.domain.spacing(job.resolution), steps=None, n_points=None,
               output_times=json.dumps(list(problem.output_times)), concurrent_runs=int(job.concurrency))
    values: list[dict[str, Any]] = []
    fields: dict[str, np.ndarray] = {}
    cls = job.solver_class
    if cls is None:
        try:
            cls = get_solver(job.solver)
        except UnknownNameError as exc:
            row.update(status="unavailable", message=str(exc))
            return RunResult(row, values)
    row["code_version"] = code_version(cls)
    ok, reason = cls.available()
    if not ok:
        row.update(status="unavailable", message=reason)
        return RunResult(row, values)
    start = time.perf_counter()
    try:
        solver = cls(**job.params)  # the parameters are bound here, once
        missing = cls.missing_features(problem)
        if missing:
            row.update(status="skipped", message=f"{job.solver} does not support {', '.join(missing)}")
            return RunResult(row, values)
        supported, reason = solver.supports(problem)
        if not supported:
            row.update(status="skipped", message=reason or "not supported")
            return RunResult(row, values)
        with contextlib.suppress(Exception):
            row["expected_order"] = _expected(solver.expected_order(problem), problem)
    except Exception as exc:  # the run failed; the study goes on
        row.update(status="error", message=_one_line(exc), total_s=time.perf_counter() - start, repeats=1)
        return RunResult(row, values)
    warm = warm_up(cls, job) if job.warmup else None
    row["warmup_s"] = None if warm is None else warm[0]
    timings: list[tuple[float, float, float, float]] = []  # set-up, solve, compile, total of each repeat
    solution: Any = None
    for k in range(job.repeats):
        start = time.perf_counter()
        limit = _TimeLimit(job.timeout)
        try:
            if k:
                solver = cls(**job.params)
            with limit:
                t0 = time.perf_counter()
                solver.setup(problem, job.resolution)
                t1 = time.perf_counter()
                jit_setup = solver.jit_seconds
                answer = solver.solve()
                t2 = time.perf_counter()
            if limit.fired:  # the code it interrupted swallowed the exception and went on
                raise RunTimeout(limit.message)
        except Exception as exc:  # the run failed (at its first try: recorded once); the study goes on
            if timings and (isinstance(exc, RunTimeout) or limit.fired):
                break  # a later repeat over the time limit: the repeats done are kept
            if isinstance(exc, RunTimeout) or limit.fired:
                row.update(status="timeout", message=limit.message, total_s=time.perf_counter() - start, repeats=1)
            else:
                row.update(status="error", message=_one_line(exc), total_s=time.perf_counter() - start, repeats=1)
            return RunResult(row, values)
        jit = solver.jit_seconds
        timings.append((t1 - t0 - jit_setup, t2 - t1 - (jit - jit_setup), jit, t2 - t0))
        if k == 0:
            solution = answer
            failed = _unfinished(job, solution, row, timings)
            if failed is not None:
                return failed
        del answer
        if sum(t[3] for t in timings) >= REPEAT_BUDGET_S:
            break  # a long run: its repeats so far are enough (records.REPEAT_BUDGET_S)
    times = np.asarray(timings, dtype=float)  # (repeats, 4): set-up, solve, compile, total
    med, lo, hi = np.median(times, axis=0), times.min(axis=0), times.max(axis=0)
    row.update(setup_s=float(med[0]), solve_s=float(med[1]), jit_s=float(med[2]) + (0.0 if warm is None else warm[1]),
               total_s=float(med[3]), repeats=len(timings), setup_s_min=float(lo[0]), setup_s_max=float(hi[0]),
               solve_s_min=float(lo[1]), solve_s_max=float(hi[1]), total_s_min=float(lo[3]), total_s_max=float(hi[3]))
    try:
        truth, truth_desc = truth_for(problem)
        row["truth"] = truth_desc
        values, fields, errs = _measure(problem, solution, truth, job.line_samples)
        row.update(errs)
        row.update(status="ok", message=None)
    except Exception as exc:
        row.update(status="error", message=f"measuring the solution failed: {_one_line(exc)}")
    return RunResult(row, values, fields)


def _timed_too_few(run: dict[str, Any], repeats: int) -> bool:
    """Whether a stored ok run was timed fewer times than ``repeats`` asks, and not because its
    repeats reached :data:`~comparison.records.REPEAT_BUDGET_S`."""
    done = int(run.get("repeats") or 1)
    spent = float(run.get("total_s") or 0.0) * done
    return done < repeats and spent < REPEAT_BUDGET_S


def _unfinished(job: Job, solution: Any, row: dict[str, Any],
                timings: list[tuple[float, float, float, float]]) -> RunResult | None:
    """The row of a first try whose answer is no :class:`Solution` (``error``) or holds non-finite
    values (``diverged``), timed once; None for a sound solution."""
    if isinstance(solution, Solution):
        row["n_points"] = int(solution.n_points)
        row["steps"] = solution.counters.get("steps")
        row["counters"] = json.dumps(solution.counters, sort_keys=True, default=json_default)
    if isinstance(solution, Solution) and np.all(np.isfinite(solution.values)):
        return None
    setup, solve, jit, total = timings[0]
    row.update(setup_s=setup, solve_s=solve, jit_s=jit, total_s=total, repeats=1)
    if not isinstance(solution, Solution):
        row.update(status="error", message=f"{job.solver}: solve() returned {_describe(solution)}, not a Solution")
        return RunResult(row, [])
    bad = int(np.argmax(~np.all(np.isfinite(solution.values), axis=1)))
    row.update(status="diverged", message=f"non-finite values from t = {solution.times[bad]:g} on")
    return RunResult(row, [])


# -- the warm-up ---------------------------------------------------------------------------
#: The resolution of the warm-up run (or the run's own, if coarser).
WARMUP_RESOLUTION = 5
#: The warm-up marches to this fraction of the problem's first output time (a few steps).
WARMUP_TIME_FRACTION = 1e-3
#: What this process has warmed up: (solver class, problem fingerprint, parameters).
_WARMED: set[tuple[str, str, str]] = set()


def warm_up(cls: type[Solver], job: Job) -> tuple[float, float] | None:
    """One untimed run of ``cls`` on the job's problem and parameters at a coarse resolution
    (:data:`WARMUP_RESOLUTION`) and a short time (:data:`WARMUP_TIME_FRACTION` of the first output
    time), once per solver class, problem and parameters in a process, so that what a first call
    pays (imports, lazy initialisation, compiling or loading compiled code, caches) is not counted
    as the set-up or solve of the first timed run.

    Returns ``(seconds, compile seconds)`` of the warm-up, or None where this process had done
    it before. A warm-up that fails or overruns the job's time limit is passed over: the timed
    run then meets the same trouble and records it.
    """
    key = (f"{cls.__module__}.{cls.__qualname__}", problem_fingerprint(job.problem), job.params_json)
    if key in _WARMED:
        return None
    _WARMED.add(key)
    problem = job.problem
    start = time.perf_counter()
    solver: Solver | None = None
    try:
        short = problem.with_(output_times=(float(problem.output_times[0]) * WARMUP_TIME_FRACTION,))
        solver = cls(**job.params)
        with _TimeLimit(job.timeout):
            solver.setup(short, min(int(job.resolution), WARMUP_RESOLUTION))
            solver.solve()
    except Exception:  # the timed run meets the same trouble and records it
        pass
    return time.perf_counter() - start, float(solver.jit_seconds) if solver is not None else 0.0


def _describe(obj: Any) -> str:
    """``None``, or ``a tuple`` / ``an ndarray``: what came back instead of a Solution."""
    if obj is None:
        return "None"
    name = type(obj).__name__
    return f"{'an' if name[:1].lower() in 'aeiou' else 'a'} {name}"


def _expected(order: float | None, problem: Problem) -> float | None:
    """The solver's order, capped by the problem's ``info["max_order"]``: what its solution's
    regularity allows in the max norm (a re-entrant corner's singularity, say)."""
    limit = problem.info.get("max_order")
    if order is None or limit is None:
        return order
    return min(float(order), float(limit))


def _one_line(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    text = f"{type(exc).__name__}: {msg[0] if msg else ''}".strip()
    tb = traceback.extract_tb(exc.__traceback__)
    if tb:
        last = tb[-1]
        text += f" (at {Path(last.filename).name}:{last.lineno})"
    return text


def _measure(problem: Problem, solution: Solution, truth: Field | None,
             samples: int) -> tuple[list[dict[str, Any]], dict[str, np.ndarray], dict[str, Any]]:
    """Probe and line values at every output time; errors at the final time."""
    rows: list[dict[str, Any]] = []
    dim = problem.dim
    probe_names = list(problem.probes)
    probe_x = np.array([problem.probes[n] for n in probe_names], dtype=float).T.reshape(dim, -1)
    line_sets = {name: line_points(pts, samples) for name, pts in problem.lines.items()}
    fields: dict[str, np.ndarray] = {"points": solution.points, "times": solution.times, "values": solution.values}
    exact_fields = []
    for t in solution.times:
        t = float(t)
        groups: list[tuple[str, list[str], np.ndarray, np.ndarray | None]] = [("probe", probe_names, probe_x, None)]
        for lname, (lx, s) in line_sets.items():
            groups.append(("line", [lname] * lx.shape[1], lx, s))
        for kind, names, x, arc in groups:
            if x.shape[1] == 0:
                continue
            v = solution.evaluate(x, t)
            ex = evaluate_field(truth, x, t) if truth is not None else np.full(x.shape[1], np.nan)
            for k in range(x.shape[1]):
                rows.append({
                    "t": t, "probe": names[k], "kind": kind, "s": None if arc is None else float(arc[k]),
                    "x": float(x[0, k]), "y": float(x[1, k]) if dim > 1 else None,
                    "z": float(x[2, k]) if dim > 2 else None, "value": float(v[k]),
                    "exact": float(ex[k]), "abs_error": float(abs(v[k] - ex[k])),
                })
        if truth is not None:
            exact_fields.append(evaluate_field(truth, solution.points, t))
    errs: dict[str, Any] = {"max_error": None, "l2_error": None}
    if truth is not None:
        fields["exact"] = np.array(exact_fields)
        t_end = float(solution.times[-1])
        u, ex = solution.values[-1], exact_fields[-1]
        probe_err = [r["abs_error"] for r in rows if r["kind"] == "probe" and r["t"] == t_end]
        errs["max_error"] = max(metrics.max_error(u, ex), max(probe_err, default=0.0))
        errs["l2_error"] = metrics.l2_error(u, ex)
    return rows, fields, errs


# -- memory ----------------------------------------------------------------------------------
def memory_floor(job: Job) -> int | None:
    """Bytes a job needs at the least, whatever the method (None where the domain has no grid).

    Every method holds its points, the values at every output time and an operator with at
    least the ``2 dim + 1`` entries per row of the Laplacian's smallest stencil (CSR: an
    8-byte value and a 4-byte column index each); the estimate leaves out everything else, so
    a run it refuses cannot fit.
    """
    shape = getattr(job.problem.domain, "grid_shape", None)
    if shape is None:
        return None
    n = float(np.prod([float(k) for k in shape(job.resolution)]))
    dim, nt = job.problem.dim, len(job.problem.output_times)
    return int(n * (8 * (dim + nt + 2) + 12 * (2 * dim + 1)))


def available_memory() -> int | None:
    """Bytes of memory available to this process: the system's available memory, or the
    cgroup's limit less its use where that is smaller (None where neither can be read)."""
    found = []
    with contextlib.suppress(OSError, ValueError, IndexError):
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
    with contextlib.suppress(OSError, ValueError):
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            found.append(int(limit) - int(Path("/sys/fs/cgroup/memory.current").read_text().strip()))
    if not found:
        with contextlib.suppress(AttributeError, ValueError, OSError):
            import os

            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    return min(found) if found else None


def _too_big(i: int, job: Job, key: str, results: list[RunResult | None]) -> bool:
    """Mark job ``i`` skipped (not stored) if it cannot fit in the memory available."""
    need = memory_floor(job)
    if need is None:
        return False
    have = available_memory()
    if have is None or need <= have:
        return False
    row = empty_row()
    row.update(run_id=key, problem=job.problem.name, solver=job.solver, resolution=int(job.resolution),
               params=job.params_json, status="skipped",
               message=f"needs at least {_gib(need)} of memory, {_gib(have)} available: not started "
                       "(force=True, or --force, starts it anyway)")
    results[i] = RunResult(row, [])
    return True


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


# -- the study -------------------------------------------------------------------------------
@dataclass
class Study:
    """The outcome of :func:`run_study`: ``runs`` and ``values`` DataFrames, and the timed
    ``repeats`` asked for each run."""

    runs: pd.DataFrame
    values: pd.DataFrame
    store: Store | None = None
    repeats: int = 1

    def ok(self) -> pd.DataFrame:
        """The runs that finished with status ``ok``."""
        return self.runs[self.runs["status"] == "ok"]


def run_study(
    problems: Iterable[str | Problem] | str | Problem,
    solvers: Iterable[str | type[Solver] | Solver] | str | type[Solver],
    resolutions: Iterable[int] | int,
    params: Mapping[str, Any] | None = None,
    executor: str = "serial",
    store: Store | str | Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    timeout: float | None = None,
    progress: bool = False,
    missing: str = "raise",
    line_samples: int = LINE_SAMPLES,
    force: bool = False,
    repeats: int = 1,
    warmup: bool = True,
) -> Study:
    """Run every problem with every solver at every resolution and parameter set.

    Parameters
    ----------
    problems, solvers
        Names or objects (a name, an object or a list of them).
    resolutions
        Points along the shortest edge, each at least 3.
    params
        Solver name to parameters; list values are swept. ``"*"`` applies to every solver
        that has the parameter, as does a bare parameter name (``{"dt": 0.05}``), which at
        least one of the solvers must have; ``"solver.key"`` to one.
    executor
        ``"serial"``, ``"process"`` (a pool of worker processes) or ``"dask"``
        (``dask.distributed``: a LocalCluster, or ``scheduler`` if given).
    store
        A :class:`comparison.store.Store` or a path to ``results.sqlite``: finished runs
        are read from it instead of run again, and each new run is written as it ends.
    workers
        Worker processes of the ``process`` and ``dask`` executors (at least 1).
    timeout
        Seconds per run (positive); a run over it is recorded as ``timeout``.
    missing
        ``"raise"`` for an unknown solver name, or ``"record"`` it as ``unavailable``.
    force
        Start even a run that will not fit in the memory available here (by
        :func:`memory_floor`); without it such a run is ``skipped``, saying both numbers,
        and not stored (it may fit another time).
    repeats
        Timed set-ups and solves of each run (at least 1; reports use
        :data:`~comparison.records.REPORT_REPEATS`): the run keeps the median times and their
        range. A stored run timed fewer times than asked is run again; a failed or diverged
        run is tried once.
    warmup
        One untimed warm-up per solver, problem and parameters in each process before the
        first timed run (:func:`warm_up`), so that first-call costs are not counted.
    """
    check_executor(executor, workers, scheduler)
    batch = plan_study(problems, solvers, resolutions, params, store, scheduler=scheduler, timeout=timeout,
                       missing=missing, line_samples=line_samples, force=force, repeats=repeats, warmup=warmup)
    run_batches([batch], executor, workers=workers, scheduler=scheduler, progress=progress)
    return batch.study()


@dataclass
class Batch:
    """The runs of one :func:`run_study` call, planned by :func:`plan_study`: the jobs, their
    store keys, the results found in the store (or marked skipped) and the positions still to run.
    :func:`run_batches` runs the rest of many batches in one executor; :meth:`study` gives the tables."""

    jobs: list[Job]
    keys: list[str]
    results: list[RunResult | None]
    todo: list[int]
    store: Store | None
    repeats: int

    def finish(self, i: int, result: RunResult) -> None:
        """Job ``i``'s result: keyed, kept and written to the store as it arrives."""
        result.run["run_id"] = self.keys[i]
        for v in result.values:
            v["run_id"] = self.keys[i]
        self.results[i] = result
        if self.store is not None:
            self.store.save(self.keys[i], result)

    def study(self) -> Study:
        """The ``runs`` and ``values`` tables of the batch's results, in the jobs' order."""
        done = [r for r in self.results if r is not None]
        runs = pd.DataFrame([r.run for r in done], columns=RUN_COLUMNS + EXTRA_RUN_COLUMNS)
        vals = pd.DataFrame([v for r in done for v in r.values], columns=VALUE_COLUMNS + EXTRA_VALUE_COLUMNS)
        return Study(runs, vals, self.store, self.repeats)


def plan_study(
    problems: Iterable[str | Problem] | str | Problem,
    solvers: Iterable[str | type[Solver] | Solver] | str | type[Solver],
    resolutions: Iterable[int] | int,
    params: Mapping[str, Any] | None = None,
    store: Store | str | Path | None = None,
    *,
    scheduler: str | None = None,
    timeout: float | None = None,
    missing: str = "raise",
    line_samples: int = LINE_SAMPLES,
    force: bool = False,
    repeats: int = 1,
    warmup: bool = True,
) -> Batch:
    """The jobs of :func:`run_study` (same arguments) with what the store already holds: nothing runs.

    Bad input raises here, before anything runs."""
    if isinstance(problems, (str, Problem)):
        problems = [problems]
    if isinstance(solvers, (str, Solver)) or (isinstance(solvers, type) and issubclass(solvers, Solver)):
        solvers = [solvers]
    if isinstance(resolutions, (int, np.integer)):
        resolutions = [int(resolutions)]
    repeats = check_repeats(repeats)
    jobs = [dataclasses.replace(j, repeats=repeats, warmup=bool(warmup))
            for j in make_jobs(problems, solvers, resolutions, params, missing=missing, timeout=timeout,
                               line_samples=line_samples)]
    root = _is_root()
    if store is not None and not isinstance(store, Store):
        store = Store(store) if root else None
    if not root:
        store = None
    db: Store | None = store

    results: list[RunResult | None] = [None] * len(jobs)
    keys = [run_key(j, j.solver_class or registered_class(j.solver)) for j in jobs]
    todo = []
    # under MPI every rank must run the same jobs (collective solves), so rank 0 only writes
    reuse = db is not None and _mpi_world()[1] == 1
    for i, key in enumerate(keys):
        cached = db.load(key) if db is not None and reuse else None
        if cached is not None and cached.run.get("status") == "ok" and _timed_too_few(cached.run, repeats):
            cached = None  # timed fewer times than asked: timed again (the same key, so it is replaced)
        if cached is not None:
            results[i] = cached
        else:
            todo.append(i)
    if not force and scheduler is None:  # a remote scheduler's workers have memory of their own
        todo = [i for i in todo if not _too_big(i, jobs[i], keys[i], results)]
    if db is not None and db.unreadable:
        print(f"heatbench: note: {len(db.unreadable)} stored run(s) in {db.path} could not be read and are "
              "computed again", file=sys.stderr)
    return Batch(jobs, keys, results, todo, db, repeats)


def run_batches(batches: Sequence[Batch], executor: str = "serial", *, workers: int | None = None,
                scheduler: str | None = None, progress: bool = False) -> None:
    """Run what ``batches`` still need in one executor (one pool of workers for them all).

    The serial executor runs them in order. The others take the longest-looking runs first
    (points times steps, :func:`work_estimate`), so that a long run does not start last and
    leave the other workers idle; each job then says how many ran at once (``concurrent_runs``).
    """
    check_executor(executor, workers, scheduler)
    items = [(b, i) for b in batches for i in b.todo]
    if executor != "serial":
        items.sort(key=lambda bi: -work_estimate(bi[0].jobs[bi[1]]))
    at_once = concurrency(executor, len(items), workers, scheduler)
    # a worker gets each class as this process has it registered (at run time, say)
    pooled = executor != "serial"
    jobs = [dataclasses.replace(j, concurrency=at_once, solver_class=j.solver_class or
                                (registered_class(j.solver) if pooled else None))
            for j in (b.jobs[i] for b, i in items)]
    total = sum(len(b.jobs) for b in batches)
    bar = _progress(total, total - len(items), progress and _is_root())

    def finish(k: int, result: RunResult) -> None:
        b, i = items[k]
        b.finish(i, result)
        if bar is not None:
            j = b.jobs[i]
            bar.set_postfix_str(f"{j.problem.name} {j.solver} N={j.resolution}: {result.run['status']}")
            bar.update(1)

    try:
        execute(executor, jobs, list(range(len(items))), run_job, finish, workers, scheduler)
    finally:
        if bar is not None:
            bar.close()


def concurrency(executor: str, jobs: int, workers: int | None, scheduler: str | None) -> int:
    """How many runs execute at once on one machine: 1 (serial), the process pool's workers, or
    the local dask cluster's (a remote scheduler's workers are elsewhere: taken as 1 each)."""
    if executor == "serial" or jobs <= 1 or (executor == "dask" and scheduler is not None):
        return 1
    return max(1, min(jobs, workers or default_workers()))


def work_estimate(job: Job) -> float:
    """A rough size of a run, for ordering only: its points (the grid's, or the resolution to the
    dimension) times its steps where known (else 1000)."""
    shape = getattr(job.problem.domain, "grid_shape", None)
    points = float(np.prod(shape(job.resolution))) if shape is not None else float(job.resolution) ** job.problem.dim
    steps = estimated_steps(job)
    return points * float(steps if steps is not None else 1000)


def _progress(total: int, done: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    # disable=None: no bar when stderr is not a terminal (CI logs, pipes)
    return tqdm(total=total, initial=done, unit="run", dynamic_ncols=True, file=sys.stderr, disable=None)
