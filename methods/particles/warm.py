"""Compile the particle methods' numba kernels into numba's on-disk cache, once, at install.

``make`` runs ``python -m methods.particles.warm`` right after ``pip install``: every kernel a
particle run compiles on first use (the pair arrays, the CSR slots, the split Laplacian's
product, the explicit Euler kernels in both layouts (and their one-thread variants), the Gershgorin bound, the Lanczos update)
is compiled here by tiny runs of every particle solver through the public API, so that the
first study does not spend its first seconds compiling (about 8 s on a 2-core machine). The
cache lives beside the modules (``cache=True``); a later process loads it in milliseconds.
Without numba this does nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

#: (problem, resolution, parameters): 1D, 2D lattice (row-segment kernels), 2D jittered (CSR
#: kernels), 3D; each with the step given (the Gershgorin check) and unset (Lanczos)
CASES = (
    ("slab-1d", 5, {}),
    ("plate", 7, {}),
    ("plate", 7, {"distribution": "irregular", "gamma": 0.25, "allow_unstable": True}),
    ("cube-3d", 4, {}),
)


def compile_all() -> float:
    """Set up and solve every registered particle solver on :data:`CASES` with the numba back end
    (a short march); returns the seconds it took. A solver that refuses a case is passed over."""
    from comparison import get_problem, get_solver, list_solvers
    from methods.particles.integrators import numba_available
    from methods.particles.solvers import ParticleSolver

    if not numba_available():
        return 0.0
    import numba

    start = time.perf_counter()
    names = [name for name in list_solvers() if issubclass(get_solver(name), ParticleSolver)]
    for name in names:
        _runs(get_solver(name), get_problem)
    # the Euler kernels' one-thread variants (a pool's workers run on one thread each): one solver's
    # runs compile them for every layout, as the kernels are shared
    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        _runs(get_solver("fo-ssph" if "fo-ssph" in names else names[0]), get_problem)
    finally:
        numba.set_num_threads(previous)
    return time.perf_counter() - start


def _runs(cls: type, get_problem: Callable[[str], Any]) -> None:
    """Tiny runs of the solver class ``cls`` on :data:`CASES`, the step given and unset."""
    for problem, n, params in CASES:
        pr = get_problem(problem)
        pr = pr.with_(output_times=(1e-3 * float(pr.output_times[0]),))
        for dt in (None, 1e-9):
            extra = {} if dt is None else {"dt": dt}
            try:
                solver = cls()
                solver.setup(pr, n, backend="numba", **params, **extra)
                solver.solve()
            except Exception:  # noqa: BLE001 - a case this solver does not take: nothing to compile
                continue


def main() -> None:
    seconds = compile_all()
    print(f"numba kernels compiled or loaded from the cache in {seconds:.1f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
