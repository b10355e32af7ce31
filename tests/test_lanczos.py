"""The Lanczos estimate's scalar part (methods/particles/lanczos.py): the ends of a tridiagonal
matrix and their residuals against LAPACK, and the stopping rule."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg.lapack import dstev

from methods.particles.lanczos import BISECTION_RTOL, lanczos_status, tridiagonal_ends


def _lapack_ends(alpha: np.ndarray, beta: np.ndarray, k: int) -> np.ndarray:
    """``(theta_min, r_min, theta_max, r_max)`` from LAPACK's eigenvalues and vectors of ``T_k``."""
    if k == 1:
        ev, vec = alpha[:1], np.ones((1, 1))
    else:
        ev, vec, info = dstev(alpha[:k].copy(), beta[:k - 1].copy(), compute_v=1)
        assert info == 0
    r = np.abs(beta[k - 1] * vec[-1, [0, -1]])
    return np.array([ev[0], r[0], ev[-1], r[1]])


@settings(max_examples=300, deadline=None)
@given(k=st.integers(1, 40), seed=st.integers(0, 2**32 - 1), scale=st.floats(-3.0, 3.0),
       converging=st.floats(0.0, 8.0))
def test_tridiagonal_ends_are_lapacks(k: int, seed: int, scale: float, converging: float) -> None:
    """The ends of a random symmetric tridiagonal matrix, its off-diagonal shrunk along it as a
    converging Lanczos run's is (down to 1e-8 of the diagonal), and their residual norms."""
    rng = np.random.default_rng(seed)
    alpha = rng.normal(size=k) * 10.0**scale
    beta = (np.abs(rng.normal(size=k)) + 0.01) * 10.0**scale * 10.0 ** -rng.uniform(0.0, converging, size=k)
    got = np.empty(4)
    tridiagonal_ends(alpha, beta, k, got, np.empty(2 * k))
    ref = _lapack_ends(alpha, beta, k)
    size = np.abs(alpha).max() + np.abs(beta).max()
    # eigenvalues: within the bisection's last bracket, BISECTION_RTOL of the Gershgorin size max |a_i| + |b_i-1| + |b_i|
    # (at most twice this size; dstev: round-off)
    tol = 2 * BISECTION_RTOL * size + 1e-14 * size
    assert abs(got[0] - ref[0]) <= tol and abs(got[2] - ref[2]) <= tol
    # residuals: dstev's vectors are accurate to round-off of a unit vector, so both agree to
    # 1e-6 relative or to 1e-13 of beta_k (a last component at round-off level either way)
    for j in (1, 3):
        assert abs(got[j] - ref[j]) <= 1e-6 * ref[j] + 1e-13 * beta[k - 1], (got, ref)


def test_the_residual_of_a_converged_ritz_value_is_small_where_the_forward_recurrence_is_not() -> None:
    """A matrix nearly split after its first block (a converged Ritz value there): the last component
    of its smallest eigenvector is about 1e-28, which the forward pivot recurrence alone gets as
    order one (a residual of 0.497 for 1e-28); the twisted factorisation finds it."""
    k = 12
    alpha = np.linspace(-3.0, 2.0, k)
    beta = np.full(k, 0.5)
    beta[3] = 1e-20  # T is nearly two blocks: rows 0-3 and 4-11, the smallest eigenvalue the first block's
    got = np.empty(4)
    tridiagonal_ends(alpha, beta, k, got, np.empty(2 * k))
    ref = _lapack_ends(alpha, beta, k)
    assert got[1] <= 1e-15 and ref[1] <= 1e-15  # localised in the first block: decays by 1e-20 past it
    assert abs(got[3] - ref[3]) <= 1e-9 * ref[3]  # the largest, in the second block: an order-one component


def test_the_stopping_rule() -> None:
    """``lanczos_status``: on before ``k_min``, stopped where the residual is within ``rtol`` of the
    spread, at an invariant subspace, at the last row, and 2 where the symmetry test fails."""
    rng = np.random.default_rng(0)
    ab = np.zeros((10, 3))
    ab[:, 0], ab[:, 1] = rng.normal(size=10), 1.0 + rng.random(10)
    ends, work = np.zeros(4), np.zeros(20)
    assert lanczos_status(ab, 3, 5, 1e-12, False, ends, work) == 0  # before k_min
    assert lanczos_status(ab, 6, 5, 1e-12, False, ends, work) == 0  # residual of order one: on
    assert lanczos_status(ab, 6, 5, 10.0, False, ends, work) == 1  # within a loose rtol: stop
    assert ends[0] < ends[2] and ends[1] > 0.0
    assert lanczos_status(ab, 10, 5, 1e-12, False, ends, work) == 1  # the last row
    broke = ab.copy()
    broke[3, 1] = 0.0
    assert lanczos_status(broke, 4, 8, 1e-12, False, ends, work) == 1 and ends[1] == 0.0  # invariant subspace
    skew = ab.copy()
    skew[1, 2] = 1e-3 * (abs(ab[0, 0]) + ab[0, 1])  # v_0 . (A v_1) off beta_0 beyond round-off
    assert lanczos_status(skew, 2, 8, 0.03, True, ends, work) == 2
    assert lanczos_status(skew, 2, 8, 0.03, False, ends, work) == 0  # not tested without the check


def test_the_ends_from_the_step_before_give_the_ends_found_afresh() -> None:
    """The warm start (the previous step's ends as brackets, by interlacing) of a run of steps gives the
    ends a cold bisection finds, and a stale ``out`` that brackets nothing is not used."""
    rng = np.random.default_rng(3)
    ab = np.zeros((30, 3))
    ab[:, 0], ab[:, 1] = 0.3 * rng.normal(size=30), 0.3 + 0.2 * rng.random(30)
    ends, work = np.zeros(4), np.zeros(60)
    for k in range(8, 31):
        lanczos_status(ab, k, 8, 0.0, False, ends, work)  # rtol 0: never converged, the ends each step
        cold = np.empty(4)
        tridiagonal_ends(ab[:, 0], ab[:, 1], k, cold, work)
        # the same bracket's end to BISECTION_RTOL of the size, the residuals through the eigenvector's end
        assert np.allclose(ends[[0, 2]], cold[[0, 2]], rtol=0.0, atol=4 * BISECTION_RTOL + 1e-15)
        assert np.allclose(ends[[1, 3]], cold[[1, 3]], rtol=1e-6, atol=1e-9)
    cold = np.empty(4)
    tridiagonal_ends(ab[:, 0], ab[:, 1], 12, cold, work)
    stale = np.array([cold[0] - 0.1, 0.0, cold[2] + 0.1, 0.0])  # outside the ends: no brackets (the Sturm count)
    tridiagonal_ends(ab[:, 0], ab[:, 1], 12, stale, work, True)
    assert np.allclose(stale[[0, 2]], cold[[0, 2]], rtol=0.0, atol=4 * BISECTION_RTOL + 1e-15)
