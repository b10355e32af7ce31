"""3D backward-Euler steps of fem-dolfinx's kind with CG + algebraic multigrid (issue 15;
``make bench``; prints, never asserts; figures kept in ``benchmarks/results/``).

The unit cube, P1 hexahedra, :math:`(M + h K) T^{n+1} = M T^n`, ``T = 0`` on the boundary,
``h = 1e-3``, from :math:`\\sin\\pi x \\sin\\pi y \\sin\\pi z`, the KSP built by
:func:`methods.fem_dolfinx.linear.make_ksp` (CG + BoomerAMG when PETSc has hypre, else
GAMG; relative residual 1e-8, started from the previous step). Each size in a fresh process:

1. set-up (mesh, forms, assembly, KSP set-up with the AMG hierarchy), the per-step time (the
   mat-vec ``M T``, the boundary values, the solve) against the bare ``KSP.solve`` of the same
   right-hand side from the same start (alternating chunks; target: step / bare <= 2), CG
   iterations, peak memory; growth of set-up, step per CG iteration and memory against the
   unknowns (linear: AMG's V-cycles cost O(n)), with the step's own growth beside them, which
   adds the iterations' (GAMG: 7 at 32^3, 8 from 48^3), all extrapolated to 10^6 unknowns;
   from 40^3 cells (6.9e4 unknowns) up, so that the matrix and its hierarchy are beyond the
   32 MiB L3 at every size (a CG iteration cost 79 ns an unknown at 24^3 and 32^3, 102-127 ns
   from 40^3 on, flat from there: 121, 120, 119 at 40, 48, 56);
2. ``--million-size`` (100^3 cells, 1.03e6 unknowns: the issue's size; 0 skips it) on one process, its step
   against the bare solve, set-up and peak memory (29-31 s, 1.00-1.02, 2.45-2.5 GiB on 2026-12-22);
3. ``--mpi-size`` (by default the same 100^3; 64^3 where the 10^6 point is skipped: a size where a process's
   share of the work outweighs the halo exchanges) under ``mpiexec -n 2`` (``.venv/bin/mpiexec`` if present)
   against one process on the same problem: the step's speed-up (target >= 1.6 on 2 cores; a machine shared
   with other jobs gives less; at 40^3, 6.9e4 unknowns, the exchanges and the coarse AMG levels take a larger
   part). Points 2 and 3 take about 2.5 minutes on 2 cores.

``python benchmarks/bench_fem_amg.py [--sizes 40,48,56,64] [--million-size 100] [--mpi-size N] [--petsc "pc_type=gamg ..."]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import history  # noqa: E402

DT = 1e-3


def point(N: int, petsc: str | None, steps: int = 10, chunks: int = 3) -> dict:
    """One size, possibly under MPI; the result (on rank 0) as a dict."""
    import dolfinx_solver  # noqa: F401  (the dolfinx of this install)
    import numpy as np
    import ufl
    from dolfinx import fem, mesh
    from dolfinx.fem import petsc as fem_petsc
    from mpi4py import MPI

    from methods.fem_dolfinx import linear

    comm = MPI.COMM_WORLD

    def forms(n: int):
        msh = mesh.create_unit_cube(comm, n, n, n, cell_type=mesh.CellType.hexahedron)
        V = fem.functionspace(msh, ("Lagrange", 1))
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = fem.form((u * v + DT * ufl.inner(ufl.grad(u), ufl.grad(v))) * ufl.dx)
        return msh, V, a, fem.form(u * v * ufl.dx)

    forms(2)  # FFCx's compilation (or its cache) outside the measurement
    history.reset_peak()
    base = history.rss_mib()
    comm.Barrier()
    t0 = time.perf_counter()
    msh, V, a, m = forms(N)
    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    facets = mesh.exterior_facet_indices(msh.topology)
    dofs = fem.locate_dofs_topological(V, msh.topology.dim - 1, facets)
    bc = fem.dirichletbc(0.0, dofs, V)
    A = fem_petsc.assemble_matrix(a, bcs=[bc])
    A.assemble()
    M = fem_petsc.assemble_matrix(m)
    M.assemble()
    ksp = linear.make_ksp(A, comm, petsc, defaults=linear.amg_options(1e-8))
    comm.Barrier()
    setup_s = time.perf_counter() - t0
    T = fem.Function(V)
    T.interpolate(lambda x: np.sin(np.pi * x[0]) * np.sin(np.pi * x[1]) * np.sin(np.pi * x[2]))
    x, rhs, start = T.x.petsc_vec, A.createVecLeft(), A.createVecLeft()

    def step() -> None:
        M.mult(x, rhs)
        fem_petsc.set_bc(rhs, [bc])
        ksp.solve(rhs, x)

    step()  # the first solve outside the timing
    step_t, bare_t, its = [], [], []
    for _ in range(chunks):  # alternating, so that both see the same load
        comm.Barrier()
        t1 = time.perf_counter()
        for _ in range(steps):
            x.copy(start)
            step()
            its.append(ksp.getIterationNumber())
        comm.Barrier()
        t2 = time.perf_counter()
        for _ in range(steps):
            start.copy(x)  # the last step again: same right-hand side, same start
            ksp.solve(rhs, x)
        comm.Barrier()
        t3 = time.perf_counter()
        step_t.append((t2 - t1) / steps)
        bare_t.append((t3 - t2) / steps)
    peak = comm.allreduce(history.peak_rss_mib() - base, op=MPI.SUM)
    return {"N": N, "dofs": int(V.dofmap.index_map.size_global), "processes": comm.size, "setup_s": setup_s,
            "step_s": min(step_t), "bare_s": min(bare_t), "iterations": float(np.mean(its)),
            "ksp": ksp.getType(), "pc": ksp.getPC().getType(), "peak_mib": peak}


def _run(N: int, petsc: str | None, processes: int = 1) -> dict:
    args = [str(Path(__file__).resolve()), "--point", str(N)] + (["--petsc", petsc] if petsc else [])
    if processes == 1:
        return history.isolated(*args)
    venv = Path(sys.executable).parent / "mpiexec"
    mpiexec = str(venv) if venv.exists() else shutil.which("mpiexec")
    if mpiexec is None:
        raise RuntimeError("no mpiexec")
    res = subprocess.run([mpiexec, "-n", str(processes), sys.executable, *args], capture_output=True, text=True,
                         timeout=600, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"mpiexec -n {processes} failed: {res.stderr.strip().splitlines()[-1:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="40,48,56,64")
    parser.add_argument("--petsc", default=None, help="PETSc options over the defaults, e.g. 'pc_type=gamg'")
    parser.add_argument("--mpi-size", type=int, default=None,
                        help="cells per edge of the mpiexec -n 2 comparison (default: --million-size, else 64; "
                             "0: skipped)")
    parser.add_argument("--million-size", type=int, default=100,
                        help="cells per edge of the 10^6-unknown point, one process and mpiexec -n 2 (0: skipped)")
    parser.add_argument("--point", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.point is not None:
        r = point(args.point, args.petsc)
        from mpi4py import MPI

        if MPI.COMM_WORLD.rank == 0:
            print(json.dumps(r))
        return
    sizes = [int(s) for s in args.sizes.split(",")]
    print("fem 3D: unit cube, P1 hexahedra, backward Euler h = 1e-3, CG + AMG (methods/fem_dolfinx/linear.py), "
          "one fresh process per size")
    figures: dict[str, float] = {}
    rows = []
    for N in sizes:
        r = _run(N, args.petsc)
        rows.append(r)
        ratio = r["step_s"] / r["bare_s"]
        print(f"   {N:3d}^3 cells, dofs {r['dofs']:8d} ({r['ksp']} + {r['pc']}, {r['iterations']:.1f} iterations): "
              f"set-up {r['setup_s']:6.2f} s, step {r['step_s'] * 1e3:8.2f} ms, bare KSP.solve {r['bare_s'] * 1e3:8.2f} ms "
              f"-> step / bare {ratio:4.2f} (target <= 2): {history.verdict(ratio, at_most=2.0)}; "
              f"peak memory {r['peak_mib']:7.1f} MiB")
        figures[f"step_over_bare[{N}]"] = ratio
        figures[f"step_s[{N}]"] = r["step_s"]
    n = [r["dofs"] for r in rows]
    for r in rows:
        r["step_per_iteration_s"] = r["step_s"] / r["iterations"]
    its = ", ".join(f"{r['iterations']:.1f}" for r in rows)
    for key, label, reference, why in (() if len(rows) < 3 else (
            ("setup_s", "set-up time", False, "AMG: O(n) set-up"),
            ("step_per_iteration_s", "step time per CG iteration", False, "AMG: O(n) per V-cycle"),
            ("step_s", "step time", False, f"O(n) with bounded iterations: {its}"),
            ("peak_mib", "peak memory", False, "AMG: O(n) hierarchy"))):
        values = [r[key] for r in rows]
        figures[f"growth[{key}]"] = history.growth_line(f"3D AMG {label}", n, values, why=why, reference=reference)[0]
        figures[f"extrapolated_1e6[{key}]"] = history.extrapolate(n, values, 1e6)
    if len(rows) >= 3:
        print(f"   extrapolated to 1e6 unknowns: set-up {figures['extrapolated_1e6[setup_s]']:.1f} s, step "
              f"{figures['extrapolated_1e6[step_s]']:.2f} s, peak {figures['extrapolated_1e6[peak_mib]'] / 1024:.2f} GiB")
    else:
        print("   (growth lines need at least three sizes: not fitted)")
    N = args.million_size
    mpi_size = args.mpi_size if args.mpi_size is not None else (N if N > 0 else 64)
    if mpi_size > 0 and mpi_size != N:
        mpi = _mpi2(mpi_size, args.petsc, rows)
        if mpi is not None:
            figures["mpi2_speedup"], figures["mpi2_unknowns"] = mpi
    if N > 0:
        try:
            r = next((r for r in rows if r["N"] == N), None) or _run(N, args.petsc)
        except (RuntimeError, subprocess.TimeoutExpired, ValueError) as err:
            print(f"   {N}^3 cells: not measured ({err})" + ("; mpiexec -n 2 there: skipped" if mpi_size == N else ""))
        else:
            ratio = r["step_s"] / r["bare_s"]
            print(f"   {N}^3 cells, dofs {r['dofs']:8d} (the issue's 10^6 unknowns; {r['pc']}, {r['iterations']:.1f} "
                  f"iterations): set-up {r['setup_s']:.1f} s, step {r['step_s'] * 1e3:.1f} ms, bare KSP.solve "
                  f"{r['bare_s'] * 1e3:.1f} ms -> step / bare {ratio:4.2f} (target <= 2): "
                  f"{history.verdict(ratio, at_most=2.0)}; peak memory {r['peak_mib'] / 1024:.2f} GiB")
            figures.update({"million[setup_s]": r["setup_s"], "million[step_s]": r["step_s"],
                            "million[step_over_bare]": ratio, "million[peak_mib]": r["peak_mib"],
                            "million[unknowns]": r["dofs"]})
            mpi = _mpi2(N, args.petsc, [r]) if mpi_size == N else None
            if mpi is not None:
                figures["mpi2_speedup"], figures["mpi2_unknowns"] = mpi
    history.keep("fem_amg", figures)


def _mpi2(size: int, petsc: str | None, rows: list[dict]) -> tuple[float, int] | None:
    """``mpiexec -n 2`` against one process at ``size``^3 cells (the one-process run taken from ``rows`` where
    it is there): prints the step's speed-up and returns it with the unknowns, or None where it did not run."""
    try:
        one = next((r for r in rows if r["N"] == size), None) or _run(size, petsc)
        two = _run(size, petsc, processes=2)
    except (RuntimeError, subprocess.TimeoutExpired, ValueError) as err:
        print(f"   mpiexec -n 2 at {size}^3: not measured ({err})")
        return None
    speedup = one["step_s"] / two["step_s"]
    print(f"   mpiexec -n 2 at {size}^3 ({one['dofs']} unknowns): step {two['step_s'] * 1e3:.2f} ms against "
          f"{one['step_s'] * 1e3:.2f} ms on one process -> speed-up {speedup:.2f} (target >= 1.6): "
          f"{history.verdict(-speedup, at_most=-1.6)}; set-up {two['setup_s']:.2f} s against {one['setup_s']:.2f} s")
    return speedup, int(one["dofs"])


if __name__ == "__main__":
    main()
