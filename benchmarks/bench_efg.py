"""Benchmark of the element-free Galerkin solver ``efg`` (issue 5). Prints; asserts no times.

1. The ``plate`` on 81 x 81 nodes to t = 0.5 s, backward Euler, dt = 1e-4, set-up
   included: wall times of ``setup`` and ``solve``, the centre temperature against the exact
   one, and the paper's EFG time (Table 3: 1223.322 s for 81 x 81, end time and machine
   not readable) for context; then ``fem-dolfinx`` P1 on the same nodes and dt in the same
   run (after its JIT), and the ratio EFG / FEM (issue 5: at most 10).
2. Set-up time (neighbours, MLS shape functions, VCI, sparse assembly, constraints) from
   21 x 21 to 321 x 321 nodes, with the ratios between successive sizes: linear in the
   number of nodes means a time ratio close to the node ratio (about 4).
3. The SuperLU orderings of the plate's backward-Euler saddle-point system (MLS, about 47 non-
   zeros per row with the boundary multipliers) at 101, 141 and 201 nodes a side (1.1e4 to
   4.1e4 rows), each factorised as ``efg`` does with its ``ordering`` parameter
   (:func:`methods.efg.ordering.factorize`): ``ND``, its default, a geometric nested dissection
   of the nodes with the multipliers after all nodes (the matrix permuted symmetrically,
   SuperLU's NATURAL column order with SymmetricMode); ``MMD_ATA``, its default until December
   2026; and ``COLAMD``, SuperLU's default, at 101 only: factorisation and solve (= one step) times, the fill and the residual.
   The growth lines of ND are the step's time and memory: their targets are a 2D sparse LU's,
   fill and solve O(n log n) (exponent 1.10 over these sizes) and factorisation at most O(n^1.5),
   which nested dissection guarantees (George 1973) and minimum degree does not (MMD_ATA's lines
   are printed beside them, without a verdict). Timings are bests (factorisation of 3, solve of
   20): the host's memory bandwidth drifts by up to 2x between moments (42-89 GB/s). The
   sizes start at 101 because from there the factors (49 MiB and more) are all beyond the 32
   MiB L3: at 41 and 81 they fit in it or nearly (5 and 36 MiB) and the solve takes 0.8 ns an
   entry against 1.2-1.4 from 101 on, which bent the solve's exponent over 41..161 to 1.54.
   Measured (December 2026, this 2-core machine): ND fill 1.20, factorisation 1.28-1.49, solve
   0.97-1.23 (meet); MMD_ATA fill 1.31 (misses n log n: over 41..161 it was 1.38), factorisation 1.53,
   solve 1.22; at 201 x 201 ND fills 30 % less (249 against 354 MiB), factorises 2.1 times and
   solves 1.5 times faster. ND's 1.20 is the exponent of ``n log(n / n0)`` with n0 of about 140
   (the MLS stencil's separators are several node rows wide): fill per row 253, 364, 401, 462,
   527 at 41, 81, 101, 141, 201 nodes a side. Ordering the multipliers among the nodes instead
   is unstable with diagonal pivoting (residuals of 1e1 to 1e17) and with threshold pivoting
   fills nearly as much as MMD_ATA.

Section 2 runs only with ``--full`` or ``--sizes`` (``make bench`` has the set-up growth in
fresh processes from ``bench_end_to_end.py``, section 5).

Usage: ``python benchmarks/bench_efg.py [--quick] [--full | --sizes 21,41,81,161,321]``.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import history  # noqa: E402

from comparison import get_problem  # noqa: E402
from methods.efg import EFGSolver  # noqa: E402
from methods.efg.ordering import PermutedLU, factorize, system_order  # noqa: E402

FIGURES: dict[str, float] = {}

PAPER_EFG_81_SECONDS = 1223.322  # [J11] Table 3, EFG, N = 81 x 81
CENTRE = np.array([[0.5], [0.5]])


def plate_run(resolution: int = 81, dt: float = 1e-4, t_end: float = 0.5) -> float:
    problem = get_problem("plate")
    times = tuple(t for t in problem.output_times if t <= t_end)
    problem = problem.with_(output_times=times)
    solver = EFGSolver()
    t0 = time.perf_counter()
    solver.setup(problem, resolution, dt=dt, theta=1.0)
    t1 = time.perf_counter()
    solution = solver.solve()
    t2 = time.perf_counter()
    print(f"plate {resolution}x{resolution}, backward Euler, dt = {dt:g}, to t = {t_end:g} s")
    print(f"  {'t':>6} {'centre':>11} {'exact':>11} {'error':>9}")
    for t in times:
        value = solution.evaluate(CENTRE, t)[0]
        exact = problem.exact(CENTRE, t)[0]
        print(f"  {t:6g} {value:11.5f} {exact:11.5f} {value - exact:+9.5f}")
    c = solution.counters
    print(f"  set-up {t1 - t0:.2f} s, solve {t2 - t1:.2f} s, total {t2 - t0:.2f} s "
          f"({c['steps']} steps, {c['dofs']} nodes, {c['multipliers']} multipliers, nnz(M) {c['nnz']}, "
          f"{c['factorizations']} factorisation(s))")
    print(f"  paper (Table 3, EFG, 81 x 81, end time not readable, dense solves): {PAPER_EFG_81_SECONDS:.1f} s")
    return t2 - t0


def fem_run(resolution: int, dt: float, t_end: float) -> float:
    """fem-dolfinx P1 quadrilaterals on the same nodes and dt, set-up included, JIT excluded."""
    from methods.fem_dolfinx import FemDolfinx

    problem = get_problem("plate")
    problem = problem.with_(output_times=tuple(t for t in problem.output_times if t <= t_end))
    warm = FemDolfinx()
    warm.setup(problem.with_(output_times=(dt,)), resolution, dt=dt)  # compiles the forms once
    solver = FemDolfinx()
    t0 = time.perf_counter()
    solver.setup(problem, resolution, dt=dt, theta=1.0, degree=1)
    solver.solve()
    seconds = time.perf_counter() - t0 - solver.jit_seconds
    print(f"  fem-dolfinx P1, same nodes and dt, set-up included (JIT excluded): {seconds:.2f} s")
    return seconds


def setup_scaling(resolutions: tuple[int, ...]) -> None:
    problem = get_problem("plate").with_(output_times=(0.5,))
    print("set-up time against the number of nodes (plate, default parameters; best of 3 up to 81 x 81)")
    print(f"  {'N':>5} {'nodes':>8} {'setup s':>9} {'us/node':>8} {'node ratio':>10} {'time ratio':>10} {'maxrss MB':>9}")
    previous = None
    grow: tuple[list[int], list[float]] = ([], [])
    for N in resolutions:
        seconds = np.inf
        for _ in range(3 if N <= 81 else 1):  # best of 3 where it is cheap: the machine is shared
            solver = EFGSolver()
            t0 = time.perf_counter()
            solver.setup(problem, N)
            seconds = min(seconds, time.perf_counter() - t0)
        nodes = solver.n
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        ratios = ("", "") if previous is None else (f"{nodes / previous[0]:.2f}", f"{seconds / previous[1]:.2f}")
        print(f"  {N:5d} {nodes:8d} {seconds:9.3f} {1e6 * seconds / nodes:8.1f} {ratios[0]:>10} {ratios[1]:>10} {rss:9.0f}")
        previous = (nodes, seconds)
        grow[0].append(nodes)
        grow[1].append(seconds)
        del solver
    FIGURES["setup_time_growth"] = history.growth_line("EFG set-up time", *grow)[0]
    print("   (memory growth in fresh processes: benchmarks/bench_end_to_end.py section 5)")


#: the orderings of :func:`lu_orderings`, by their names in the table, as ``efg``'s ``ordering`` parameter
#: (:func:`methods.efg.ordering.factorize`: ND permutes the system by :func:`~methods.efg.ordering.system_order`,
#: computed once as efg does, and keeps that order in SuperLU).
ORDERINGS = {"ND": "nested-dissection", "MMD_ATA": "mmd_ata", "COLAMD": "colamd"}


def lu_orderings(resolutions: tuple[int, ...], dt: float = 1e-4, solves: int = 20, colamd_max: int = 101) -> None:
    """Factorise the plate's backward-Euler saddle-point system with each ordering (COLAMD up to
    ``colamd_max``); the growth of fill, factorisation and solve for ND (efg's default) and MMD_ATA."""
    problem = get_problem("plate").with_(output_times=(dt,))
    print(f"SuperLU orderings of the backward-Euler system (plate, dt = {dt:g}; factorisation best of 3, "
          f"solve best of {solves}: the host's memory bandwidth drifts, a best is the machine's figure)")
    print(f"  {'N':>5} {'ordering':>8} {'rows':>8} {'factorise s':>11} {'solve ms':>9} {'nnz(L+U)':>10} "
          f"{'MiB':>6} {'residual':>9}")
    grow: dict[str, dict[str, list[float]]] = {k: {"factorise": [], "solve": [], "fill": []} for k in ("ND", "MMD_ATA")}
    rows = []
    for N in resolutions:
        solver = EFGSolver()
        solver.setup(problem, N, dt=dt, theta=1.0)
        S, _ = solver._system(solver.M / dt + solver.K)  # what efg factorises once per step size
        rows.append(S.shape[0])
        b = np.random.default_rng(0).random(S.shape[0])
        order = system_order(S, solver.nodes)
        for ordering, name in ORDERINGS.items():
            if ordering == "COLAMD" and N > colamd_max:
                continue
            factorise = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                lu = factorize(S, name, order)  # what efg factorises, permutation included
                factorise = min(factorise, time.perf_counter() - t0)
            times = []
            for _ in range(solves):
                t0 = time.perf_counter()
                x = lu.solve(b)
                times.append(time.perf_counter() - t0)
            fill = lu.nnz if isinstance(lu, PermutedLU) else lu.L.nnz + lu.U.nnz
            residual = float(np.abs(S @ x - b).max() / np.abs(b).max())
            print(f"  {N:5d} {ordering:>8} {S.shape[0]:8d} {factorise:11.3f} {1e3 * min(times):9.2f} "
                  f"{fill:10d} {12 * fill / 2**20:6.0f} {residual:9.1e}")
            if ordering in grow:
                grow[ordering]["factorise"].append(factorise)
                grow[ordering]["solve"].append(min(times))
                grow[ordering]["fill"].append(fill)
                FIGURES[f"lu_solve_ms[{ordering},{N}]"] = 1e3 * min(times)
                FIGURES[f"lu_fill[{ordering},{N}]"] = fill
        del solver, S
    if len(rows) < 2:
        return
    nlogn = history.n_log_n_exponent(rows)
    smallest = 12 * min(min(g["fill"]) for g in grow.values()) / 2**20
    l3 = history.l3_mib() or history.L3_FALLBACK_MIB
    regime = "all beyond it: the solves stream from memory at every size" if smallest > l3 else \
        "not all beyond it: the smaller solves run (partly) in cache and the exponents are bent up"
    print(f"  (factors 12 bytes an entry, the smallest {smallest:.0f} MiB against the {l3:.0f} MiB L3, {regime}; "
          f"n log n grows with exponent {nlogn:.2f} over these rows)")
    for ordering, key, why in (
            ("ND", "nd_lu", "2D nested dissection (George 1973), efg's default"),
            ("MMD_ATA", "lu", "minimum degree of A^T A, ordering=mmd_ata: no such bound, beside ND's")):
        g, reference = grow[ordering], ordering != "ND"
        FIGURES[f"{key}_fill_growth"] = history.growth_line(f"LU fill = step memory ({ordering})", rows, g["fill"],
                                                            target=round(nlogn, 2), why=f"n log n, {why}",
                                                            reference=reference)[0]
        FIGURES[f"{key}_factorise_growth"] = history.growth_line(
            f"LU factorisation time ({ordering})", rows, g["factorise"], at_most=1.5 + history.EXPONENT_TOLERANCE,
            why=f"n^1.5 at most, {why}", reference=reference)[0]
        FIGURES[f"{key}_solve_growth"] = history.growth_line(f"LU solve time = step ({ordering})", rows, g["solve"],
                                                             target=round(nlogn, 2), reference=reference,
                                                             why="~ the fill, n log n, from memory")[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="41 x 41 plate to t = 0.1; sizes up to 161")
    parser.add_argument("--full", action="store_true", help="set-up scaling 21 to 321 in this process")
    parser.add_argument("--sizes", default=None, help="comma-separated resolutions for the set-up scaling")
    args = parser.parse_args()
    n, t_end = (41, 0.1) if args.quick else (81, 0.5)
    efg = plate_run(n, 1e-4, t_end)
    fem = fem_run(n, 1e-4, t_end)
    print(f"  ratio efg / fem-dolfinx: {efg / fem:.2f} (issue 5: at most 10)")
    FIGURES.update({f"plate{n}_efg_s": efg, f"plate{n}_fem_s": fem, "efg_over_fem": efg / fem})
    if args.sizes or args.full:  # by default the set-up growth is bench_end_to_end.py's section 5 (fresh processes)
        sizes = tuple(int(s) for s in args.sizes.split(",")) if args.sizes else (21, 41, 81, 161, 321)
        setup_scaling(sizes)
    else:
        print("set-up growth (time and memory, fresh processes, to 1e5 nodes): benchmarks/bench_end_to_end.py section 5")
    lu_orderings((41, 61, 81) if args.quick else (101, 141, 201))
    history.keep("efg" + ("-quick" if args.quick else ""), FIGURES)


if __name__ == "__main__":
    main()
