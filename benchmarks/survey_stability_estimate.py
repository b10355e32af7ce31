"""How safe the Lanczos stability estimate is: its explicit Euler step limit against the true one.

For every particle method on ten problems (lattice and jittered sets), the dominant eigenvalue of
the stability operator (of its symmetric part when it is not symmetric) by the estimate's Lanczos
steps, stopping rule and start (:mod:`methods.particles.lanczos`, uniform or weighted toward the rows
of large diagonal, six seeds), without the margin; the true limit from the operator's own
eigenvalues (ARPACK). Prints, per case and start, the mean number of steps and the largest ratio
``dt_estimate / dt_true`` (above 1: the step limit too long by that much without the margin), and at
the end the margin each start needs. Not run by ``make bench`` (about a minute on 2 cores):
``python benchmarks/survey_stability_estimate.py [--k-min K] [--rtol R]`` (the stopping rule's
least steps and tolerance; default the estimate's own). Measured 2026-12-22: the uniform start needs
3.9 % (so-ssph on the jittered convection slab), the weighted one 1.1 % (msph there); the estimate's
margin (``LANCZOS_MARGIN``) is 2 %. Looser rules need more than that (weighted start):
``--k-min 6`` (or 5) 4.1 % (so-ssph, jittered convection slab), ``--rtol 0.035`` or ``0.04`` 3.5 %
(the same), ``--rtol 0.045`` 5.3 % (so-ssph, jittered annulus), for 0.7-1.5 fewer steps on average.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import eigs

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from comparison import get_problem, get_solver  # noqa: E402
from methods.particles.integrators import LANCZOS_K_MIN, LANCZOS_RTOL, stable_step, start_vector, start_weights  # noqa: E402
from methods.particles.lanczos import lanczos_status  # noqa: E402

PROBLEMS = (("plate", 41), ("composite-slab-1d", 400), ("manufactured-3d", 12), ("annulus-2d", 31), ("disk-2d", 31),
            ("lshape-2d", 31), ("mixed-2d-neumann", 41), ("convection-slab-1d", 300), ("step-2d", 61), ("cube-3d", 14))
METHODS = ("sph-brookshaw", "fo-ssph", "msph", "cspm", "sph", "so-ssph")
SEEDS = range(6)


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
    args = parser.parse_args()
    if args.k_min < 1 or not 0.0 < args.rtol < 1.0:
        parser.error(f"--k-min {args.k_min!r} must be at least 1 and --rtol {args.rtol!r} in (0, 1)")
    warnings.filterwarnings("ignore")
    need = {"uniform": 0.0, "weighted": 0.0}
    for problem, N in PROBLEMS:
        for name in METHODS:
            for params in ({}, {"distribution": "irregular", "gamma": 0.25}):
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
                for start, weights in (("uniform", np.ones(L.shape[0])), ("weighted", start_weights(L.diagonal(), abs(L).max()))):
                    ratios, steps = [], []
                    for seed in SEEDS:
                        k, end = lanczos_end(H, start_vector(L.shape[0], seed) * weights, k_min=args.k_min, rtol=args.rtol)
                        ratios.append(stable_step("euler", complex(end, 0.0)) / true)
                        steps.append(k)
                    need[start] = max(need[start], max(ratios) - 1.0)
                    row.append(f"{start}: {np.mean(steps):4.1f} steps, limit / true {max(ratios):.4f}")
                tag = "jittered" if params else "lattice"
                print(f"{problem:18s} {name:14s} {tag:8s} n={L.shape[0]:6d} | " + " | ".join(row), flush=True)
    print("margin needed: " + ", ".join(f"{k} start {100 * v:.1f} %" for k, v in need.items()))


if __name__ == "__main__":
    main()
