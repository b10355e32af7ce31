"""Compile the particle methods' numba kernels into numba's on-disk cache, once, at install.

``make`` runs ``python -m methods.particles.warm`` right after ``pip install``: every kernel a
particle run compiles on first use (the pair arrays, the CSR slots, the split Laplacian's
product, the explicit Euler kernels in both layouts (and their one-thread variants), the Gershgorin bound, the Lanczos
steps and, for the scipy back end, the compiled start and update)
is compiled here by tiny runs of every particle solver through the public API, so that the
first study does not spend its first seconds compiling: from an empty cache 71 s on 2 cores, the row-segment
layouts' Lanczos kernels compiling in a second process beside the rest (115-136 s in one). The
cache lives beside the modules (``cache=True``); a later process loads it in milliseconds.
Without numba this does nothing.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: (problem, resolution, parameters): 1D, 2D lattice (row-segment kernels), 2D jittered (CSR
#: kernels), 3D; each with the step given (the Gershgorin check) and unset (Lanczos), each with more than
#: 64 unknowns (below that the stability check takes dense eigenvalues and compiles neither)
CASES = (
    ("slab-1d", 67, {}),
    ("plate", 11, {}),
    ("plate", 11, {"distribution": "irregular", "gamma": 0.25, "allow_unstable": True}),
    ("cube-3d", 7, {}),
)


def compile_all() -> float:
    """Set up and solve every registered particle solver on :data:`CASES` with the numba back end
    (a short march), and one with the scipy back end; returns the seconds it took. A solver that refuses a
    case is passed over."""
    from comparison import get_problem, get_solver, list_solvers
    from comparison.executors import default_workers
    from methods.particles.integrators import numba_available
    from methods.particles.solvers import ParticleSolver

    if not numba_available():
        return 0.0
    import numba

    start = time.perf_counter()
    names = [name for name in list_solvers() if issubclass(get_solver(name), ParticleSolver)]
    # the Lanczos kernels of the row-segment layouts, about 40 % of the whole, compile in a process of their own
    # beside the rest where there is a second core; the runs that use them (the step unset) come after it ends
    child = _start_segment_lanczos() if default_workers() >= 2 else None
    if child is not None:
        from methods.particles.kernels_numba import warm_lanczos

        warm_lanczos(("csr",))
    for name in names:
        _runs(get_solver(name), get_problem, steps=(1e-9,))
    if child is not None and child.wait() != 0:  # its kernels then compile here, in the runs below
        print("the row-segment Lanczos kernels did not compile in a process of their own; compiling them here",
              file=sys.stderr)
    for name in names:
        _runs(get_solver(name), get_problem, steps=(None,))
    # the scipy back end's stability estimate (the step unset) takes the compiled start and Lanczos update
    _runs(get_solver("fo-ssph" if "fo-ssph" in names else names[0]), get_problem, steps=(None,), backend="scipy",
          cases=(("plate", 11, {}),))
    # the Euler kernels' one-thread variants (a pool's workers run on one thread each): one solver's
    # runs compile them for every layout, as the kernels are shared
    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        _runs(get_solver("fo-ssph" if "fo-ssph" in names else names[0]), get_problem)
    finally:
        numba.set_num_threads(previous)
    return time.perf_counter() - start


def _start_segment_lanczos() -> subprocess.Popen[bytes] | None:
    """A process compiling the row-segment layouts' Lanczos kernels into numba's cache, or None where it cannot
    start."""
    code = "from methods.particles.kernels_numba import warm_lanczos; warm_lanczos(('segments',))"
    try:
        return subprocess.Popen([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2])
    except OSError:
        return None


def _runs(cls: type, get_problem: Callable[[str], Any], steps: tuple[float | None, ...] = (None, 1e-9),
          backend: str = "numba", cases: tuple[tuple[str, int, dict[str, Any]], ...] = CASES) -> None:
    """Tiny runs of the solver class ``cls`` on ``cases`` (:data:`CASES`) with the ``backend``, with each step of
    ``steps`` (None: unset)."""
    for problem, n, params in cases:
        pr = get_problem(problem)
        pr = pr.with_(output_times=(1e-3 * float(pr.output_times[0]),))
        for dt in steps:
            extra = {} if dt is None else {"dt": dt}
            try:
                solver = cls()
                solver.setup(pr, n, backend=backend, **params, **extra)
                solver.solve()
            except Exception:  # noqa: BLE001 - a case this solver does not take: nothing to compile
                continue


def main() -> None:
    seconds = compile_all()
    print(f"numba kernels compiled or loaded from the cache in {seconds:.1f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
