"""The install's warm-up (``python -m methods.particles.warm``): what it leaves in numba's cache is all that a
study's first particle runs compile, so no timed run pays for compiling."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parents[1]

#: a fresh process: the numba kernels compiled in it (not loaded from the cache) while it sets up and solves
#: particle runs beyond the warm-up's own (other resolutions; the step unset and given; a jittered set; the scipy
#: back end, whose stability estimate still takes the compiled start and update)
FIRST_RUNS = """
import json
from numba.core import event
compiled = []
class Count(event.Listener):
    def on_start(self, e):
        d = e.data or {}
        if "dispatcher" in d:
            compiled.append(d["dispatcher"].py_func.__qualname__)
    def on_end(self, e):
        pass
event.register("numba:compile", Count())
from comparison import get_problem, get_solver
for name, problem, n, params in [
        ("fo-ssph", "plate", 13, {}), ("fo-ssph", "plate", 13, {"dt": 1e-7}),
        ("msph", "plate", 13, {"distribution": "irregular", "gamma": 0.25}),
        ("sph-brookshaw", "slab-1d", 21, {"dt": 1e-7}), ("cspm", "cube-3d", 5, {}),
        ("fo-ssph", "plate", 13, {"backend": "scipy"})]:
    pr = get_problem(problem)
    pr = pr.with_(output_times=(1e-3 * float(pr.output_times[0]),))
    s = get_solver(name)()
    s.setup(pr, n, **{"backend": "numba", **params})
    s.solve()
print(json.dumps(sorted(set(compiled))))
"""


def test_a_studys_first_particle_runs_compile_nothing_after_the_warm_up() -> None:
    warm = subprocess.run([sys.executable, "-m", "methods.particles.warm"], cwd=ROOT, capture_output=True, text=True,
                          timeout=900)
    assert warm.returncode == 0, warm.stderr
    first = subprocess.run([sys.executable, "-c", FIRST_RUNS], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    compiled = json.loads(first.stdout.strip().splitlines()[-1])
    assert compiled == [], f"compiled in a study's first runs, not by the warm-up: {compiled}"


def test_the_warm_up_names_a_layout_it_does_not_know() -> None:
    from methods.particles.kernels_numba import warm_lanczos

    with pytest.raises(ValueError, match="'hex'"):
        warm_lanczos(("segments", "hex"))
