"""Executors: where a study's jobs run. ``serial`` in this process, ``process`` in a pool of
spawned worker processes, ``dask`` on a ``dask.distributed`` cluster (a LocalCluster, or any
scheduler). Jobs travel by cloudpickle; every executor gives identical values.

An executor knows nothing of what a job computes: it is handed the function that runs one
job (``run``, a module-level function, so that workers import it by name) and calls
``finish(i, result)`` as each result arrives.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

from .records import Job, RunResult, StudyInputError, empty_row

EXECUTORS = ("serial", "process", "dask")

Run = Callable[[Job], RunResult]
Finish = Callable[[int, RunResult], None]


def check_executor(kind: str) -> None:
    """Refuse an unknown executor name, before anything runs."""
    if kind not in EXECUTORS:
        raise StudyInputError(f"unknown executor {kind!r}; use {', '.join(EXECUTORS)}")


def execute(kind: str, jobs: Sequence[Job], index: Sequence[int], run: Run, finish: Finish,
            workers: int | None = None, scheduler: str | None = None) -> None:
    """Run ``jobs`` (their positions in the study: ``index``) with executor ``kind``."""
    check_executor(kind)
    if not jobs:
        return
    if kind == "serial":
        for i, job in zip(index, jobs):
            finish(i, run(job))
        return
    n = workers or min(len(jobs), os.cpu_count() or 1)
    (_process_pool if kind == "process" else _dask)(jobs, index, run, finish, n, scheduler)


def _process_pool(jobs: Sequence[Job], index: Sequence[int], run: Run, finish: Finish, n: int,
                  scheduler: str | None) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(run_pickled, _pickle(run, job)): (i, job) for i, job in zip(index, jobs)}
        for fut in as_completed(futures):
            i, job = futures[fut]
            finish(i, _unpickle_result(fut, job))


def _dask(jobs: Sequence[Job], index: Sequence[int], run: Run, finish: Finish, n: int, scheduler: str | None) -> None:
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise StudyInputError("the dask executor needs heatbench[dask] (dask.distributed)") from exc
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(run_pickled, _pickle(run, job), pure=False): (i, job) for i, job in zip(index, jobs)}
        for fut in dask_completed(list(futures)):
            i, job = futures[fut]
            finish(i, _unpickle_result(fut, job))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _pickle(run: Run, job: Job) -> bytes:
    import cloudpickle

    return cloudpickle.dumps((run, job))


def run_pickled(blob: bytes) -> bytes:
    """In a worker: unpickle ``(run, job)``, run it, pickle the result."""
    import cloudpickle

    run, job = cloudpickle.loads(blob)
    return cloudpickle.dumps(run(job))


def _unpickle_result(fut: object, job: Job) -> RunResult:
    import cloudpickle

    try:
        return cloudpickle.loads(fut.result())  # type: ignore[attr-defined]
    except Exception as exc:  # the worker itself died
        row = empty_row()
        row.update(problem=job.problem.name, solver=job.solver, resolution=job.resolution,
                   params=job.params_json, status="error", message=f"worker failed: {type(exc).__name__}: {exc}")
        return RunResult(row, [])
