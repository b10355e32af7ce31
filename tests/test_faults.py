"""Faults that must not spread: a crashing worker, Ctrl-C, a solver returning nonsense, a study
whose runs all fail, a corrupt store. Each asserts what happens to the other runs and the store."""

from __future__ import annotations

import os
import resource
import signal

import numpy as np
import pytest
from heatbench_toyplugin import ToyFD, toy_decay

from comparison import run_study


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
