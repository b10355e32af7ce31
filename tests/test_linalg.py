"""methods.linalg.factorize: SuperLU in the minimum-degree order of A + A^T, symmetric mode."""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as spla

from comparison import get_problem, get_solver
from methods.linalg import factorize


def _residual(A: sparse.spmatrix, x: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(A @ x - b) / np.linalg.norm(b))


def test_a_particle_systems_factors_fill_less_than_superlus_default() -> None:
    solver = get_solver("fo-ssph")()
    solver.setup(get_problem("plate"), 81, dt=0.01, time_integrator="theta")
    L = sparse.csc_matrix(solver.system.L)
    A = sparse.identity(L.shape[0], format="csc") - 0.01 * L
    ours, default = factorize(A), spla.splu(A)
    b = np.random.default_rng(0).standard_normal(A.shape[0])
    # a solve at round-off: the order must not cost accuracy (7e-16 measured)
    assert _residual(A, ours.solve(b), b) < 1e-12
    # the reason to use it: 0.61 of COLAMD's fill measured at 81 x 81 (0.79 at 41 x 41)
    assert ours.L.nnz + ours.U.nnz < 0.75 * (default.L.nnz + default.U.nnz)


def test_a_small_diagonal_is_pivoted_away() -> None:
    # 2 x 2 blocks [[eps, 1], [1, eps]] on a symmetric pattern: diagonal pivots alone grow the
    # factors by 1/eps (residual 1e-2 measured with threshold 0); threshold 1 pivots off the diagonal
    eps, n = 1e-14, 200
    block = sparse.csr_matrix(np.array([[eps, 1.0], [1.0, eps]]))
    A = sparse.block_diag([block] * (n // 2), format="csc") + sparse.diags([1e-3, 1e-3], [-2, 2], shape=(n, n))
    b = np.random.default_rng(1).standard_normal(n)
    assert _residual(A, factorize(A).solve(b), b) < 1e-12  # partial pivoting's accuracy
