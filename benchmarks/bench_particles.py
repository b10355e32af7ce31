"""Speed and memory of the particle methods (run by ``make bench``; prints, never asserts).

1. Assembly of the 2D FO-SSPH operator (particles, neighbours, corrected gradient, split
   Laplacian) for 1e5, 3.2e5 and 1e6 particles (``ASSEMBLY_SIZES``), each in a fresh process so
   that its peak memory (``ru_maxrss``) is its own; the ratios of successive times show the
   scaling (3.2 is linear in N), and the growth lines fit time and memory (target linear: cell
   lists and loops over the pairs, nothing sorted). The sizes start at 1e5 because there the
   pairs and the operator (about 50 MB) are beyond the 32 MiB L3, as at the larger sizes; at
   1e4 they fit in it and the gradient took 0.7 us a particle against 1.3-1.5 from 1e5 on,
   which bent the time's exponent over 1e4..1e6 to 1.16 (December 2026: 1.05 over 1e5..1e6,
   memory 1.00).
2. One explicit Euler step at 81 x 81, 448 x 448, 632 x 632 and 1001 x 1001, for both backends
   (``scipy``: the fused ``u <- (I + dt L) u + dt c``, one call per step; ``numba``: the
   compiled kernel of :mod:`methods.particles.kernels_numba`, all steps in one call) and the
   plain loop ``u + dt (L u + c)``, against the memory-traffic bound of its operator: the bytes
   a step with ``L`` as assembled moves (scipy CSR and four vectors) over the triad bandwidth
   (``y += a x`` compiled on numba's 2 threads, as STREAM's triad, 24 bytes per element, arrays far beyond the
   caches; not BLAS, whose threads spin after a call and slowed the kernel timed next) measured in
   this run, alternately with the kernel. Beside it, two stricter ratios: the same bytes over a
   triad at their own working set (cache-resident at 81 x 81), and the bytes each backend
   stores its operator in ("own") over a triad at theirs, which shows how close a kernel is to
   its own traffic: the numba kernel stores each run of equal lattice rows once, so at 1001 x
   1001 it moves 36 MB instead of 526 MB (and does 41 multiply-adds a row). The growth lines
   fit 448, 632 and 1001 (``STEP_GROWTH``): there L as CSR (104 to 526 MB) and scipy's DIA
   blocks (71 to 359 MB) are beyond the L3 at every size, so the scipy steps are memory bound
   throughout (target linear). 81 x 81 (3.2 MB, in the L3 and half in the L2s) is beside them,
   not in the fit: with it (81, 317, 1001; at 317 scipy's DIA blocks, 33 MB, are the L3's size)
   the plain and fused steps grew with exponents 1.18 and 1.195, from the caches to memory, not
   from the work; over 448..1001 (December 2026, with a second process running) plain 0.91-0.99
   and fused 0.87-0.88, 1.03 and 1.03 in a quieter run. The numba kernel's own bytes and
   vectors (14, 28 and 68 MB) cross the L3 between 632 and 1001, so its line over these sizes
   still mixes regimes (its memory-bound range starts near 1e6 rows: three sizes there would
   cost minutes), and it is the most disturbed by a second process on this 2-core machine (its
   thread count is chosen by timing): 0.71 and 1.23 in two runs, while the triads were BLAS's, whose
   spinning threads made its thread chooser take one thread (found 2026-12-22; the triads are compiled now).
   **2b** does the same in 3D:
   the sph and fo-ssph operators of ``cube-3d`` at 40^3 and 64^3 particles (issue 15: a 3D step
   within 1.5x the bound, as in 2D).
3. The plate, 81 x 81, h = 1.1 dx, dt = 1e-5, to t = 0.5 (50 000 steps): ``fo-ssph``'s
   solve with each backend against a plain scipy loop ``T = T + dt * (L @ T + c)`` on the
   same operator (``+ c``: the plate's Dirichlet values, so that the loop gives the same
   field), best of 2 alternating, with the paper's 3.8 s (Table 3, other hardware, end time
   unknown) beside it.

4. The choices inside the compiled Euler kernels (:mod:`methods.particles.kernels_numba`),
   each against the kernel recompiled without it, at 317 x 317 on one thread: fused multiply-adds
   (``fastmath={"contract"}``) in the CSR and the row-segment kernel, and unsigned column
   indices in the CSR kernel (numba then skips the negative-index wraparound test) against
   ``int32`` and ``int64`` ones.

``python benchmarks/bench_particles.py [1|2|3|4 ...]`` runs only the sections named. The
machine is shared: wall times vary from run to run (best of several is printed).
"""

from __future__ import annotations

import functools
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import history  # noqa: E402

FIGURES: dict[str, float] = {}

#: particles a side of section 1: 1e5, 3.2e5 and 1e6, all with pairs and operator beyond the L3 (32 MiB on the host
#: of then, 16 MiB on 2026-12-22's)
#: (at 1e4 they fit in it and the gradient took 0.7 us a particle against 1.5 from 1e5 on)
ASSEMBLY_SIZES = (317, 562, 1001)
#: section 2's sizes and steps per timed block; the growth lines use STEP_GROWTH (81: cache-resident, beside them)
STEP_SIZES = ((81, 200), (448, 10), (632, 5), (1001, 2))
STEP_GROWTH = (448, 632, 1001)
PAPER_TABLE3_81 = 3.812  # s, FO-SSPH, 81 x 81 (Table 3 of [J11])
TABLE2 = {0.05: 80.69, 0.1: 154.93, 0.5: 199.96}


def assemble(N: int) -> dict:
    """Build the 2D FO-SSPH operator on N x N particles; times per stage."""
    from comparison import Box
    from methods.particles import operators as ops
    from methods.particles.kernels import get_kernel
    from methods.particles.neighbours import find_pairs
    from methods.particles.particleset import particle_set

    out: dict = {"N": N}
    warm = particle_set(Box(), 5)  # the first calls (imports, the compiled kernels' cache) outside the measurement
    warm_kernel = get_kernel("cubic", 2)
    ops.split_laplacian(ops.corrected_gradient(find_pairs(warm.x, warm.spacing, 1.1, warm_kernel.support), warm_kernel,
                                               warm.volume)[0])
    history.reset_peak()
    base = history.rss_mib()
    t0, c0 = time.perf_counter(), time.process_time()
    ps = particle_set(Box(), N)
    kernel = get_kernel("cubic", 2)
    t1 = time.perf_counter()
    pairs = find_pairs(ps.x, ps.spacing, 1.1, kernel.support)
    t2 = time.perf_counter()
    G, _ = ops.corrected_gradient(pairs, kernel, ps.volume)
    t3 = time.perf_counter()
    L = ops.split_laplacian(G)
    t4 = time.perf_counter()
    out.update(
        n=ps.n, pairs=int(pairs.i.size), nnz=int(L.nnz),
        particles_s=t1 - t0, neighbours_s=t2 - t1, gradient_s=t3 - t2, laplacian_s=t4 - t3,
        total_s=t4 - t0, cpu_s=time.process_time() - c0,
        peak_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        peak_over_start_gib=(history.peak_rss_mib() - base) / 1024,
    )
    return out


@functools.lru_cache(maxsize=3)
def _triad_arrays(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The two arrays of a triad of ``n`` elements, made once per size (drawing 2 x 2^25 random
    numbers for every triad took more time than the triads: 14 of a 40 s ``step_cost``)."""
    return np.random.default_rng(0).random(n), np.random.default_rng(1).random(n)


@functools.cache
def _triad_kernel():  # type: ignore[no-untyped-def]
    """``y <- y + a x`` repeated ``repeats`` times on numba's threads (as STREAM's OpenMP triad; the same 45 GB/s
    as BLAS's ``daxpy`` at 2^25 elements here, where each thread's share as a loop of its own took 34), compiled
    once a process. Not BLAS: OpenBLAS's threads spin for a while after each call, and a 2-thread step timed
    right after one took 4 times as long (5.4 ms against 1.35 at 40^3 in 3D), so that the step's thread chooser
    took one thread for the rest of the section (2026-12-22, 448 x 448 in 2D: it had timed 0.81 ms a step on one
    thread and 1.37 on two, where two take 0.40 undisturbed)."""
    import numba
    from numba import prange

    @numba.njit(parallel=True, nogil=True)
    def triad(x, y, a, repeats):  # pragma: no cover - compiled
        for _ in range(repeats):
            for i in prange(x.size):
                y[i] += a * x[i]

    return triad


def triad_bandwidth(n: int, repeats: int = 7) -> float:
    """Bytes per second of ``y <- a x + y`` (read x, read y, write y) on all of numba's threads, the threads the
    kernels run on (:func:`_triad_kernel`)."""
    x, y = _triad_arrays(n)
    triad = _triad_kernel()
    inner = max(1, int(2e7 // n))
    triad(x[:8], y[:8], 1e-9, 1)  # (compiled before the clock)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        triad(x, y, 1e-9, inner)
        best = min(best, (time.perf_counter() - t) / inner)
    return 24.0 * n / best


def plate_operator(N: int):
    from comparison import get_problem, get_solver

    solver = get_solver("fo-ssph")()
    solver.setup(get_problem("plate"), N, h_factor=1.1)
    return solver




def csr_bytes(L) -> int:
    """Bytes one step ``u <- u + dt (L u + c)`` moves with ``L`` as assembled (scipy CSR: values,
    column indices, row pointers) and its four vectors (``u``, ``c``, the result and its
    write-allocate read): the memory-traffic bound's numerator."""
    A = L.tocsr()
    return int(A.data.nbytes + A.indices.nbytes + A.indptr.nbytes + 4 * 8 * A.shape[0])


def cube_operator(name: str, N: int):
    """``name`` (fo-ssph or sph) set up on ``cube-3d`` at ``N^3`` particles (the compiled back end)."""
    from comparison import get_problem, get_solver

    solver = get_solver(name)()
    solver.setup(get_problem("cube-3d"), N)
    return solver


def step_cost(N: int, steps: int, repeats: int = 5, make: Any = None) -> dict:
    """Seconds per explicit Euler step (best of ``repeats`` blocks of ``steps`` steps, a block
    about as long as a triad measurement) for both backends, the bytes of the operator as
    assembled and as each backend stores it, and triad bandwidths at both working sets,
    measured alternately with the kernels."""
    from methods.particles.integrators import compiled_euler
    from methods.particles.kernels_scipy import FusedStep

    solver = (make or plate_operator)(N)
    L, c = solver.system.L, solver.system.c(0.0)
    dt = 1e-7
    u0 = np.zeros(L.shape[0])
    # scipy: the fused u <- (I + dt L) u + dt c, one call per step
    F = FusedStep(L, dt)
    state = {"u": u0.copy(), "buf": np.empty_like(u0)}
    b = dt * c

    def scipy_steps() -> None:
        u, buf = state["u"], state["buf"]
        for _ in range(steps):
            F(u, b, buf)
            u, buf = buf, u
        state["u"], state["buf"] = u, buf

    # numba: all the steps in one call of the compiled kernel
    E = compiled_euler(solver.system)
    E.warm()
    stepper = E.stepper(u0)
    stepper.advance(c, dt, 4 * steps)  # let the thread chooser time both counts

    def numba_steps() -> None:
        stepper.advance(c, dt, steps)

    def plain_steps() -> None:
        u = u0
        for _ in range(max(1, steps // 2)):
            u = u + dt * (L @ u + c)

    scipy_steps()
    operator_bytes = csr_bytes(L)
    out = {"N": N, "n": L.shape[0], "nnz": int(L.nnz), "steps": steps, "csr_bytes": operator_bytes}
    bw_drams: list[float] = []
    for name, run, op in (("scipy", scipy_steps, F), ("numba", numba_steps, E)):
        best, bw_csr, bw_own, over = np.inf, 0.0, 0.0, []
        for _ in range(repeats):  # alternate kernel and triads so that all see the same load
            t = history.best_time(run, 3) / steps
            best = min(best, t)
            bw_csr = max(bw_csr, triad_bandwidth(max(1000, operator_bytes // 24), repeats=3))
            bw_own = max(bw_own, triad_bandwidth(max(1000, op.bytes_moved // 24), repeats=3))
            bw_drams.append(triad_bandwidth(1 << 25, repeats=3))
            over.append(t * bw_drams[-1] / operator_bytes)  # the round's step over the round's bound
        out[name] = {"format": op.format, "bytes": op.bytes_moved, "step_s": best,
                     "bw_csr_GBs": bw_csr / 1e9, "bound_csr_s": operator_bytes / bw_csr,
                     "bw_own_GBs": bw_own / 1e9, "bound_own_s": op.bytes_moved / bw_own,
                     "over_dram": float(np.median(over))}
    out["plain_step_s"] = history.best_time(plain_steps, repeats) / max(1, steps // 2)
    bw_dram = float(np.median(bw_drams))  # the bound printed: at the rounds' median bandwidth
    out["bw_dram_range_GBs"] = (min(bw_drams) / 1e9, max(bw_drams) / 1e9)
    out["bw_dram_GBs"] = bw_dram / 1e9
    out["bound_dram_s"] = operator_bytes / bw_dram
    out["threads"] = dict(E.threads.per_step)
    return out


def plate_run(repeats: int = 2) -> dict:
    """The solver's solve (both backends) and the plain loop, alternately ``repeats`` times
    (best of each)."""
    from comparison import get_problem, get_solver

    problem = get_problem("plate").with_(output_times=(0.05, 0.1, 0.5))
    dt = 1e-5
    times: dict[str, list[float]] = {"numba": [], "scipy": [], "plain": []}
    info: dict = {}
    for _ in range(repeats):
        for backend in ("numba", "scipy"):
            solver = get_solver("fo-ssph")()
            t0 = time.perf_counter()
            solver.setup(problem, 81, h_factor=1.1, dt=dt, backend=backend)
            t1 = time.perf_counter()
            sol = solver.solve()
            times[backend].append(time.perf_counter() - t1)
            info[backend] = {"setup_s": t1 - t0, "jit_s": solver.jit_seconds, "sol": sol,
                             "format": sol.counters.get("backend")}
        L, c = solver.system.L, solver.system.c(0.0)
        T = np.zeros(L.shape[0])
        t3 = time.perf_counter()
        for _ in range(50_000):
            T = T + dt * (L @ T + c)
        times["plain"].append(time.perf_counter() - t3)
    sol = info["numba"]["sol"]
    centre = {t: float(sol.evaluate(np.array([[0.5], [0.5]]), t)[0]) for t in problem.output_times}
    return {
        "solve_s": {k: min(v) for k, v in times.items()}, "all_s": times, "steps": sol.counters["steps"],
        "setup": {k: (v["setup_s"], v["jit_s"], v["format"]) for k, v in info.items()}, "centre": centre,
        "plain_vs_numba_max_diff": float(np.abs(T - sol.at(0.5)[solver.free]).max()),
        "numba_vs_scipy_max_diff": float(np.abs(sol.values - info["scipy"]["sol"].values).max()),
    }


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--assemble":
        print(json.dumps(assemble(int(sys.argv[2]))))
        return
    sections = set(sys.argv[1:]) or {"1", "2", "3", "4"}
    print(f"particle benchmarks on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    if "1" in sections:
        assembly()
    if "2" in sections:
        step_costs()
    if "3" in sections:
        plate()
    if "4" in sections:
        kernel_choices()
    history.keep("particles" + ("" if sections == {"1", "2", "3", "4"} else "-" + "".join(sorted(sections))), FIGURES)


def assembly() -> None:
    print("\n1. 2D FO-SSPH operator assembly (particles + neighbours + corrected gradient + L = sum G P G)")
    rows = []
    for N in ASSEMBLY_SIZES:
        res = subprocess.run([sys.executable, __file__, "--assemble", str(N)], capture_output=True, text=True, check=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    head = ("particles", "pairs", "nnz(L)", "neigh s", "grad s", "L s", "total s", "cpu s", "peak GiB", "ratio")
    print(" ".join(f"{h:>10}" if k < 3 else f"{h:>8}" for k, h in enumerate(head)))
    prev = None
    for r in rows:
        ratio = f"{r['total_s'] / prev:6.1f}" if prev else "     -"
        print(f"{r['n']:>10d} {r['pairs']:>10d} {r['nnz']:>10d} {r['neighbours_s']:8.2f} {r['gradient_s']:8.2f} "
              f"{r['laplacian_s']:8.2f} {r['total_s']:8.2f} {r['cpu_s']:8.2f} {r['peak_gib']:9.2f} {ratio}")
        prev = r["total_s"]
    print("   (ratio: time over the previous row's, for 3.2x the particles; 3.2 = linear. Target: 1e6 in <= 10 s, <= 4 GiB;"
          f" all sizes' pairs and operator beyond the {history.l3_mib() or history.L3_FALLBACK_MIB:.0f} MiB L3)")
    n = [r["n"] for r in rows]
    why = "linear: cell lists and pair loops, no sort"
    FIGURES["assembly2d_time_growth"] = history.growth_line("2D assembly time", n, [r["total_s"] for r in rows],
                                                            why=why)[0]
    FIGURES["assembly2d_memory_growth"] = history.growth_line("2D assembly peak memory over the start", n,
                                                              [r["peak_over_start_gib"] for r in rows], why=why)[0]
    FIGURES["assembly2d_1e6_s"] = rows[-1]["total_s"]
    FIGURES["assembly2d_1e6_peak_gib"] = rows[-1]["peak_gib"]


def step_costs() -> None:
    print("\n2. explicit Euler step vs the memory-traffic bound of its operator")
    print("   bound = bytes of L as assembled (scipy CSR: 12 bytes per non-zero + row pointers) and four vectors")
    print("   over the triad bandwidth (y += a x compiled, 2 threads, 24 bytes per element, arrays far beyond the caches);")
    print("   beside it the same bytes over a triad at their own working set (cache-resident at 81 x 81), and the")
    print("   bytes the backend stores its operator in ('own'; numba 'stencil': each run of equal lattice rows once)")
    print("   over a triad at theirs. Kernel and triads timed alternately, best of 15 (5 rounds of 3); step/bound is")
    print("   the median over the rounds of each round's step over the bound from that round's triad (the host's")
    print("   bandwidth drifts between rounds: 42-89 GB/s at 64^3 in one run)")
    sizes: list[int] = []
    per: dict[str, list[float]] = {"numba": [], "scipy": [], "plain": []}
    own: list[float] = []
    for N, steps in STEP_SIZES:
        wall = time.perf_counter()
        r = step_cost(N, steps)
        wall = time.perf_counter() - wall
        if N in STEP_GROWTH:
            sizes.append(r["n"])
            per["plain"].append(r["plain_step_s"])
            own.append(r["numba"]["bytes"])
        for name in ("numba", "scipy"):
            if N in STEP_GROWTH:
                per[name].append(r[name]["step_s"])
            FIGURES[f"step_s[{name},{N}]"] = r[name]["step_s"]
            FIGURES[f"step_over_bound[{name},{N}]"] = r[name]["over_dram"]
        FIGURES[f"step_s[plain,{N}]"] = r["plain_step_s"]
        print(f"   {N}x{N}: n={r['n']} nnz={r['nnz']}; L as CSR + vectors {r['csr_bytes'] / 1e6:.2f} MB; "
              f"triad {r['bw_dram_GBs']:.1f} GB/s ({r['bw_dram_range_GBs'][0]:.0f}-{r['bw_dram_range_GBs'][1]:.0f}): "
              f"bound {r['bound_dram_s'] * 1e3:.3f} ms; "
              f"plain scipy step {r['plain_step_s'] * 1e3:.3f} ms ({wall:.0f} s with the set-up)")
        for name in ("scipy", "numba"):
            q = r[name]
            print(f"      {name:5s} ({q['format']:11s}) step {q['step_s'] * 1e3:8.3f} ms, step/bound "
                  f"{q['over_dram']:5.2f} | working-set triad {q['bw_csr_GBs']:6.1f} GB/s: "
                  f"{q['step_s'] / q['bound_csr_s']:5.2f} | own {q['bytes'] / 1e6:7.2f} MB, triad {q['bw_own_GBs']:6.1f} GB/s: "
                  f"{q['step_s'] / q['bound_own_s']:5.2f}")
        th = ", ".join(f"{k} thread(s) {v * 1e3:.3f} ms" for k, v in sorted(r["threads"].items()))
        print(f"      (target: numba step/bound <= 1.5; its last step time per thread count: {th})")
    print(f"   growth over {' x '.join(str(N) for N in STEP_GROWTH)} squared only: L as CSR (scipy's DIA blocks about as "
          "large) beyond the L3 at each, so the scipy steps are memory bound at every size")
    why = {"plain": "linear: memory bound, CSR beyond L3", "scipy": "linear: memory bound, DIA beyond L3",
           "numba": f"its own {min(own) / 1e6:.0f}-{max(own) / 1e6:.0f} MB + four vectors cross the shared L3 over "
                    "these sizes, so its best swings with the host's other tenants (448: 0.30-0.61 ms, exponent 0.78-1.35 "
                    "in two runs); its growth is judged in bench_end_to_end.py section 3 (at most linear: a n + b sqrt(n))"}
    for name, values in per.items():
        FIGURES[f"step_growth[{name}]"] = history.growth_line(f"step time, {name}", sizes, values, why=why[name],
                                                              reference=name == "numba")[0]
    step_costs_3d()


def step_costs_3d() -> None:
    """The same ratio in 3D: fo-ssph's and sph's cube-3d operators at 40^3 and 64^3 particles (about
    130-150 non-zeros a row; the compiled kernel stores each run of equal lattice rows once)."""
    print("\n2b. explicit Euler step vs the memory-traffic bound in 3D (cube-3d; the same bound and timing as 2)")
    for name in ("sph", "fo-ssph"):
        for N, steps in ((40, 10), (64, 2)):
            r = step_cost(N, steps, repeats=5, make=functools.partial(cube_operator, name))
            q = r["numba"]
            ratio = q["over_dram"]
            FIGURES[f"step3d_over_bound[{name},{N}]"] = ratio
            FIGURES[f"step3d_s[{name},{N}]"] = q["step_s"]
            print(f"   {name:7s} {N}^3: n={r['n']} nnz={r['nnz']} ({r['nnz'] / r['n']:.0f} a row); L as CSR + vectors "
                  f"{r['csr_bytes'] / 1e6:.1f} MB; triad {r['bw_dram_GBs']:.1f} GB/s "
                  f"({r['bw_dram_range_GBs'][0]:.0f}-{r['bw_dram_range_GBs'][1]:.0f}): bound {r['bound_dram_s'] * 1e3:.2f} ms; "
                  f"numba ({q['format']}) {q['step_s'] * 1e3:.2f} ms -> step/bound {ratio:.2f} (target <= 1.5); "
                  f"scipy fused {r['scipy']['step_s'] * 1e3:.2f} ms")


def plate() -> None:
    print("\n3. plate 81x81, h = 1.1 dx, explicit Euler, dt = 1e-5, to t = 0.5")
    r = plate_run()
    plain = r["solve_s"]["plain"]
    for backend in ("numba", "scipy"):
        setup_s, jit_s, fmt = r["setup"][backend]
        print(f"   fo-ssph backend={backend:5s} ({fmt}): setup {setup_s:.3f} s (jit {jit_s:.3f} s), solve "
              f"{r['solve_s'][backend]:.2f} s, {r['steps']} steps -> solve/plain {r['solve_s'][backend] / plain:.3f}")
    print(f"   plain scipy loop T = T + dt*(L@T + c), same operator: {plain:.2f} s   (target: numba solve/plain <= 0.5)")
    FIGURES["plate81_solve_s[numba]"] = r["solve_s"]["numba"]
    FIGURES["plate81_solve_s[scipy]"] = r["solve_s"]["scipy"]
    FIGURES["plate81_solve_s[plain]"] = plain
    print("   best of 2, alternating; all times: "
          + "; ".join(f"{k} " + " ".join(f"{x:.2f}" for x in v) for k, v in r["all_s"].items()))
    print(f"   max difference plain vs numba {r['plain_vs_numba_max_diff']:.1e}, numba vs scipy "
          f"{r['numba_vs_scipy_max_diff']:.1e}")
    print(f"   paper (Table 3, other hardware, end time unknown): {PAPER_TABLE3_81} s")
    for t, v in r["centre"].items():
        print(f"   centre T({t:g}) = {v:.3f}   paper {TABLE2[t]:.2f}   diff {v - TABLE2[t]:+.3f}")


def kernel_variants(N: int, steps: int, repeats: int = 5) -> dict:
    """Seconds per explicit Euler step of the compiled kernels as shipped and recompiled without
    one of their choices (best of ``repeats`` alternating rounds of 3 calls of ``steps`` steps)."""
    import numba

    from methods.particles import kernels_numba as kn

    solver = plate_operator(N)
    L = solver.system.L
    c = solver.system.c(0.0)[None, :]  # the kernels take one row of c per step (one row: constant)
    dt = 1e-7
    csr = kn.CompiledEuler(L, dia_fill=0.0)  # every operator as CSR
    seg = kn.CompiledEuler(L)  # the lattice's row segments ("stencil")
    csr_plain = numba.njit(parallel=True, nogil=True)(kn.csr_euler.py_func)
    seg_plain = numba.njit(parallel=True, nogil=True, boundscheck=False)(kn.segment_euler.py_func)

    def csr_run(kernel, indices):
        u, buf = np.zeros(csr.n), np.empty(csr.n)
        return lambda: kernel(csr.indptr, indices, csr.data, u, c, dt, steps, buf)

    def seg_run(kernel):
        u, buf = seg._state(np.zeros(seg.n))
        return lambda: kernel(seg.seg, seg.groups, seg.offsets, seg.coef, u, buf, seg.pad, c, dt, steps,
                              seg.tile, seg.acc_size)

    runs = {
        "csr, FMA, uint32 indices (shipped)": csr_run(kn.csr_euler, csr.indices),
        "csr, no FMA": csr_run(csr_plain, csr.indices),
        "csr, int32 indices": csr_run(kn.csr_euler, csr.indices.astype(np.int32)),
        "csr, int64 indices": csr_run(kn.csr_euler, csr.indices.astype(np.int64)),
        f"{seg.format}, FMA (shipped)": seg_run(kn.segment_euler),
        f"{seg.format}, no FMA": seg_run(seg_plain),
    }
    previous = numba.get_num_threads()
    numba.set_num_threads(1)  # one thread: the flags change the work per row, not the parallel split
    try:
        for run in runs.values():  # compile every variant before timing
            run()
        best = dict.fromkeys(runs, np.inf)
        for _ in range(repeats):
            for name, run in runs.items():
                best[name] = min(best[name], history.best_time(run, 3) / steps)
    finally:
        numba.set_num_threads(previous)
    return {"N": N, "n": csr.n, "nnz": csr.nnz, "steps": steps, "step_s": best}


def kernel_choices() -> None:
    print("\n4. the compiled Euler kernels' choices, each against the kernel recompiled without it")
    r = kernel_variants(317, 50)
    print(f"   plate 317x317 (n={r['n']}, nnz={r['nnz']}), one thread, {r['steps']} steps per call, "
          "best of 15 (5 rounds of 3)")
    shipped = {"csr": r["step_s"]["csr, FMA, uint32 indices (shipped)"]}
    for name, s in r["step_s"].items():
        base = shipped.setdefault(name.split(",")[0], s)
        print(f"      {name:36s} step {s * 1e3:8.3f} ms   x{s / base:5.2f} of the shipped kernel")


if __name__ == "__main__":
    main()
