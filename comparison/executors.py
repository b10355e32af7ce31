"""Executors: where a study's jobs run. ``serial`` in this process, ``process`` in worker
processes of its own (spawned), ``dask`` on a ``dask.distributed`` cluster (a LocalCluster,
or any scheduler). Jobs travel by cloudpickle; every executor gives identical values.

An executor knows nothing of what a job computes: it is handed the function that runs one
job (``run``, a module-level function, so that workers import it by name) and calls
``finish(i, result)`` as each result arrives.

A worker that dies (``os._exit``, ``abort``, a signal, the kernel's out-of-memory killer)
spoils only the run it held: that run is recorded as ``crashed`` with the exit code or the
signal, a new worker takes its place and the other runs go on. Workers ignore Ctrl-C (the
parent stops them) and end by themselves when their parent is gone.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from .records import Job, RunResult, StudyInputError, empty_row

EXECUTORS = ("serial", "process", "dask")

Run = Callable[[Job], RunResult]
Finish = Callable[[int, RunResult], None]

#: Seconds between a worker's looks at whether its parent is still alive.
PARENT_POLL_S = 0.5


def check_executor(kind: str, workers: int | None = None, scheduler: str | None = None) -> None:
    """Refuse an unknown executor name, a worker count below 1 and a scheduler address without
    the dask executor, before anything runs."""
    if kind not in EXECUTORS:
        raise StudyInputError(f"unknown executor {kind!r}; use {', '.join(EXECUTORS)}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise StudyInputError(f"workers={workers!r} must be a whole number of at least 1")
    if scheduler is not None and kind != "dask":
        raise StudyInputError(f"a scheduler address ({scheduler!r}) needs the dask executor (executor='dask'), "
                              f"not {kind!r}")
    if scheduler is not None and not str(scheduler).strip():
        raise StudyInputError("the scheduler address is empty")


def execute(kind: str, jobs: Sequence[Job], index: Sequence[int], run: Run, finish: Finish,
            workers: int | None = None, scheduler: str | None = None) -> None:
    """Run ``jobs`` (their positions in the study: ``index``) with executor ``kind``."""
    check_executor(kind, workers, scheduler)
    if not jobs:
        return
    if kind == "serial":
        for i, job in zip(index, jobs):
            finish(i, run(job))
        return
    n = workers or min(len(jobs), default_workers())
    (_process_pool if kind == "process" else _dask)(jobs, index, run, finish, n, scheduler)


def default_workers() -> int:
    """Worker processes when none are asked for: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


#: Environment variables that set a library's thread count: a worker gets the cores divided among the workers
THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _worker_threads(workers: int) -> Iterator[None]:
    """``os.environ`` with every thread count at the cores per worker (at least 1) while workers
    start (a spawned process copies it), so that ``workers`` processes do not each start a
    thread per core; variables the user set are kept."""
    share = str(max(1, default_workers() // max(1, workers)))
    added = [v for v in THREAD_VARIABLES if v not in os.environ]
    os.environ.update(dict.fromkeys(added, share))
    try:
        yield
    finally:
        for v in added:
            os.environ.pop(v, None)


# -- the process executor: one spawned worker per slot, each with its own pipe ----------------
def crashed_result(job: Job, message: str) -> RunResult:
    """The row of a run whose worker process died."""
    row = empty_row()
    row.update(problem=job.problem.name, solver=job.solver, resolution=job.resolution,
               params=job.params_json, status="crashed", message=message)
    return RunResult(row, [])


def death_message(exitcode: int | None) -> str:
    """What a worker's exit code says: ``"killed by signal SIGKILL ..."`` or ``"exited with code 1"``."""
    if exitcode is None:
        return "the worker process died (exit status unknown)"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        hint = " (out of memory?)" if -exitcode == signal.SIGKILL else ""
        return f"the worker process was killed by {name}{hint}"
    return f"the worker process exited with code {exitcode}"


class _Worker:
    """A spawned worker process and the parent's end of its pipe; ``job`` is what it holds."""

    def __init__(self, ctx: Any) -> None:
        parent, child = ctx.Pipe(duplex=True)
        self.conn = parent
        self.process = ctx.Process(target=worker_main, args=(child, os.getpid()), daemon=True,
                                   name="heatbench-worker")
        with _sigint_blocked():  # inherited through exec: Ctrl-C reaches the parent only
            self.process.start()
        child.close()
        self.job: tuple[int, Job] | None = None

    def send(self, i: int, job: Job, blob: bytes) -> None:
        self.job = (i, job)
        self.conn.send_bytes(blob)

    def stop(self, wait: float) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()
        self.process.join(wait)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(1.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in the starting thread while a worker starts: the worker inherits the mask through exec
    and ignores SIGINT before it unblocks it (:func:`worker_main`), so Ctrl-C reaches the parent only. A Ctrl-C
    meanwhile is not lost, as it was when the window ignored SIGINT: another thread of the parent takes it
    (the main thread raises at once), or it stays pending and is raised when the window closes."""
    if not hasattr(signal, "pthread_sigmask"):  # (no signal masks, as on Windows: ignored in the main thread)
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        ignored = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, ignored)
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def _signal_wakeup() -> Iterator[Any]:
    """A socket that a signal makes readable, whichever thread the kernel gives it to (``signal.set_wakeup_fd``):
    the pool waits on it beside its workers, so that a Ctrl-C taken by another thread of the parent (numpy's
    BLAS starts one) still wakes the main thread, which then raises ``KeyboardInterrupt``. None off the main
    thread (only the main thread runs Python's signal handlers)."""
    import socket

    if threading.current_thread() is not threading.main_thread():
        yield None
        return
    read, write = socket.socketpair()
    read.setblocking(False)
    write.setblocking(False)
    old = signal.set_wakeup_fd(write.fileno(), warn_on_full_buffer=False)
    try:
        yield read
    finally:
        signal.set_wakeup_fd(old)
        read.close()
        write.close()


def _drain(sock: Any) -> None:
    """Read what the signals wrote (one byte each)."""
    with contextlib.suppress(BlockingIOError, InterruptedError):
        while sock.recv(4096):
            pass


def _dispatch(ctx: Any, workers: list[_Worker], pending: deque, run: Run, n: int) -> None:
    """Start workers up to ``n`` and give each idle one the next pending job."""
    while pending and len(workers) < n:
        with _worker_threads(n):
            workers.append(_Worker(ctx))
    for w in list(workers):
        if w.job is None and pending:
            i, job = pending.popleft()
            try:
                w.send(i, job, _pickle(run, job))
            except OSError:  # it died idle: the job goes back to the queue
                pending.appendleft((i, job))
                workers.remove(w)
                w.stop(0.0)


def _process_pool(jobs: Sequence[Job], index: Sequence[int], run: Run, finish: Finish, n: int,
                  scheduler: str | None) -> None:
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    pending = deque(zip(index, jobs))
    workers: list[_Worker] = []
    clean = False
    with _signal_wakeup() as wakeup:
        try:
            while pending or any(w.job is not None for w in workers):
                _dispatch(ctx, workers, pending, run, n)
                busy = [w for w in workers if w.job is not None]
                ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]
                                 + ([wakeup] if wakeup is not None else [])))
                if wakeup in ready:  # a signal woke the wait: a Ctrl-C has been raised by now; any other: wait on
                    _drain(wakeup)
                done: list[tuple[int, RunResult]] = []
                for w in busy:
                    if w.conn not in ready and w.process.sentinel not in ready:
                        continue
                    assert w.job is not None
                    i, job = w.job
                    result = _receive(w)
                    if result is None:  # the worker died: its own run is marked, a new worker takes over
                        w.process.join(5.0)
                        workers.remove(w)
                        w.stop(0.0)
                        result = crashed_result(job, death_message(w.process.exitcode))
                    elif not w.process.is_alive():  # it answered, then died: not given another job
                        workers.remove(w)
                        w.stop(0.0)
                    w.job = None
                    done.append((i, result))
                _dispatch(ctx, workers, pending, run, n)  # the idle workers' next runs first: finish() writes the store
                for i, result in done:
                    finish(i, result)
            clean = True
        finally:
            for w in workers:  # at the end: EOF lets each worker return; on Ctrl-C or an error: at once
                w.stop(5.0 if clean else 0.0)


def _receive(w: _Worker) -> RunResult | None:
    """The result a worker sent, or None if it died without one."""
    import cloudpickle

    assert w.job is not None
    try:
        if not w.conn.poll():
            return None
        blob = w.conn.recv_bytes()
    except (EOFError, OSError):
        return None
    try:
        kind, payload = cloudpickle.loads(blob)
    except Exception as exc:
        kind, payload = "error", f"its result could not be read: {type(exc).__name__}: {exc}"
    if kind == "ok":
        return payload
    return _failed_result(w.job[1], str(payload))


def worker_main(conn: Any, parent: int) -> None:
    """A worker's loop: receive a pickled job, run it, send back ``("ok", result)`` or
    ``("error", message)``; return at the end of the pipe, exit when the parent is gone."""
    import cloudpickle

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # (blocked while it started: _sigint_blocked)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="heatbench-parent-watch").start()
    while True:
        try:
            blob = conn.recv_bytes()
        except (EOFError, OSError):
            return
        try:
            run, job = cloudpickle.loads(blob)
            out = cloudpickle.dumps(("ok", run(job)))
        except Exception as exc:  # unpickling the job or pickling its result failed
            out = cloudpickle.dumps(("error", f"{type(exc).__name__}: {exc}"))
        try:
            conn.send_bytes(out)
        except (EOFError, OSError):
            return


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


# -- dask -------------------------------------------------------------------------------------
def _dask(jobs: Sequence[Job], index: Sequence[int], run: Run, finish: Finish, n: int, scheduler: str | None) -> None:
    try:
        import dask
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise StudyInputError("the dask executor needs heatbench[dask] (dask.distributed)") from exc
    cluster = None
    if scheduler:
        client = Client(scheduler)
        slots = sum(int(w.get("nthreads", 1)) for w in client.scheduler_info().get("workers", {}).values())
    else:
        # a task whose worker died is given one more worker (allowed-failures 1): a run that only
        # shared the dying worker gets its chance, the run that killed it twice is marked crashed
        with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
            with _worker_threads(n):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        slots = n
    pending = deque(zip(index, jobs))
    running: dict[Any, tuple[int, Job]] = {}
    done = dask_completed()

    def submit() -> None:
        i, job = pending.popleft()
        fut = client.submit(run_pickled, _pickle(run, job), pure=False, retries=0)
        running[fut] = (i, job)
        done.add(fut)

    try:
        # as many tasks in flight as worker threads, so that a worker holds one run at a time
        for _ in range(min(max(slots, 1), len(pending))):
            submit()
        for fut in done:
            i, job = running.pop(fut)
            finish(i, _unpickle_result(fut, job))
            if pending:
                submit()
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
    except Exception as exc:
        if type(exc).__name__ == "KilledWorker":  # the worker process died running it
            return crashed_result(job, f"the dask worker process died running it ({exc})")
        return _failed_result(job, f"{type(exc).__name__}: {exc}")


def _failed_result(job: Job, message: str) -> RunResult:
    row = empty_row()
    row.update(problem=job.problem.name, solver=job.solver, resolution=job.resolution,
               params=job.params_json, status="error", message=f"worker failed: {message}")
    return RunResult(row, [])

