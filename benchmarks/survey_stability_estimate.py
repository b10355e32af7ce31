"""How safe the Lanczos stability estimate is: its explicit Euler step limit against the true one.

For every particle method on ten problems (the lattice, jittered, and jittered with each particle's
own volume), the dominant eigenvalue of the stability operator (of its symmetric part when it is not
symmetric) by the estimate's Lanczos steps, stopping rule and start (:mod:`methods.particles.lanczos`,
:func:`~methods.particles.integrators.start_vector` as it is or weighted toward the rows of large
diagonal, as the estimate takes it; ``--seeds`` seeds a case), without the margin; the true limit from
the operator's own eigenvalues (ARPACK). Prints, per case and start, the mean number of steps and the
largest ratio ``dt_estimate / dt_true`` (above 1: the step limit too long by that much without the
margin), and at the end, per start, how many estimates were beyond the true limit by more than 0.5,
1 and 2 %, and the margin the start needs. Not run by ``make bench`` (17 s on 2 cores at 48 seeds,
46 s at ``--scale 2`` and 24 seeds, measured 2026-12-22): ``python benchmarks/survey_stability_estimate.py
[--k-min K] [--rtol R] [--seeds S] [--first-seed F] [--scale X]``.

Measured 2026-12-22, the weighted start (the estimate's): 1.37 % needed over 5616 estimates (48 seeds),
2.08 % at ``--scale 2`` (2856, 24 seeds); the margin (``LANCZOS_MARGIN``) is 3 %. The start used before
(uniform in ``[-1/2, 1/2)``, weighted) needed 1.1 % over six seeds, the old margin's ground, and 3.57 %
over 48. Looser rules need more: see the README's stability paragraph.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import eigs

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from comparison import get_problem, get_solver  # noqa: E402
from methods.particles.integrators import LANCZOS_K_MIN, LANCZOS_MARGIN, LANCZOS_RTOL, stable_step, start_vector, start_weights  # noqa: E402
from methods.particles.lanczos import lanczos_status  # noqa: E402

PROBLEMS = (("plate", 41), ("composite-slab-1d", 400), ("manufactured-3d", 12), ("annulus-2d", 31), ("disk-2d", 31),
            ("lshape-2d", 31), ("mixed-2d-neumann", 41), ("convection-slab-1d", 300), ("step-2d", 61), ("cube-3d", 14))
METHODS = ("sph-brookshaw", "fo-ssph", "msph", "cspm", "sph", "so-ssph")
#: the sets of each problem: the lattice, jittered by 0.25, and jittered with each particle's own volume
SETS = ({}, {"distribution": "irregular", "gamma": 0.25}, {"distribution": "irregular", "gamma": 0.25, "volume": "local"})


def lanczos_end(H: sparse.csr_matrix, v0: np.ndarray, k_max: int = 40, k_min: int = LANCZOS_K_MIN,
                rtol: float = LANCZOS_RTOL) -> tuple[int, float]:
    """Plain Lanczos on ``H`` from ``v0`` stopped by the estimate's rule (at least ``k_min`` steps, then the
    residual within ``rtol`` of the spread): ``(steps, end widened by its residual)`` (no margin)."""
    v, vp, b = v0 / np.linalg.norm(v0), np.zeros(H.shape[0]), 0.0
    ab, ends, work = np.zeros((k_max, 3)), np.zeros(4), np.zeros(2 * k_max)
    for k in range(1, k_max + 1):
        w = H @ v - b * vp
        a = w @ v
        w -= a * v
        b = float(np.linalg.norm(w))
        ab[k - 1] = a, b, 0.0
        if lanczos_status(ab, k, k_min, rtol, False, ends, work):
            lo, hi = ends[0] - ends[1], ends[2] + ends[3]
            return k, float(lo if abs(lo) >= abs(hi) else hi)
        vp, v = v, w / b
    raise AssertionError("the rule stops at k_max")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k-min", type=int, default=LANCZOS_K_MIN, help="the rule's least steps (default %(default)s)")
    parser.add_argument("--rtol", type=float, default=LANCZOS_RTOL, help="the rule's tolerance (default %(default)s)")
    parser.add_argument("--seeds", type=int, default=24, help="start vectors a case (default %(default)s)")
    parser.add_argument("--first-seed", type=int, default=0, help="the first start's seed (default %(default)s)")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="the sets' particles a side times this (3D: its square root; default %(default)s)")
    args = parser.parse_args()
    bad = [f"--k-min {args.k_min!r} must be at least 1" if args.k_min < 1 else "",
           f"--rtol {args.rtol!r} must be in (0, 1)" if not 0.0 < args.rtol < 1.0 else "",
           f"--seeds {args.seeds!r} must be at least 1" if args.seeds < 1 else "",
           f"--first-seed {args.first_seed!r} must be at least 0" if args.first_seed < 0 else "",
           f"--scale {args.scale!r} must be positive and finite"
           if not (math.isfinite(args.scale) and args.scale > 0.0) else ""]
    if any(bad):
        parser.error("; ".join(x for x in bad if x))
    warnings.filterwarnings("ignore")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    beyond: dict[str, list[float]] = {"unweighted": [], "weighted": []}
    for problem, N in PROBLEMS:
        N = max(round(N * (args.scale ** 0.5 if problem.endswith("3d") else args.scale)), 3)
        for name in METHODS:
            for params in SETS:
                try:
                    solver = get_solver(name)()
                    solver.setup(get_problem(problem), N, backend="scipy", **params)
                except Exception:  # noqa: BLE001 - a method that refuses the problem or the set
                    continue
                system = solver.system
                L = sparse.csr_matrix(system.stability_operator if system.stability_operator is not None else system.L)
                if L.shape[0] <= 64:
                    continue
                symmetric = abs(L - L.T).max() <= 1e-10 * abs(L).max()
                H = L if symmetric else 0.5 * (L + L.T)
                lam = eigs(L, k=6, which="LM", tol=1e-10, return_eigenvectors=False)
                if lam.real.max() >= 0.0:
                    continue  # an operator with growing modes: no limit to compare
                true = min(stable_step("euler", complex(x)) for x in lam)
                row = []
                starts = (("unweighted", np.ones(L.shape[0])), ("weighted", start_weights(L.diagonal(), abs(L).max())))
                for start, weights in starts:
                    ratios, steps = [], []
                    for seed in seeds:
                        k, end = lanczos_end(H, start_vector(L.shape[0], seed) * weights, k_min=args.k_min, rtol=args.rtol)
                        ratios.append(stable_step("euler", complex(end, 0.0)) / true)
                        steps.append(k)
                    beyond[start] += [r - 1.0 for r in ratios]
                    row.append(f"{start}: {np.mean(steps):4.1f} steps, limit / true {max(ratios):.4f}")
                tag = ("jittered, own volumes" if "volume" in params else "jittered") if params else "lattice"
                print(f"{problem:18s} {name:14s} {tag:21s} n={L.shape[0]:6d} | " + " | ".join(row), flush=True)
    for start, values in beyond.items():
        x = np.asarray(values)
        print(f"{start} start: {x.size} estimates, the limit without the margin beyond the true one by more than "
              f"0.5 % in {np.count_nonzero(x > 0.005)}, 1 % in {np.count_nonzero(x > 0.01)}, 2 % in "
              f"{np.count_nonzero(x > 0.02)}; margin needed {100 * np.max(x, initial=0.0):.2f} % (LANCZOS_MARGIN "
              f"{100 * LANCZOS_MARGIN:g} %)")


if __name__ == "__main__":
    main()
