"""End-to-end costs of issue 15 (run by ``make bench``; prints, never asserts; keeps its figures
in ``benchmarks/results/`` and prints them against the last saved run).

1. **The stability check** against 20 steps: :func:`~methods.particles.integrators.stability_estimate`
   with a given step (half the limit: the Gershgorin bound of the real parts from the kernel's layout,
   Lanczos only where it does not suffice) and with the step unset (a few Lanczos steps, products
   by the run's compiled kernel) on the plate's ``sph-brookshaw``
   and ``fo-ssph`` operators (lattice, h = 1.1 dx; 81 x 81 to 321 x 321), and ``sph-brookshaw``
   and ``msph`` on the set jittered by 0.25 at 161 x 161 and 321 x 321 (fo-ssph and cspm refuse such
   sets: their operators have eigenvalues of positive real part there), msph's also in CSR (as the kernel
   stores a set whose order leaves too many offsets), alternately with 20 steps of the numba kernel,
   each the best of as many rounds as fit about 0.4 s (5 to 60: on the small sets a round takes a
   millisecond, and the best of 5 there varied by 20-40 % between runs).
   Target: check / 20 steps <= 1 at every size, for a given dt and for dt unset (the estimate: one
   compiled call; a non-symmetric operator told apart by a sample of mirror weights, its symmetric
   part laid out once in float32 on row segments, scattered in CSR, then Lanczos steps that cost about
   what Euler steps do). Its growth against
   the unknowns (at most linear). How safe the estimate is: ``survey_stability_estimate.py``.
2. **Time-dependent data** against constant data, 81 x 81, 10^4 steps of ``fo-ssph``'s plate
   operator: the same affine part, once constant, once as a function of ``t`` given at many
   times at once (``SemiDiscrete.affine_at``: rows for a whole output interval), once as
   ``c(t)`` per step (the old path), both back ends. Target: time-dependent / constant <= 1.5.
3. **The explicit step beside a plain scipy loop** ``u = u + dt * (L @ u + c)``: seconds per
   step of the numba kernel, the fused scipy step and the plain loop at 81, 161 and 321, and the
   growth of each against the unknowns (linear), with the operator's stored bytes (its memory).
4. **3D assembly** of the FO-SSPH and SPH operators (``cube-3d``: particles, neighbours,
   operator, the semi-discrete system) at 16^3 to 40^3 particles, each in a fresh process
   (time and peak resident memory over the process's own baseline after a 5^3 warm-up that
   loads the modules), the growth of both, and
   both extrapolated to 10^6 particles (issue target: <= 20 s and 6 GiB); 10^6 itself is run
   when the extrapolated time (at least linear from the largest size) is at most 30 s and its
   memory a quarter of the machine's, or with ``--million`` (measured 2026-12-15 on the 2-core
   machine, after the in-place free block and product compaction: sph 21.4 s and 5.23 GiB, fo-ssph
   32 s and 5.23 GiB under load 2.5; before them 68 s and 9.4 GiB, 42.5 s and 9.5 GiB).
5. **EFG set-up** on the plate, 41 x 41 to 317 x 317 nodes (about 10^5), each size in a fresh
   process, while the extrapolated time of the next size fits 60 s (the largest run is stated);
   growth of time and memory (target: linear; issue: 10^5 nodes in <= 60 s).

``python benchmarks/bench_end_to_end.py [1 2 3 4 5] [--million]`` runs the sections named (all by default).
"""

from __future__ import annotations

import functools
import gc
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import history  # noqa: E402

FIGURES: dict[str, float] = {}
#: run 10^6 particles in 3D whatever the extrapolation says (``--million``)
MILLION = "--million" in sys.argv
#: the plate's sizes (particles a side) of the growth lines of sections 1 and 3: a step's state
#: and operator beyond the L2 caches (2 x 1 MiB) at all of them, so that neither the per-call costs
#: (a parallel region's launch, a few us) nor cache residency of the smallest size bend the line
GROWTH_SIZES = (321, 641, 1001)
GROWTH_WHY = "linear; 321-1001 a side, beyond L2"
#: section 1's rounds (an estimate, a check and 20 steps each) a case takes at most, and the seconds they may
#: take: the best of many where a round is short (81 x 81: about 1 ms), of 5 where it is long (1001 x 1001)
STABILITY_ROUNDS, STABILITY_SECONDS = 60, 0.4




def _plate_solver(name: str, N: int, backend: str = "numba", **params):
    from comparison import get_problem, get_solver

    solver = get_solver(name)()
    solver.setup(get_problem("plate"), N, backend=backend, h_factor=1.1, **params)
    return solver


# -- 1. the stability check --------------------------------------------------------------------
def stability() -> None:
    from methods.particles.integrators import compiled_euler, stability_estimate, stable_step

    print("\n1. stability check against 20 explicit steps, plate: a given dt (Gershgorin bound first) and dt unset "
          "(the Lanczos estimate of the dominant eigenvalue, one compiled call)")
    cases = [(name, N, {}) for name in ("sph-brookshaw", "fo-ssph") for N in (81, 161, 321, 641, 1001)]
    for N in (161, 321):  # jittered sets: no shared rows (msph's symmetric part a layout of its own), and in CSR
        cases += [(name, N, {"distribution": "irregular", "gamma": 0.25}) for name in ("sph-brookshaw", "msph")]
        cases += [("msph", N, {"distribution": "irregular", "gamma": 0.25, "csr": True})]  # as an unordered set's
    grow: dict[str, tuple[list[int], list[float]]] = {}
    for name, N, params in cases:
        csr = params.pop("csr", False) if params else False
        solver = _plate_solver(name, N, **params)
        system = solver.system
        if csr:  # the operator in CSR, as the kernel stores a set whose order leaves too many offsets
            from methods.particles.kernels_numba import CompiledEuler

            system.compiled = CompiledEuler(system.L, dia_fill=0.0)
        E = compiled_euler(system)
        E.warm()
        u, c = np.random.default_rng(0).random(E.n), np.zeros(E.n)
        stepper = E.stepper(u)
        stepper.advance(c, 1e-12, 40)  # the thread chooser times both counts
        est = check = steps20 = np.inf
        rounds, spent = 0, 0.0
        while rounds < 5 or (rounds < STABILITY_ROUNDS and spent < STABILITY_SECONDS):  # alternately, so that all
            # see the same load (at least 5 rounds: a large n's first calls fault pages in)
            t_round = time.perf_counter()
            rounds += 1
            system.stability = None
            est = min(est, history.best_time(functools.partial(stability_estimate, system), 1))
            found = system.stability
            dt = 0.5 * stable_step("euler", found.eigenvalue)  # a step a user gives: half the limit
            system.stability = None
            check = min(check, history.best_time(functools.partial(stability_estimate, system, dt, "euler"), 1))
            checked = system.stability
            steps20 = min(steps20, history.best_time(functools.partial(stepper.advance, c, 1e-12, 20), 1))
            spent += (time.perf_counter() - t_round) if rounds > 1 else 0.0  # (the first: kernels loaded, pages faulted)
        tag = f"{name} {N}" + (" jitter" if params else "") + (" csr" if csr else "")
        ratio, ratio_check = est / steps20, check / steps20
        print(f"   {tag:24s} n={E.n:7d} {E.format:8s} 20 steps {steps20 * 1e3:7.2f} ms; check of a given dt "
              f"{check * 1e3:6.2f} ms ({checked.how}), ratio {ratio_check:5.2f} (target <= 1): "
              f"{history.verdict(ratio_check, at_most=1.0)}; estimate with dt unset {est * 1e3:6.2f} ms ({found.how}, "
              f"{found.iterations:2d} products), ratio {ratio:5.2f}: {history.verdict(ratio, at_most=1.0)} "
              f"(best of {rounds})")
        key = tag.replace(" ", "_")
        FIGURES[f"stability_s[{key}]"] = est
        FIGURES[f"stability_over_20_steps[{key}]"] = ratio
        FIGURES[f"stability_check_s[{key}]"] = check
        FIGURES[f"stability_check_over_20_steps[{key}]"] = ratio_check
        if not params and N in GROWTH_SIZES:
            sizes, values = grow.setdefault(name, ([], []))
            sizes.append(E.n)
            values.append(est)
        del solver, system, E, stepper
        gc.collect()
    for name, (sizes, values) in grow.items():
        p, _ = history.growth_line(f"stability time, {name}", sizes, values, at_most=1.15,
                                   why="at most linear: fixed costs weigh less as n grows; 321-1001 a side")
        FIGURES[f"stability_growth[{name}]"] = p


# -- 2. time-dependent data --------------------------------------------------------------------
def time_dependent(steps: int = 10_000) -> None:
    from methods.particles.integrators import SemiDiscrete, integrate

    print(f"\n2. time-dependent affine part against a constant one, plate 81 x 81 fo-ssph operator, {steps} steps")
    solver = _plate_solver("fo-ssph", 81)
    L, c0 = solver.system.L, solver.system.c(0.0)
    n = L.shape[0]
    omega = 3.0

    def c_of_t(t: float):
        return (1.0 + 0.5 * np.sin(omega * t)) * c0

    def c_at(ts):
        return (1.0 + 0.5 * np.sin(omega * np.asarray(ts)))[:, None] * c0

    def rhs(t, u):
        return L @ u + c_of_t(t)

    base = dict(n=n, L=L, stability_operator=L)
    systems = {
        "constant": SemiDiscrete(rhs=lambda t, u: L @ u + c0, affine=c0, **base),
        "affine_at": SemiDiscrete(rhs=rhs, affine=c_of_t, affine_constant=False, affine_at=c_at, **base),
        "c(t) per step": SemiDiscrete(rhs=rhs, affine=c_of_t, affine_constant=False, **base),
    }
    dt = 1e-6
    times = np.array([steps * dt / 4, steps * dt / 2, steps * dt])  # four output intervals... three
    u0 = np.zeros(n)
    for backend in ("numba", "scipy"):
        best = {}
        for rep in range(3):
            for kind, system in systems.items():
                if kind == "c(t) per step" and rep:  # the old path, for reference: once
                    continue
                t = time.perf_counter()
                integrate(system, u0, times, "euler", dt=dt, backend=backend)
                best[kind] = min(best.get(kind, np.inf), time.perf_counter() - t)
        ratio = best["affine_at"] / best["constant"]
        print(f"   {backend:5s}: constant {best['constant']:.3f} s, time-dependent by affine_at {best['affine_at']:.3f} s, "
              f"by c(t) per step {best['c(t) per step']:.3f} s -> affine_at / constant {ratio:.2f} "
              f"(target <= 1.5): {history.verdict(ratio, at_most=1.5)}")
        FIGURES[f"time_dependent_over_constant[{backend}]"] = ratio
        FIGURES[f"constant_run_s[{backend}]"] = best["constant"]
        FIGURES[f"per_step_c_over_constant[{backend}]"] = best["c(t) per step"] / best["constant"]
    print("   (the solvers hand affine_at over for their boundary data and sources; this section uses a hand-made one)")


# -- 3. the explicit step beside a plain scipy loop -------------------------------------------
def steps_vs_plain() -> None:
    from methods.particles.integrators import compiled_euler
    from methods.particles.kernels_scipy import FusedStep

    print("\n3. explicit Euler step beside a plain scipy loop u = u + dt * (L @ u + c), plate fo-ssph, h = 1.1 dx")
    sizes, per = [], {"numba": [], "scipy": [], "plain": []}
    stored = {"numba": [], "scipy": []}
    every: dict[str, list[float]] = {"N": [], "n": [], "numba": []}  # (every size: the fit of numba's step)
    for N in sorted({81, 161, 321, *GROWTH_SIZES}):
        solver = _plate_solver("fo-ssph", N)
        L, c = solver.system.L, solver.system.c(0.0)
        n, dt = L.shape[0], 1e-9
        k = max(4, int(2e7 // L.nnz))  # about 0.1 s of plain steps
        E = compiled_euler(solver.system)
        E.warm()
        stepper = E.stepper(np.zeros(n))
        stepper.advance(c, dt, 4 * k)
        F = FusedStep(L, dt)
        state = [np.zeros(n), np.empty(n)]
        b = dt * c

        def fused(F=F, b=b, state=state, k=k) -> None:
            u, buf = state
            for _ in range(k):
                F(u, b, buf)
                u, buf = buf, u
            state[:] = [u, buf]

        def plain(L=L, c=c, n=n, k=k, dt=dt) -> None:
            u = np.zeros(n)
            for _ in range(k):
                u = u + dt * (L @ u + c)

        best = {"numba": np.inf, "scipy": np.inf, "plain": np.inf}
        for _ in range(3):
            best["numba"] = min(best["numba"], history.best_time(functools.partial(stepper.advance, c, dt, k), 1) / k)
            best["scipy"] = min(best["scipy"], history.best_time(fused, 1) / k)
            best["plain"] = min(best["plain"], history.best_time(plain, 1) / k)
        every["N"].append(N)
        every["n"].append(n)
        every["numba"].append(best["numba"])
        if N in GROWTH_SIZES:
            sizes.append(n)
            for key in per:
                per[key].append(best[key])
            stored["numba"].append(E.bytes_moved)
            stored["scipy"].append(F.bytes_moved if hasattr(F, "bytes_moved") else L.data.nbytes + L.indices.nbytes)
        print(f"   {N}x{N} n={n:7d} nnz={L.nnz:9d}: numba ({E.format}) {best['numba'] * 1e3:8.4f} ms, "
              f"scipy fused ({F.format}) {best['scipy'] * 1e3:8.4f} ms, plain scipy loop {best['plain'] * 1e3:8.4f} ms "
              f"-> plain / numba {best['plain'] / best['numba']:6.1f}, plain / scipy {best['plain'] / best['scipy']:5.2f}")
        FIGURES[f"step_s[numba,{N}]"] = best["numba"]
        FIGURES[f"step_s[scipy,{N}]"] = best["scipy"]
        FIGURES[f"step_s[plain,{N}]"] = best["plain"]
        del solver, L, c, E, stepper, F, state, b, fused, plain
        gc.collect()
    for key, values in per.items():
        if key == "numba":  # the stencil layout: a cost a row, and one a lattice line (its boundary rows' own weights)
            FIGURES["step_growth[numba]"] = history.growth_line(
                "step time, numba", sizes, values, at_most=1.0 + history.EXPONENT_TOLERANCE,
                why="stencil: a n + b sqrt(n), one stencil for the interior rows and each lattice line's boundary "
                    "rows with weights of their own, sub-linear until the interior's term dominates (fit below)")[0]
        else:
            FIGURES[f"step_growth[{key}]"] = history.growth_line(f"step time, {key}", sizes, values,
                                                                 why=GROWTH_WHY)[0]
    N_all, t_all = np.sqrt(np.array(every["n"], dtype=float)), np.array(every["numba"])
    A = np.c_[N_all**2, N_all] / t_all[:, None]  # (relative residuals: each size weighs alike)
    (a, b), *_ = np.linalg.lstsq(A, np.ones(t_all.size), rcond=None)
    share = b * N_all / t_all
    print(f"   numba's step fitted over {N_all.size} sizes as a n + b sqrt(n): a = {a * 1e9:.2f} ns a row, b = "
          f"{b * 1e6:.2f} us a lattice line; the lines' term {share[0]:.0%} of the step at {every['N'][0]:.0f} a side, "
          f"{share[-1]:.0%} at {every['N'][-1]:.0f}; the fit within {np.max(np.abs(A @ [a, b] - 1.0)):.0%} of each size")
    FIGURES["step_fit_ns_per_row[numba]"] = a * 1e9
    FIGURES["step_fit_us_per_line[numba]"] = b * 1e6
    FIGURES["step_memory_growth[numba]"] = history.growth_line(
        "step memory (operator as stored), numba", sizes, stored["numba"], at_most=1.0 + history.EXPONENT_TOLERANCE,
        why="stencil: the boundary rows and four vectors")[0]
    FIGURES["step_memory_growth[scipy]"] = history.growth_line("step memory (operator as stored), scipy", sizes,
                                                               stored["scipy"])[0]


# -- 4. 3D assembly ------------------------------------------------------------------------------
def _assemble_point(name: str, N: int) -> dict:
    """In a fresh process: set up ``name`` on ``cube-3d`` at ``N^3`` (scipy back end: no JIT)."""
    from comparison import get_problem, get_solver

    problem = get_problem("cube-3d")
    get_solver(name)().setup(problem, 5, backend="scipy")  # imports and first calls outside the measurement
    gc.collect()
    solver = get_solver(name)()
    history.reset_peak()
    base = history.rss_mib()
    t0 = time.perf_counter()
    solver.setup(problem, N, backend="scipy")
    seconds = time.perf_counter() - t0
    L = solver.system.L
    return {"n": int(solver.ps.n), "dofs": int(L.shape[0]), "nnz": int(L.nnz), "setup_s": seconds,
            "peak_mib": history.peak_rss_mib() - base}


def assembly_3d() -> None:
    print("\n4. 3D operator assembly (cube-3d: particles, neighbours, operator, semi-discrete system), fresh processes")
    for name in ("fo-ssph", "sph"):
        rows = [history.isolated(__file__, "--assemble", name, str(N)) for N in (16, 24, 32, 40)]
        for r in rows:
            print(f"   {name:8s} n={r['n']:8d} nnz={r['nnz']:10d} ({r['nnz'] / r['dofs']:5.1f} per row) "
                  f"set-up {r['setup_s']:7.2f} s, peak memory {r['peak_mib']:8.1f} MiB over the process's start")
        n = [r["n"] for r in rows]
        t = [r["setup_s"] for r in rows]
        m = [r["peak_mib"] for r in rows]
        FIGURES[f"assembly3d_time_growth[{name}]"] = history.growth_line(f"3D set-up time, {name}", n, t)[0]
        FIGURES[f"assembly3d_memory_growth[{name}]"] = history.growth_line(f"3D set-up memory, {name}", n, m)[0]
        t6, m6 = history.extrapolate(n, t, 1e6), history.extrapolate(n, m, 1e6)
        print(f"   {name}: extrapolated to 1e6 particles: {t6:.1f} s (target <= 20: {history.verdict(t6, at_most=20)}), "
              f"{m6 / 1024:.2f} GiB (target <= 6: {history.verdict(m6 / 1024, at_most=6)})")
        FIGURES[f"assembly3d_1e6_s_extrapolated[{name}]"] = t6
        FIGURES[f"assembly3d_1e6_gib_extrapolated[{name}]"] = m6 / 1024
        # conservative: at least linear from the largest size (the fit over small sizes has underestimated)
        t6_safe = max(t6, t[-1] * 1e6 / n[-1])
        if MILLION or (t6_safe <= 30.0 and m6 / 1024 <= 0.25 * history.machine()["memory_gib"]):
            r = history.isolated(__file__, "--assemble", name, "100", timeout=300)
            print(f"   {name} at 100^3 = {r['n']} particles: set-up {r['setup_s']:.1f} s (target <= 20: "
                  f"{history.verdict(r['setup_s'], at_most=20)}), peak {r['peak_mib'] / 1024:.2f} GiB (target <= 6: "
                  f"{history.verdict(r['peak_mib'] / 1024, at_most=6)}) (measured: the target's figure)")
            FIGURES[f"assembly3d_1e6_s[{name}]"] = r["setup_s"]
            FIGURES[f"assembly3d_1e6_gib[{name}]"] = r["peak_mib"] / 1024
        else:
            print(f"   (1e6 not run: extrapolated at least {t6_safe:.0f} s and {m6 / 1024:.1f} GiB; this benchmark allows "
                  "itself 30 s and a quarter of the memory; --million runs it)")


# -- 5. EFG set-up --------------------------------------------------------------------------------
def _efg_point(N: int) -> dict:
    from comparison import get_problem
    from methods.efg import EFGSolver

    problem = get_problem("plate").with_(output_times=(0.5,))
    EFGSolver().setup(problem, 9)  # imports and first calls outside the measurement
    gc.collect()
    solver = EFGSolver()
    history.reset_peak()
    base = history.rss_mib()
    t0 = time.perf_counter()
    solver.setup(problem, N)
    return {"n": int(solver.n), "setup_s": time.perf_counter() - t0, "peak_mib": history.peak_rss_mib() - base}


def efg_setup(limit_s: float = 60.0) -> None:
    print("\n5. EFG set-up on the plate (neighbours, MLS shape functions, VCI, assembly, constraints), fresh processes")
    rows: list[dict] = []
    for N in (41, 81, 161, 317):
        if len(rows) >= 2:
            guess = history.extrapolate([r["n"] for r in rows], [r["setup_s"] for r in rows], N * N)
            if guess > limit_s:
                print(f"   {N}x{N} not run: extrapolated {guess:.0f} s > {limit_s:.0f} s")
                break
        r = history.isolated(__file__, "--efg", str(N), timeout=4 * limit_s)
        rows.append(r)
        print(f"   {N:4d}x{N:<4d} nodes {r['n']:7d}: set-up {r['setup_s']:7.2f} s, peak memory {r['peak_mib']:8.1f} MiB")
    largest = rows[-1]
    reached = history.verdict(largest["setup_s"], at_most=60) if largest["n"] >= 9e4 else "not reached"
    print(f"   largest run: {largest['n']} nodes in {largest['setup_s']:.1f} s (issue: 1e5 nodes in <= 60 s: {reached})")
    n = [r["n"] for r in rows]
    FIGURES["efg_setup_time_growth"] = history.growth_line("EFG set-up time", n, [r["setup_s"] for r in rows])[0]
    FIGURES["efg_setup_memory_growth"] = history.growth_line(
        "EFG set-up memory", n, [r["peak_mib"] for r in rows], at_most=1.0 + history.EXPONENT_TOLERANCE,
        why="batches of 65 536 Gauss points + matrices")[0]
    FIGURES["efg_setup_largest_nodes"] = largest["n"]
    FIGURES["efg_setup_largest_s"] = largest["setup_s"]


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--assemble":
        print(json.dumps(_assemble_point(sys.argv[2], int(sys.argv[3]))))
        return
    if len(sys.argv) == 3 and sys.argv[1] == "--efg":
        print(json.dumps(_efg_point(int(sys.argv[2]))))
        return
    sections = set(sys.argv[1:]) - {"--million"} or {"1", "2", "3", "4", "5"}
    m = history.machine()
    print(f"end-to-end benchmarks (issue 15) on {m['cores']} cores ({m['cpu']}), load average {m['load_average']}")
    start = time.perf_counter()
    for key, run in (("1", stability), ("2", time_dependent), ("3", steps_vs_plain), ("4", assembly_3d),
                     ("5", efg_setup)):
        if key in sections:
            t = time.perf_counter()
            run()
            print(f"   (section {key}: {time.perf_counter() - t:.0f} s)")
    FIGURES["bench_wall_s"] = time.perf_counter() - start
    history.keep("end_to_end" + ("" if sections == {"1", "2", "3", "4", "5"} else "-" + "".join(sorted(sections))),
                 FIGURES)


if __name__ == "__main__":
    main()
