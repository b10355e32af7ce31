"""The Lanczos estimate's scalar part: the extreme eigenvalues of the tridiagonal matrix of ``k``
steps with their residual norms, and the rule that stops the steps.

Plain Python in the subset numba compiles: :mod:`.kernels_numba` compiles both into its Lanczos
drivers, so that a whole estimate on a compiled operator is one compiled call, and
:func:`~.integrators.dominant_eigenvalue` calls them (compiled when numba is importable) between
scipy's products. One definition, the same numbers either way.
"""

from __future__ import annotations

import math

import numpy as np

from ..linalg import largest_modulus

try:  # compiled where numba is importable (cached on disk); the same functions in Python otherwise
    import numba

    _compiled = numba.njit(cache=True, nogil=True)
except ImportError:  # pragma: no cover - numba is a dependency; the fallback keeps the scipy path alive
    def _compiled(f):  # type: ignore[no-untyped-def]
        return f

#: the Lanczos start is a random vector (:func:`~.integrators.start_vector`: random signs, magnitudes uniform in
#: ``[1/2, 1]``) times ``(max(round(START_LEVELS |L_ii| / s), 1) / START_LEVELS) ** START_POWER``, ``s`` the
#: operator's largest weight in modulus (a diffusion operator's largest diagonal; the level rounded, so that
#: diagonals equal to round-off, as a compiled layout's pattern class stores them, weigh the same): the dominant
#: eigenvalue of a diffusion operator is at least its largest diagonal in modulus (the Rayleigh quotient of a unit
#: vector) and its mode lives near the rows of large diagonal (a boundary row's convective term, close neighbours
#: on a jittered set), where an unweighted start has little weight. Measured over every particle method on ten
#: problems (``benchmarks/survey_stability_estimate.py``, six seeds, the random vector then uniform in
#: ``[-1/2, 1/2)``): the step limit without the margin at most 3.9 % too long unweighted, 1.1 % weighted, and
#: fewer steps on the jittered sets (sph-brookshaw on the jittered plate at 81 x 81: 19 -> 12); 48 seeds later
#: found 3.57 % weighted, 1.37 % with the magnitudes of today (``LANCZOS_MARGIN``'s notes). A power of 8 takes
#: fewer steps still but is less safe (2.9 % too long on the jittered composite slab, six seeds)
START_POWER, START_LEVELS = 4, 64


def largest_weight(A) -> float:  # type: ignore[no-untyped-def]
    """The largest stored weight of the sparse ``A`` in modulus (:func:`methods.linalg.largest_modulus`: no copy of
    the weights), the ``s`` of the start's levels (above) and the scale of the Lanczos steps' ``h``."""
    return largest_modulus(A.data)


#: bisection halvings of an end of the spectrum, at most: from Gershgorin's interval (at most a few times
#: the spread) to the last bit of a double
BISECTIONS = 64
#: the bisection stops where its bracket is this part of the matrix's size: the last bits, so that the
#: estimates of one operator by the compiled steps (on I + h L) and by scipy's (on L) agree to round-off, as
#: a run's step does not depend on its back end
BISECTION_RTOL = 4e-16


@_compiled
def _negative_pivots(alpha: np.ndarray, beta: np.ndarray, k: int, x: float, tiny: float) -> int:
    """The number of eigenvalues of the ``k x k`` tridiagonal ``T`` (diagonal ``alpha``, off-diagonal
    ``beta``) below ``x``: the negative pivots of ``T - x I = L D L^T`` (Sylvester's law of inertia;
    a zero pivot replaced by ``-tiny``, as LAPACK's ``dstebz`` does)."""
    count = 0
    d = 1.0
    for i in range(k):
        d = alpha[i] - x - (beta[i - 1] * beta[i - 1] / d if i > 0 else 0.0)
        if abs(d) < tiny:
            d = -tiny
        if d < 0.0:
            count += 1
    return count


@_compiled
def _last_component(alpha: np.ndarray, beta: np.ndarray, k: int, theta: float, tiny: float,
                    work: np.ndarray) -> float:
    """``|s_k|``, the last component of the unit eigenvector of ``T`` (``k x k``) for its eigenvalue
    ``theta``, by the twisted factorisation of ``T - theta I`` (Dhillon & Parlett 2004; LAPACK's
    ``dlar1v``): the pivots from the top, ``d^+``, and from the bottom, ``d^-``, meet at the index
    ``r`` where ``gamma_r = d^+_r + d^-_r - (alpha_r - theta)`` is smallest; the eigenvector is then
    ``z_r = 1`` and the two one-sided recurrences outward from ``r``, each of which decays (the
    forward recurrence alone loses the vector where it is small, as at a converged Ritz value).
    ``work``: at least ``2 k`` doubles."""
    dp, dm = work[:k], work[k:2 * k]
    d = alpha[0] - theta
    dp[0] = d if abs(d) >= tiny else -tiny
    for i in range(1, k):
        d = alpha[i] - theta - beta[i - 1] * beta[i - 1] / dp[i - 1]
        dp[i] = d if abs(d) >= tiny else -tiny
    d = alpha[k - 1] - theta
    dm[k - 1] = d if abs(d) >= tiny else -tiny
    for i in range(k - 2, -1, -1):
        d = alpha[i] - theta - beta[i] * beta[i] / dm[i + 1]
        dm[i] = d if abs(d) >= tiny else -tiny
    r, best = 0, math.inf
    for i in range(k):
        g = abs(dp[i] + dm[i] - (alpha[i] - theta))
        if g < best:
            r, best = i, g
    z, norm2 = 1.0, 1.0  # z_r = 1, then outward: z_{i} = -beta_i z_{i+1} / d^+_i above r, and below
    for i in range(r - 1, -1, -1):
        z = -beta[i] * z / dp[i]
        norm2 += z * z
    z = 1.0
    for i in range(r + 1, k):
        z = -beta[i - 1] * z / dm[i]
        norm2 += z * z
    return abs(z) / math.sqrt(norm2) if r < k - 1 else 1.0 / math.sqrt(norm2)


@_compiled
def tridiagonal_ends(alpha: np.ndarray, beta: np.ndarray, k: int, out: np.ndarray, work: np.ndarray,
                     warm: bool = False) -> None:
    r"""The extreme eigenvalues of the Lanczos matrix ``T_k`` and their residual norms, into ``out``.

    ``T_k`` is symmetric tridiagonal with diagonal ``alpha[:k]`` and off-diagonal ``beta[:k-1]``;
    ``beta[k-1]`` is the norm of the next Lanczos vector. ``out = (theta_min, r_min, theta_max,
    r_max)``, :math:`r = |\beta_k s_k|` (Parlett, *The Symmetric Eigenvalue Problem*, 13.2: an
    eigenvalue of the operator lies within ``r`` of the Ritz value ``theta``). Each end by
    bisection on the Sturm count from Gershgorin's interval (Golub & Van Loan, *Matrix
    Computations*, 4th ed., 8.4.1), ``s_k`` from the pivots' derivatives
    (:func:`_last_component`): O(k) work an end and step, where LAPACK's ``dstev`` with vectors
    costs O(k^2) and a call from Python. ``work``: at least ``2 k`` doubles. With ``warm``, ``out`` may hold
    the ends of ``T_{k-1}``, which bound those of ``T_k`` from inside (Cauchy's interlacing: the smallest
    eigenvalue of a leading block is at least the whole matrix's, its largest at most): each bisection
    starts from there where the Sturm count confirms the bracket.
    """
    lo, hi, scale = math.inf, -math.inf, 0.0
    for i in range(k):
        r = (abs(beta[i - 1]) if i > 0 else 0.0) + (abs(beta[i]) if i < k - 1 else 0.0)
        lo, hi = min(lo, alpha[i] - r), max(hi, alpha[i] + r)
        scale = max(scale, abs(alpha[i]) + r)
    tiny = 1e-300 + 1e-30 * scale * scale
    last = abs(beta[k - 1])
    width = BISECTION_RTOL * scale
    for end in range(2):  # 0: the smallest eigenvalue, 1: the largest
        a, b = lo, hi
        if warm:  # the previous end, where the Sturm count confirms it brackets this one
            if end == 0 and lo < out[0] < hi and _negative_pivots(alpha, beta, k, out[0], tiny) >= 1:
                b = out[0]
            elif end == 1 and lo < out[2] < hi and _negative_pivots(alpha, beta, k, out[2], tiny) < k:
                a = out[2]
        for _ in range(BISECTIONS):
            mid = 0.5 * (a + b)
            if b - a <= width or mid <= a or mid >= b:
                break
            below = _negative_pivots(alpha, beta, k, mid, tiny)
            if (below >= 1) if end == 0 else (below >= k):
                b = mid
            else:
                a = mid
        theta = b if end == 0 else a  # the side of the eigenvalue's bracket toward the rest of the spectrum
        out[2 * end] = theta
        out[2 * end + 1] = last * _last_component(alpha, beta, k, theta, tiny, work)


@_compiled
def lanczos_status(ab: np.ndarray, k: int, k_min: int, rtol: float, check: bool, ends: np.ndarray,
                   work: np.ndarray) -> int:
    """Whether to stop after the ``k``-th Lanczos step (rows ``ab[j] = (alpha_j, beta_j, orth_j)``;
    ``len(ab)`` is the most steps): 0 go on, 1 stop (``ends`` then holds :func:`tridiagonal_ends`),
    2 the operator is not symmetric. ``work``: at least ``2 len(ab)`` doubles.

    * With ``check``, the second step tests symmetry: ``v_0^T (A v_1) = beta_0`` to round-off for a
      symmetric ``A`` (``orth_1`` is the difference), not for random ``v_0, v_1`` otherwise.
    * Stop at an invariant subspace (``beta`` zero to round-off), at ``len(ab)`` steps, or from
      ``k_min`` steps on when the lower end's residual is at most ``rtol`` times the Ritz values'
      spread.
    """
    if check and k == 2 and abs(ab[1, 2]) > 1e-10 * (abs(ab[0, 0]) + ab[0, 1]):
        return 2
    a, b = ab[k - 1, 0], ab[k - 1, 1]
    broke = b <= 1e-13 * (abs(a) + (ab[k - 2, 1] if k > 1 else 0.0))
    if not (k >= k_min or broke or k == ab.shape[0]):
        return 0
    tridiagonal_ends(ab[:, 0], ab[:, 1], k, ends, work, k > k_min)  # (ends: T_{k-1}'s from the step before)
    if broke or k == ab.shape[0] or ends[1] <= rtol * (ends[2] - ends[0]):
        return 1
    return 0
