"""Benchmark fem-dolfinx on the plate: per-step cost against the bare PETSc solve.

The plate (case c) at 81 x 81 nodes, P1 quadrilaterals, backward Euler with dt = 1e-4 to
t = 0.5 (5 000 steps). Prints

* the whole run after JIT (setup without compile time + solve), beside the paper's 999 s for
  FEM at 81 x 81 (Jiang et al. 2011, Table 3; its end time and machine are unknown, spec 4.3),
* the cost of one time step (solve time / steps),
* the cost of one step (``FemDolfinx.linear_step``, what ``solve`` does per step) against one
  bare ``KSP.solve`` of the same factorised system, measured in alternating chunks of the
  same process so that both see the same machine load, and their ratio (the issue asks for
  at most 2).

The whole-run timing is the best of ``--repeat`` runs (the machine is shared). Prints only.

Then the growth against the unknowns (issue 15), each size in a fresh process: the set-up time
(mesh, spaces, forms and matrices after the JIT; the LU factorisation is not in it but in the
first step), the peak memory of set-up and steps (the LU factors dominate it) and the step time
(one ``linear_step`` of the factorised system: a product, a lifting and the two triangular
solves), at 161, 241 and 321 nodes a side (2.6e4 to 1.0e5 unknowns; ``--growth``). Targets: set-up
linear; memory and step those of a 2D sparse LU with PETSc's nested-dissection ordering, fill
and solve O(n log n) (the exponent of n ln n over the sizes, 1.09). The sizes start at 161
because below it the set-up has a fixed part of about 1.6 ms (UFL forms, basix elements, the
function space: 1.8 ms at 11 x 11) that is a third of 41 x 41's 4.9 ms, and a step's factors
fit in the caches: over 41, 81, 161 set-up grew with exponent 0.86; over 161..321 (December
2026, two runs) set-up 1.03-1.06, memory 1.08-1.09, step 1.10-1.14. 321 x 321 stays below ``DIRECT_LIMIT`` (1e5 unknowns
per process is where ``linear_solver="auto"`` would switch to CG + AMG; the bench asks for LU).

    .venv/bin/python benchmarks/bench_fem_dolfinx.py [--resolution 81] [--dt 1e-4] [--t-end 0.5] [--growth 161,241,321]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import dolfinx_solver  # noqa: E402,F401
import history  # noqa: E402
from dolfinx.fem.petsc import create_vector  # noqa: E402

from comparison import get_problem  # noqa: E402
from methods.fem_dolfinx import FemDolfinx  # noqa: E402

PAPER_FEM_81 = 999.211  # s, Table 3 of the paper, FEM at 81 x 81


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=81)
    parser.add_argument("--dt", type=float, default=1e-4)
    parser.add_argument("--t-end", type=float, default=0.5)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--chunks", type=int, default=20)
    parser.add_argument("--lu-package", default="auto")
    parser.add_argument("--growth", default="161,241,321", help="resolutions of the growth section")
    parser.add_argument("--growth-point", type=int, default=None, help=argparse.SUPPRESS)  # one size, in a fresh process
    args = parser.parse_args()

    plate = get_problem("plate")
    problem = plate.with_(output_times=tuple(t for t in plate.output_times if t < args.t_end) + (args.t_end,))
    params = dict(dt=args.dt, theta=1.0, degree=1, cell="quadrilateral", lu_package=args.lu_package)
    if args.growth_point is not None:
        print(json.dumps(growth_point(problem, params, args.dt, args.growth_point)))
        return

    # JIT once (FFCx compiles the forms, cached on disk afterwards)
    warm = FemDolfinx()
    start = time.perf_counter()
    warm.setup(problem.with_(output_times=(args.dt,)), args.resolution, **params)
    warm.solve()
    print(f"first setup + one step: {time.perf_counter() - start:.2f} s, of which JIT {warm.jit_seconds:.2f} s")

    best_run = best_setup = best_solve = float("inf")
    for _ in range(args.repeat):
        solver = FemDolfinx()
        t0 = time.perf_counter()
        solver.setup(problem, args.resolution, **params)
        t1 = time.perf_counter()
        solution = solver.solve()
        t2 = time.perf_counter()
        setup_s = t1 - t0 - solver.jit_seconds
        best_setup, best_solve = min(best_setup, setup_s), min(best_solve, t2 - t1)
        best_run = min(best_run, setup_s + (t2 - t1))
    steps = solution.counters["steps"]

    # per step against the bare solve, alternating in chunks so that both see the same load
    system = solver.system(args.dt, 1.0)
    rhs, x = solver.u.x.petsc_vec.copy(), solver.u.x.petsc_vec.copy()
    system.B.mult(solver.u.x.petsc_vec, rhs)
    work = create_vector(solver.V)
    chunk, step_t, bare_t, mult_t = 250, [], [], []
    t = args.t_end
    for _ in range(args.chunks):
        t0 = time.perf_counter()
        for _ in range(chunk):
            t += args.dt
            solver.linear_step(args.dt, 1.0, t, work)  # exactly what solve() does per step
        t1 = time.perf_counter()
        for _ in range(chunk):
            system.ksp.solve(rhs, x)
        t2 = time.perf_counter()
        for _ in range(chunk):
            system.B.mult(x, rhs)
        t3 = time.perf_counter()
        step_t.append((t1 - t0) / chunk)
        bare_t.append((t2 - t1) / chunk)
        mult_t.append((t3 - t2) / chunk)
    ratios = np.array(step_t) / np.array(bare_t)

    centre = solution.evaluate([[0.5], [0.5]], args.t_end)[0]
    exact = problem.exact([[0.5], [0.5]], args.t_end)[0]
    print(f"plate {args.resolution}x{args.resolution} P1 quadrilaterals, backward Euler, dt={args.dt:g}, "
          f"t_end={args.t_end:g}: {steps} steps, {solution.counters['dofs']} DOFs, "
          f"LU by {solver.lu_package}, nnz {solution.counters['nnz']}")
    print(f"  centre T({args.t_end:g}) = {centre:.5f} (exact {exact:.5f}, error {centre - exact:+.2e})")
    print(f"  whole run after JIT: {best_run:.2f} s (setup {best_setup:.3f} s + solve {best_solve:.2f} s, "
          f"{best_solve / steps * 1e3:.3f} ms per step); paper's FEM at 81x81: {PAPER_FEM_81:.0f} s "
          "(Table 3; its end time and machine unknown)")
    print(f"  {args.chunks} alternating chunks of {chunk}: per step {np.median(step_t) * 1e3:.3f} ms, bare KSP.solve "
          f"{np.median(bare_t) * 1e3:.3f} ms, B mat-vec {np.median(mult_t) * 1e3:.3f} ms (medians)")
    print(f"  ratio step / bare solve: median {np.median(ratios):.2f}, range {ratios.min():.2f}-{ratios.max():.2f} "
          "(target <= 2)")
    figures = {f"plate{args.resolution}_run_s": best_run, f"plate{args.resolution}_step_ms": best_solve / steps * 1e3,
               "step_over_bare_solve": float(np.median(ratios))}
    figures.update(growth(args, tuple(int(r) for r in args.growth.split(","))))
    history.keep("fem_dolfinx", figures)


def growth_point(problem, params: dict, dt: float, N: int, steps: int = 40) -> dict[str, float]:
    """One size of :func:`growth`, in this (fresh) process: set-up after the imports and the forms'
    JIT (a 5 x 5 run first), the peak resident memory of set-up and steps over the memory before,
    and the per-step time (``linear_step``, best of 3 chunks of ``steps``)."""
    warm = FemDolfinx()
    warm.setup(problem, 5, **params)
    warm.linear_step(dt, 1.0, dt, create_vector(warm.V))
    del warm
    solver = FemDolfinx()
    history.reset_peak()
    rss0 = history.rss_mib()
    t0 = time.perf_counter()
    solver.setup(problem, N, **params)
    setup = time.perf_counter() - t0 - solver.jit_seconds
    work = create_vector(solver.V)
    t, best = 0.0, float("inf")
    for _ in range(3):
        t1 = time.perf_counter()
        for _ in range(steps):
            t += dt
            solver.linear_step(dt, 1.0, t, work)
        best = min(best, (time.perf_counter() - t1) / steps)
    return {"N": N, "dofs": int(solver.V.dofmap.index_map.size_global), "setup_s": setup,
            "peak_mib": max(history.peak_rss_mib() - rss0, 1e-3), "step_s": best}


def growth(args: argparse.Namespace, resolutions: tuple[int, ...]) -> dict[str, float]:
    """Set-up, peak memory and step time against the degrees of freedom, each size in a fresh
    process (:func:`growth_point`: a size's peak memory is its own, not the heap a smaller one left)."""
    print(f"\ngrowth against the unknowns (plate, P1 quadrilaterals, backward Euler, LU by {args.lu_package}; "
          "each size in a fresh process)")
    rows = [history.isolated(__file__, "--growth-point", str(N), "--dt", str(args.dt), "--t-end", str(args.t_end),
                             "--lu-package", args.lu_package) for N in resolutions]
    for r in rows:
        print(f"  {r['N']:4d}x{r['N']:<4d} dofs {r['dofs']:7d}: set-up {r['setup_s']:.3f} s, peak memory "
              f"+{r['peak_mib']:.1f} MiB, step {r['step_s'] * 1e3:.3f} ms")
    dofs = [r["dofs"] for r in rows]
    nlogn = round(history.n_log_n_exponent(dofs), 2)
    return {
        "setup_growth": history.growth_line("fem-dolfinx set-up time", dofs, [r["setup_s"] for r in rows],
                                            why="linear: assembly, no factorisation")[0],
        "setup_memory_growth": history.growth_line("fem-dolfinx set-up + steps peak memory", dofs,
                                                   [r["peak_mib"] for r in rows], target=nlogn,
                                                   why="n log n: the LU factors, nested dissection in 2D")[0],
        "step_growth": history.growth_line("fem-dolfinx step time", dofs, [r["step_s"] for r in rows], target=nlogn,
                                           why="n log n: 2D LU solve, nested dissection")[0],
    }


if __name__ == "__main__":
    main()
