"""Speed and memory of the particle methods (run by ``make bench``; prints, never asserts).

1. Assembly of the 2D FO-SSPH operator (particles, neighbours, corrected gradient, split
   Laplacian) for 1e4, 1e5 and 1e6 particles, each in a fresh process so that its peak
   memory (``ru_maxrss``) is its own; the ratios of successive times show the scaling
   (10 is linear in N).
2. One explicit Euler step (the fused ``u <- (I + dt L) u + dt c``) at 81 x 81 and
   1001 x 1001 against the memory-traffic bound: the bytes the step must move (matrix and
   vectors) over a triad bandwidth (BLAS ``daxpy``, 24 bytes per element) measured in this
   run, for a working set of the step's own size (cache-resident at 81 x 81) and for one
   far beyond the caches (DRAM).
3. The plate, 81 x 81, h = 1.1 dx, dt = 1e-5, to t = 0.5 (50 000 steps): ``fo-ssph``'s
   solve against a plain scipy loop ``T = T + dt * (L @ T + c)`` on the same operator, with
   the paper's 3.8 s (Table 3, other hardware, end time unknown) beside it.

The machine is shared: wall times vary from run to run; CPU times are printed beside them.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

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
    )
    return out


def triad_bandwidth(n: int, repeats: int = 7) -> float:
    """Bytes per second of ``y <- a x + y`` (BLAS daxpy: read x, read y, write y)."""
    from scipy.linalg.blas import daxpy

    x = np.random.default_rng(0).random(n)
    y = np.random.default_rng(1).random(n)
    inner = max(1, int(2e7 // n))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            daxpy(x, y, a=1e-9)
        best = min(best, (time.perf_counter() - t) / inner)
    return 24.0 * n / best


def plate_operator(N: int):
    from comparison import get_problem, get_solver

    solver = get_solver("fo-ssph")()
    solver.setup(get_problem("plate"), N, h_factor=1.1)
    return solver


def step_cost(N: int, steps: int) -> dict:
    from methods.particles.integrators import FusedStep

    solver = plate_operator(N)
    L, c = solver.system.L, solver.system.c(0.0)
    dt = 1e-7
    F = FusedStep(L, dt)
    u = np.zeros(L.shape[0])
    b = dt * c
    buf = np.empty_like(u)
    F(u, b, buf)  # warm
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(steps):
            F(u, b, buf)
            u, buf = buf, u
        best = min(best, (time.perf_counter() - t) / steps)
    t = time.perf_counter()
    for _ in range(max(1, steps // 2)):
        u = u + dt * (L @ u + c)
    plain = (time.perf_counter() - t) / max(1, steps // 2)
    working_set = F.bytes_moved
    bw_cache = triad_bandwidth(max(1000, working_set // 24))
    bw_dram = triad_bandwidth(1 << 25)
    return {
        "N": N, "n": L.shape[0], "nnz": int(L.nnz), "format": F.format, "bytes": working_set,
        "step_s": best, "plain_step_s": plain,
        "bound_cache_s": working_set / bw_cache, "bound_dram_s": working_set / bw_dram,
        "bw_cache_GBs": bw_cache / 1e9, "bw_dram_GBs": bw_dram / 1e9,
    }


def plate_run(repeats: int = 2) -> dict:
    """The solver's solve and the plain loop, alternately ``repeats`` times (best of each)."""
    from comparison import get_problem, get_solver

    problem = get_problem("plate").with_(output_times=(0.05, 0.1, 0.5))
    dt = 1e-5
    solve_s, plain_s = [], []
    for _ in range(repeats):
        solver = get_solver("fo-ssph")()
        t0 = time.perf_counter()
        solver.setup(problem, 81, h_factor=1.1, dt=dt)
        t1 = time.perf_counter()
        sol = solver.solve()
        solve_s.append(time.perf_counter() - t1)
        L, c = solver.system.L, solver.system.c(0.0)
        T = np.zeros(L.shape[0])
        t3 = time.perf_counter()
        for _ in range(50_000):
            T = T + dt * (L @ T + c)
        plain_s.append(time.perf_counter() - t3)
    centre = {t: float(sol.evaluate(np.array([[0.5], [0.5]]), t)[0]) for t in problem.output_times}
    return {"setup_s": t1 - t0, "solve_s": min(solve_s), "plain_s": min(plain_s), "steps": sol.counters["steps"],
            "centre": centre, "plain_vs_solver_max_diff": float(np.abs(T - sol.at(0.5)[solver.free]).max())}


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--assemble":
        print(json.dumps(assemble(int(sys.argv[2]))))
        return
    print(f"particle benchmarks on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    print("\n1. 2D FO-SSPH operator assembly (particles + neighbours + corrected gradient + L = sum G P G)")
    rows = []
    for N in (101, 317, 1001):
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
    print("   (ratio: time over the previous row's, for 10x the particles; 10 = linear. Target: 1e6 in <= 10 s, <= 4 GiB)")

    print("\n2. explicit Euler step vs the memory-traffic bound (bytes moved / triad bandwidth)")
    for N, steps in ((81, 2000), (1001, 10)):
        r = step_cost(N, steps)
        print(f"   {N}x{N}: n={r['n']} nnz={r['nnz']} format={r['format']} bytes/step={r['bytes'] / 1e6:.2f} MB")
        print(f"      step {r['step_s'] * 1e3:.3f} ms; plain scipy step {r['plain_step_s'] * 1e3:.3f} ms "
              f"(ratio fused/plain {r['step_s'] / r['plain_step_s']:.2f})")
        print(f"      bound at the step's working set ({r['bw_cache_GBs']:.1f} GB/s): {r['bound_cache_s'] * 1e3:.3f} ms"
              f" -> step/bound {r['step_s'] / r['bound_cache_s']:.2f}")
        print(f"      bound at DRAM bandwidth ({r['bw_dram_GBs']:.1f} GB/s): {r['bound_dram_s'] * 1e3:.3f} ms"
              f" -> step/bound {r['step_s'] / r['bound_dram_s']:.2f}   (target <= 1.5)")

    print("\n3. plate 81x81, h = 1.1 dx, explicit Euler, dt = 1e-5, to t = 0.5")
    r = plate_run()
    print(f"   fo-ssph: setup {r['setup_s']:.3f} s, solve {r['solve_s']:.2f} s, {r['steps']} steps (best of 2, alternating)")
    print(f"   plain scipy loop T = T + dt*(L@T + c), same operator: {r['plain_s']:.2f} s "
          f"(solver/plain {r['solve_s'] / r['plain_s']:.2f}; target <= 0.5; max difference {r['plain_vs_solver_max_diff']:.1e})")
    print(f"   paper (Table 3, other hardware, end time unknown): {PAPER_TABLE3_81} s")
    for t, v in r["centre"].items():
        print(f"   centre T({t:g}) = {v:.3f}   paper {TABLE2[t]:.2f}   diff {v - TABLE2[t]:+.3f}")


if __name__ == "__main__":
    main()
