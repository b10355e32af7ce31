"""Faults that must not spread: a crashing worker, Ctrl-C, a solver returning nonsense, a study
whose runs all fail, a corrupt store. Each asserts what happens to the other runs and the store."""

from __future__ import annotations

import contextlib
import gc
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from heatbench_toyplugin import ToyFD, toy_decay

from comparison import run_study
from comparison.executors import PARENT_POLL_S
from comparison.store import Store

PLUGIN = Path(__file__).parent / "plugin"


class Exits(ToyFD):
    name = "exits"

    def solve(self):
        os._exit(1)


class Aborts(ToyFD):
    name = "aborts"

    def solve(self):
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # no core file
        os.abort()


class Killed(ToyFD):
    name = "killed"

    def solve(self):
        os.kill(os.getpid(), signal.SIGKILL)  # as the out-of-memory killer does


# -- a crashing worker marks only its own run -----------------------------------------------------
def test_a_crashing_worker_marks_only_its_own_run():
    problem = toy_decay()
    study = run_study([problem], [Exits, ToyFD, Aborts, Killed], [11, 21], executor="process", workers=2)
    by = {(r.solver, r.resolution): r for r in study.runs.itertuples()}
    assert len(by) == 8
    for n in (11, 21):
        assert by[("toy-fd", n)].status == "ok"
        assert by[("exits", n)].status == "crashed" and "exited with code 1" in by[("exits", n)].message
        assert by[("aborts", n)].status == "crashed" and "SIGABRT" in by[("aborts", n)].message
        assert by[("killed", n)].status == "crashed" and "SIGKILL" in by[("killed", n)].message
    # the good runs are the serial runs, to the last bit
    serial = run_study([problem], [ToyFD], [11, 21])
    a = serial.runs.set_index("run_id")["max_error"]
    b = study.runs.set_index("run_id")["max_error"]
    assert (a == b.loc[a.index]).all()
    ok_ids = set(study.runs.loc[study.runs["status"] == "ok", "run_id"])
    np.testing.assert_array_equal(
        np.sort(serial.values["value"].to_numpy()),
        np.sort(study.values.loc[study.values["run_id"].isin(ok_ids), "value"].to_numpy()))


def test_a_dying_dask_worker_marks_only_its_own_run():
    pytest.importorskip("dask.distributed")
    study = run_study([toy_decay()], [Exits, ToyFD], [11, 21], executor="dask", workers=2)
    status = {(r.solver, r.resolution): r.status for r in study.runs.itertuples()}
    assert status == {("exits", 11): "crashed", ("exits", 21): "crashed", ("toy-fd", 11): "ok", ("toy-fd", 21): "ok"}
    assert all("worker process died" in m for m in study.runs.loc[study.runs["status"] == "crashed", "message"])


# -- Ctrl-C: prompt, one line, exit 130, finished runs kept, no process left behind ---------------
SLOW_PLUGIN = '''
import time
from heatbench_toyplugin import ToyFD


class Slow(ToyFD):
    """N = 7 and 9 sleep for two minutes; N = 11 (the pool starts the largest runs first) and 5 (the
    warm-up's resolution) finish at once."""

    name = "slow-toy"

    def solve(self):
        if self.x.size in (7, 9):
            time.sleep(120)
        return super().solve()
'''


def plugin_site(tmp: Path) -> Path:
    """A site folder with the toy plugin and a slow solver, registered by entry points."""
    site = tmp / "site"
    info = site / "slowtoy-0.1.dist-info"
    info.mkdir(parents=True)
    shutil.copy(PLUGIN / "heatbench_toyplugin.py", site)
    (site / "slowtoy.py").write_text(SLOW_PLUGIN)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: slowtoy\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[heatbench.solvers]\nslow-toy = slowtoy:Slow\n\n"
                                           "[heatbench.problems]\ntoy-decay = heatbench_toyplugin:toy_decay\n")
    return site


def processes_with(marker: str) -> list[int]:
    """The processes whose environment holds ``marker`` (children inherit it)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if marker.encode() in (d / "environ").read_bytes():
                    found.append(int(d.name))
            except OSError:
                continue
    return found


def start_slow_study(tmp: Path, marker: str, **extra_env: str) -> tuple[subprocess.Popen, Path]:
    """``heatbench run`` with the process executor on four slow toy runs, in its own session;
    returns once the first run (N = 11: the pool starts the largest runs first) is in the store."""
    key, value = marker.split("=")
    env = {**os.environ, "PYTHONPATH": str(plugin_site(tmp)), key: value, **extra_env}
    db = tmp / "out" / "results.sqlite"
    proc = subprocess.Popen([sys.executable, "-m", "comparison.cli", "run", "toy-decay", "--solver", "slow-toy",
                             "-n", "5", "7", "9", "11", "--executor", "process", "--workers", "2", "--out",
                             str(db.parent), "--no-progress"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if db.exists():
            with Store(db) as s:
                if len(s) >= 1:
                    break
        time.sleep(0.1)
    assert proc.poll() is None, proc.communicate()
    time.sleep(0.3)  # the other worker is well into its two-minute run
    return proc, db


needs_proc = pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc")


def signal_state(pid: int) -> str:
    """What ``/proc`` says of a process that did not stop: its signal masks (SIGINT is bit 2) and where each
    of its threads waits in the kernel, so that a failure says whether Ctrl-C was ignored, blocked or pending."""
    lines = []
    with contextlib.suppress(OSError):
        status = Path(f"/proc/{pid}/status").read_text().splitlines()
        lines += [line for line in status if line.startswith(("SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt"))]
    with contextlib.suppress(OSError):
        for task in sorted(Path(f"/proc/{pid}/task").iterdir()):
            with contextlib.suppress(OSError):
                name = (task / "comm").read_text().strip()
                lines.append(f"thread {task.name} {name}: waits in {(task / 'wchan').read_text().strip() or '-'}")
    return "; ".join(lines)


def interrupt(proc: subprocess.Popen, send: Callable[[], None], what: str) -> tuple[str, float]:
    """Ctrl-C as ``send()`` sends it, then the process's stderr and the seconds it took to stop; fails naming
    ``what`` and the signal state when it has not stopped in 30 s. The process group is killed whatever happens."""
    try:
        sent = time.time()
        send()
        try:
            _, stderr = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            pytest.fail(f"not stopped 30 s after {what}: {signal_state(proc.pid)}")
        return stderr, time.time() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@needs_proc
def test_ctrl_c_stops_promptly_keeps_finished_runs_and_leaves_no_process(tmp_path):
    marker = f"HEATBENCH_FAULT_TEST={uuid.uuid4().hex}"
    proc, db = start_slow_study(tmp_path, marker)
    # what the terminal sends on Ctrl-C: the whole group
    stderr, stopped = interrupt(proc, lambda: os.killpg(proc.pid, signal.SIGINT), "Ctrl-C")
    assert proc.returncode == 130, stderr
    assert stopped < 10  # promptly: not after the queued runs
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0] and str(db) in lines[0], stderr
    with Store(db) as s:
        runs = s.runs()
    assert list(runs["resolution"]) == [11] and list(runs["status"]) == ["ok"]
    time.sleep(PARENT_POLL_S + 0.5)
    assert processes_with(marker) == []  # no worker, no resource tracker


def test_a_ctrl_c_while_a_worker_starts_is_not_lost():
    """While a worker starts, SIGINT is blocked in the starting thread, not ignored by the process (the worker
    inherits the mask and ignores SIGINT before unblocking it): a Ctrl-C in that window still raises in the
    parent, at once where another thread takes it, else once the worker has started (ignored, it was lost)."""
    from comparison.executors import _sigint_blocked

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with _sigint_blocked():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
            time.sleep(0.05)  # (not reached: raised by now)
    finally:
        signal.signal(signal.SIGINT, old)


def test_without_signal_masks_a_worker_starts_with_sigint_ignored(monkeypatch):
    """Where Python has no signal masks (Windows), the starting window ignores SIGINT in the main thread
    instead, and restores the handler after."""
    from comparison.executors import _sigint_blocked

    monkeypatch.delattr(signal, "pthread_sigmask")
    before = signal.getsignal(signal.SIGINT)
    with _sigint_blocked():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) is before


def _tgkill(pid: int, tid: int, sig: int) -> None:
    """Send ``sig`` to the thread ``tid`` of process ``pid`` (Linux's tgkill; Python has no call for another
    process's thread)."""
    import ctypes
    import platform

    number = {"x86_64": 234, "aarch64": 131}.get(platform.machine())
    if number is None:
        pytest.skip(f"tgkill's number on {platform.machine()} is not known here")
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(number, pid, tid, sig) != 0:
        raise OSError(ctypes.get_errno(), "tgkill")


def _blocks(pid: int, tid: int, sig: int) -> bool:
    """Whether thread ``tid`` of ``pid`` blocks ``sig`` (its SigBlk mask in /proc)."""
    for line in Path(f"/proc/{pid}/task/{tid}/status").read_text().splitlines():
        if line.startswith("SigBlk:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return False


@needs_proc
def test_ctrl_c_taken_by_another_thread_of_the_parent_still_stops_it_promptly(tmp_path):
    """The kernel may give a Ctrl-C to any thread of the parent that does not block it (numpy's BLAS starts
    one); the main thread, waiting on its workers, is then not interrupted by the signal itself, and must wake
    all the same (``signal.set_wakeup_fd``: the pool waits on that socket too). Without it: a wait until a
    worker finishes its two-minute run."""
    marker = f"HEATBENCH_FAULT_TEST={uuid.uuid4().hex}"
    # numpy's BLAS with a thread of its own in the parent (the tests' process may have set one thread)
    proc, db = start_slow_study(tmp_path, marker, OPENBLAS_NUM_THREADS="2")

    def to_another_thread() -> None:
        others = [int(t.name) for t in Path(f"/proc/{proc.pid}/task").iterdir()
                  if int(t.name) != proc.pid and not _blocks(proc.pid, int(t.name), signal.SIGINT)]
        if not others:
            pytest.skip("the parent has no other thread that takes SIGINT (one core?)")
        _tgkill(proc.pid, others[0], signal.SIGINT)

    stderr, stopped = interrupt(proc, to_another_thread, "a Ctrl-C to another thread")
    assert proc.returncode == 130, stderr
    assert stopped < 10  # promptly: not after the running runs
    time.sleep(PARENT_POLL_S + 0.5)
    assert processes_with(marker) == []  # no worker, no resource tracker


@needs_proc
def test_workers_die_with_a_killed_parent(tmp_path):
    marker = f"HEATBENCH_FAULT_TEST={uuid.uuid4().hex}"
    proc, db = start_slow_study(tmp_path, marker)
    assert len(processes_with(marker)) >= 3  # the parent, two workers (and the resource tracker)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    deadline = time.time() + 10 * PARENT_POLL_S
    while processes_with(marker) and time.time() < deadline:
        time.sleep(0.1)
    assert processes_with(marker) == []  # each worker saw its parent gone; the tracker followed
    with Store(db) as s:
        assert list(s.runs()["status"]) == ["ok"]  # the finished run is kept


# -- a solve() that returns something other than a Solution is an error row -------------------------
class ReturnsTuple(ToyFD):
    name = "returns-tuple"

    def solve(self):
        s = super().solve()
        return s.points, s.values


class ReturnsNone(ToyFD):
    name = "returns-none"

    def solve(self):
        return None


@pytest.mark.parametrize("executor", ["serial", "process"])
def test_a_solve_returning_no_solution_is_an_error_row(executor):
    study = run_study([toy_decay()], [ReturnsTuple, ToyFD, ReturnsNone], [11], executor=executor)
    rows = study.runs.set_index("solver")
    assert rows.loc["toy-fd", "status"] == "ok"
    assert rows.loc["returns-tuple", "status"] == "error"
    assert rows.loc["returns-tuple", "message"] == "returns-tuple: solve() returned a tuple, not a Solution"
    assert rows.loc["returns-none", "message"] == "returns-none: solve() returned None, not a Solution"


# -- a study whose runs all fail still writes its report, saying what failed --------------------------
ALL_FAIL_STUDY = """
title = "every run fails"
[[group]]
name = "too-short"
problem = "slab-1d"
solvers = ["fem-skfem"]
resolutions = [5, 7]
timeout = 0.001
[[group]]
name = "bad-parameter"
problem = "slab-1d"
solvers = ["fem-skfem"]
resolutions = [5]
params = { fem-skfem = { theta = 3 } }
[[group]]
name = "not-installed"
problem = "slab-1d"
solvers = ["no-such-solver"]
resolutions = [5]
"""


def test_a_study_whose_runs_all_fail_writes_its_report(tmp_path, capsys):
    from comparison.cli import main

    study = tmp_path / "fails.toml"
    study.write_text(ALL_FAIL_STUDY)
    out = tmp_path / "out"
    assert main(["run-all", "--study", str(study), "--out", str(out), "--no-progress"]) == 0
    assert "4 runs (2 timeout, 1 error, 1 unavailable)" in capsys.readouterr().out
    text = (out / "report.md").read_text()
    assert "4 runs: 1 unavailable, 1 error, 2 timeout." in text
    assert text.count("run exceeded its time limit of 0.001 s") == 2
    assert "theta=3.0 must lie in [0, 1]" in text and "unknown solver 'no-such-solver'" in text
    runs = pd.read_csv(out / "runs.csv")
    assert sorted(runs["status"]) == ["error", "timeout", "timeout", "unavailable"]
    assert pd.read_csv(out / "values.csv").empty
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0  # and `report` rewrites it from the store
    assert (out / "report.md").read_text() == text


# -- a corrupt store: one clear error naming it; a garbled row: only that run again -------------------
def _garbage(db: Path) -> None:
    db.write_bytes(os.urandom(8192))


def _truncated(db: Path) -> None:
    with db.open("r+b") as f:
        f.truncate(db.stat().st_size // 2)


@pytest.mark.parametrize("damage", [_garbage, _truncated])
def test_a_damaged_store_is_one_clear_error_naming_it(damage, tmp_path, capsys):
    from comparison.cli import main

    out = tmp_path / "out"
    args = ["run", "slab-1d", "-s", "fem-skfem", "-n", "5", "7", "9", "--times", "0.01", "--out", str(out),
            "--no-progress"]
    assert main(args) == 0
    capsys.readouterr()
    for f in out.glob("results.sqlite-*"):  # the WAL is checkpointed when the store closes
        f.unlink()
    db = out / "results.sqlite"
    damage(db)
    gc.collect()  # a connection the first command left open would now checkpoint its WAL over the damage
    for cmd in (args, ["report", str(out)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        assert f"the results store {str(db)!r} is damaged" in err and "delete it to start afresh" in err


def _garble(db: Path, table: str, key: str) -> None:
    import sqlite3

    with sqlite3.connect(db) as con:
        con.execute(f"UPDATE {table} SET {'row' if table == 'runs' else 'rows'} = '{{\"status\": \"ok\", ' "
                    "WHERE key = ?", (key,))


def test_a_garbled_row_is_computed_again_and_nothing_else(tmp_path, capsys, monkeypatch):
    db = tmp_path / "results.sqlite"
    first = run_study([toy_decay()], [ToyFD], [11, 21, 41], store=db)
    ids = dict(zip(first.runs["resolution"], first.runs["run_id"]))
    _garble(db, "runs", ids[21])
    _garble(db, "run_values", ids[41])
    with Store(db) as s:
        assert sorted(s.runs()["resolution"]) == [11, 41]  # the readable rows are still read
    solved = []
    orig = ToyFD.solve

    def counting(self):
        solved.append(self.x.size)
        return orig(self)

    monkeypatch.setattr(ToyFD, "solve", counting)
    again = run_study([toy_decay()], [ToyFD], [11, 21, 41], store=db)
    assert sorted(solved) == [21, 41]  # only the unreadable runs
    assert "2 stored run(s)" in capsys.readouterr().err
    a = first.values.sort_values(["run_id", "t", "kind", "probe", "s"], na_position="first")["value"].to_numpy()
    b = again.values.sort_values(["run_id", "t", "kind", "probe", "s"], na_position="first")["value"].to_numpy()
    np.testing.assert_array_equal(a, b)  # the same runs, the same numbers
    with Store(db) as s:
        assert sorted(s.runs()["resolution"]) == [11, 21, 41] and not s.unreadable  # repaired
    solved.clear()
    run_study([toy_decay()], [ToyFD], [11, 21, 41], store=db)
    assert solved == []


# -- a time limit holds even when the interrupted code turns the exception into another ---------------------
class Swallows(ToyFD):
    name = "swallows"

    def solve(self):
        try:
            time.sleep(30)
        except Exception as exc:  # as some libraries do around their own calls
            raise ValueError("Unable to calculate global DOF locations.") from exc


class SwallowsAll(ToyFD):
    name = "swallows-all"

    def solve(self):
        with contextlib.suppress(Exception):
            time.sleep(30)
        return super().solve()


def test_a_time_limit_turned_into_another_error_is_still_a_timeout():
    study = run_study([toy_decay()], [Swallows, SwallowsAll, ToyFD], [11], timeout=0.3)
    rows = study.runs.set_index("solver")
    assert list(rows["status"]) == ["timeout", "timeout", "ok"]
    assert set(rows["message"].iloc[:2]) == {"run exceeded its time limit of 0.3 s"}


# -- a run that cannot fit in memory is not started (unless forced), and not stored ---------------------------
def test_a_run_that_will_not_fit_in_memory_is_skipped_unless_forced(tmp_path, monkeypatch):
    from comparison import harness

    monkeypatch.setattr(harness, "available_memory", lambda: 16 * 2**30)  # whatever this machine has
    study = run_study(["plate"], ["fo-ssph"], [20000])  # 4e8 particles: more than 50 GiB at the least
    row = study.runs.iloc[0]
    assert row["status"] == "skipped"
    assert row["message"] == ("needs at least 52.2 GiB of memory, 16 GiB available: not started "
                              "(force=True, or --force, starts it anyway)")
    # eleven points need 836 bytes at the least; with less, the toy run is skipped and not stored
    monkeypatch.setattr(harness, "available_memory", lambda: 500)
    db = tmp_path / "results.sqlite"
    skipped = run_study([toy_decay()], [ToyFD], [11], store=db)
    assert skipped.runs["status"].tolist() == ["skipped"]
    with Store(db) as s:
        assert len(s) == 0  # it may fit another time
    forced = run_study([toy_decay()], [ToyFD], [11], store=db, force=True)
    assert forced.runs["status"].tolist() == ["ok"]
    assert harness.memory_floor(forced_job()) == 836


def forced_job():
    from comparison.jobs import make_jobs

    return make_jobs([toy_decay()], [ToyFD], [11])[0]


# -- out of memory in a memory-limited worker: an error row, the worker and the other runs go on ---------------
class Greedy(ToyFD):
    name = "greedy"

    def solve(self):
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, hard))  # this worker: 2 GiB of address space
        try:
            np.ones(2**31)  # 16 GiB
        finally:
            resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        return super().solve()


def test_running_out_of_memory_spoils_only_its_own_run():
    study = run_study([toy_decay()], [Greedy, ToyFD], [11, 21], executor="process", workers=1)
    rows = {(r.solver, r.resolution): r for r in study.runs.itertuples()}
    for n in (11, 21):
        assert rows[("greedy", n)].status == "error" and "MemoryError" in rows[("greedy", n)].message
        assert rows[("toy-fd", n)].status == "ok"  # in the same worker, after it


def test_ctrl_c_before_anything_runs_is_one_line_and_exit_130(monkeypatch, capsys):
    # a SIGINT in the first moments lands while the libraries load or the arguments are read
    import comparison.cli as cli

    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_parser", interrupted)
    assert cli.main(["list"]) == 130
    err = capsys.readouterr().err
    assert err == "heatbench: interrupted\n"  # one line, no traceback
