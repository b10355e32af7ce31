"""Particle operators as sparse matrices, built once from the neighbour pairs.

Notation: :math:`V_j` particle volumes, :math:`\\mathbf x_{ij} = \\mathbf x_i - \\mathbf x_j`,
:math:`\\mathbf s_{ij} = \\mathbf x_j - \\mathbf x_i`, :math:`W_{ij} = W(r_{ij}, h_{ij})`,
:math:`\\nabla_i W_{ij} = (W'/r)\\,\\mathbf x_{ij}`. All functions are pure; batched small
solves use numpy on stacked ``(n, m, m)`` arrays (no loops over particles).

Neumann data enter the Laplacian-form operators (CSPM, MSPH) through a known normal
derivative :math:`g_a = \\partial_a T` on the particles of a side with normal axis ``a``:
the operator row becomes ``L_i T + sum_a c_{a,i} g_{a,i}``, and
:class:`LaplacianForm` carries the coefficients ``c``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import sparse

from .kernels import Kernel
from .neighbours import Pairs

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _at_j(volume: FloatArray, pairs: Pairs) -> FloatArray | float:
    """:math:`V_j` per pair, or the common volume when all are equal."""
    v0 = float(volume[0])
    return v0 if np.all(volume == v0) else volume[pairs.j]


def _difference_matrix(pairs: Pairs, w: FloatArray) -> sparse.csr_matrix:
    """The matrix of :math:`(A f)_i = \\sum_j w_{ij}(f_j - f_i)`."""
    return pairs.matrix(w, diagonal=-pairs.row_sum(w))


def kernel_gradient_weights(pairs: Pairs, kernel: Kernel, volume: FloatArray) -> FloatArray:
    """:math:`V_j\\nabla_i W_{ij} = V_j (W'(r_{ij})/r_{ij})\\,\\mathbf x_{ij}`, shape ``(dim, m)``."""
    return pairs.xij * _kernel_gradient_scale(pairs, kernel, volume)


def _kernel_gradient_scale(pairs: Pairs, kernel: Kernel, volume: FloatArray) -> FloatArray:
    """:math:`V_j W'(r_{ij})/r_{ij}` per pair: :func:`kernel_gradient_weights` over :math:`\\mathbf x_{ij}`."""
    dim = pairs.xij.shape[0]
    f = pairs.radial(lambda r, h: kernel.dr_over_r(r, h, dim))
    f *= _at_j(volume, pairs)
    return f


def sph_gradient(pairs: Pairs, kernel: Kernel, volume: FloatArray) -> list[sparse.csr_matrix]:
    """Uncorrected SPH difference gradient, spec eq. (16) / 3.1:

    .. math::  \\langle\\partial_\\beta f\\rangle_i = \\sum_j V_j (f_j - f_i)\\,\\partial_\\beta W_{ij}.

    Returns one sparse matrix per component ``beta``.
    """
    g = kernel_gradient_weights(pairs, kernel, volume)
    return [_difference_matrix(pairs, g[b]) for b in range(g.shape[0])]


def corrected_gradient(
    pairs: Pairs,
    kernel: Kernel,
    volume: FloatArray,
    weights: str = "kgc",
    det_tol: float = 1e-8,
) -> tuple[list[sparse.csr_matrix], int]:
    """FO-SSPH corrected and locally symmetrised gradient, spec 2.2 (eqs 15-17 of [J11]):

    .. math::  A_i^{\\alpha\\beta} = \\sum_j w^\\alpha_{ij}\\,(x_j^\\beta - x_i^\\beta),\\qquad
               \\bar A_i = \\tfrac12(A_i + A_i^{\\mathsf T}),\\qquad
               \\langle\\nabla f\\rangle_i = \\bar A_i^{-1}\\sum_j (f_j - f_i)\\,\\mathbf w_{ij},

    with :math:`\\mathbf w_{ij} = V_j\\nabla_i W_{ij}` (``weights="kgc"``, kernel gradient
    correction) or :math:`\\mathbf w_{ij} = V_j(\\mathbf x_j - \\mathbf x_i)W_{ij}`
    (``weights="ssph"``, the Zhang-Batra SSPH / weighted least-squares reading). Exact for
    linear fields wherever :math:`\\bar A_i` is invertible, boundary particles included.

    Guard: where :math:`|\\det\\bar A_i| < \\mathrm{det\\_tol}\\,(\\mathrm{tr}\\bar A_i/d)^d`
    the particle falls back to the uncorrected SPH gradient.

    With numba (``dim <= 3``) the moment matrices, their inverses and the matrices' CSR data are
    computed per particle on all cores (:func:`_compiled_gradient`), without the stacked
    ``(n, d, d)`` arrays and per-component bincounts of the numpy path, which is the fallback and
    the reference (same structure, same fallbacks, entries within round-off).

    Returns
    -------
    (G, fallbacks)
        One sparse matrix per component, and the number of fallback particles.
    """
    if weights not in ("kgc", "ssph"):
        raise ValueError(f"gradient weights {weights!r} are not one of 'kgc', 'ssph'")
    kernels = _compiled_gradient()
    if kernels is not None and 1 <= pairs.xij.shape[0] <= 3:
        return _corrected_gradient_compiled(pairs, kernel, volume, weights, det_tol, kernels)
    return _corrected_gradient_numpy(pairs, kernel, volume, weights, det_tol)


def _corrected_gradient_numpy(
    pairs: Pairs, kernel: Kernel, volume: FloatArray, weights: str, det_tol: float
) -> tuple[list[sparse.csr_matrix], int]:
    """:func:`corrected_gradient` on stacked numpy arrays: the fallback without numba, and the
    reference of the compiled path (:func:`_compiled_gradient`)."""
    dim, n = pairs.xij.shape[0], pairs.n
    if weights == "kgc":
        w = kernel_gradient_weights(pairs, kernel, volume)
    else:
        w = -pairs.xij * (_at_j(volume, pairs) * pairs.radial(lambda r, h: kernel.value(r, h, dim)))
    A = np.empty((n, dim, dim))
    for a in range(dim):
        for b in range(a, dim):
            A[:, a, b] = -np.bincount(pairs.i, weights=w[a] * pairs.xij[b], minlength=n)
            if b > a:
                A[:, b, a] = -np.bincount(pairs.i, weights=w[b] * pairs.xij[a], minlength=n)
    A = 0.5 * (A + np.swapaxes(A, 1, 2))
    scale = np.trace(A, axis1=1, axis2=2) / dim
    det = np.linalg.det(A)
    bad = ~(np.abs(det) > det_tol * np.abs(scale) ** dim) | ~np.isfinite(det)
    Ainv = np.empty_like(A)
    Ainv[~bad] = np.linalg.inv(A[~bad])
    Ainv[bad] = np.eye(dim)
    if bad.any() and weights != "kgc":
        w_sph = kernel_gradient_weights(pairs, kernel, volume)
        on_bad = bad[pairs.i]
        w = np.where(on_bad[None, :], w_sph, w)
    G = []
    for b in range(dim):
        c = Ainv[:, b, 0][pairs.i] * w[0]
        for a in range(1, dim):
            c += Ainv[:, b, a][pairs.i] * w[a]
        G.append(_difference_matrix(pairs, c))
    return G, int(bad.sum())


def split_laplacian(
    G: list[sparse.csr_matrix], flux_rows: list[BoolArray] | None = None
) -> sparse.csr_matrix:
    """The two-pass (split) Laplacian :math:`\\sum_\\beta G_\\beta P_\\beta G_\\beta` (spec 2.3).

    :math:`P_\\beta` zeroes the rows ``flux_rows[beta]`` of the intermediate flux
    :math:`q_\\beta = G_\\beta T`: there the normal flux is prescribed (Neumann), and its
    value enters through the affine part instead.

    With numba, gradients on one CSR pattern are multiplied by a compiled kernel on all
    cores (:func:`_compiled`); otherwise by scipy's sparse product.
    """
    kernels = _compiled()
    G = [sparse.csr_matrix(Gb) for Gb in G]
    A = G[0]
    if kernels is not None and all(
        Gb.nnz == A.nnz and np.array_equal(Gb.indptr, A.indptr) and np.array_equal(Gb.indices, A.indices) for Gb in G[1:]
    ):
        keep = np.ones((len(G), A.shape[0]))
        if flux_rows is not None:
            for b in range(len(G)):
                keep[b, flux_rows[b]] = 0.0
        return _split_laplacian_compiled(G, keep, kernels)
    right = []
    for b, Gb in enumerate(G):
        Gb = sparse.csr_matrix(Gb, copy=True)
        if flux_rows is not None and flux_rows[b].any():
            Gb.data *= np.repeat((~flux_rows[b]).astype(float), np.diff(Gb.indptr))
        Gb.eliminate_zeros()  # exact zeros (lattice pairs with no offset along b) would cost flops
        right.append(Gb)
    # one sparse product [G_1 ... G_d] [P_1 G_1; ...; P_d G_d] instead of d products and a sum
    return sparse.csr_matrix(_hstack(G) @ _vstack(right))


def _vstack(mats: list[sparse.csr_matrix]) -> sparse.csr_matrix:
    """Stack CSR matrices vertically by concatenating their arrays."""
    mats = [sparse.csr_matrix(M) for M in mats]
    offsets = np.cumsum([0] + [M.nnz for M in mats])
    indptr = np.concatenate([mats[0].indptr[:1]] + [M.indptr[1:] + o for M, o in zip(mats, offsets)])
    data = np.concatenate([M.data for M in mats])
    indices = np.concatenate([M.indices for M in mats])
    return sparse.csr_matrix((data, indices, indptr), shape=(sum(M.shape[0] for M in mats), mats[0].shape[1]))


def _hstack(mats: list[sparse.csr_matrix]) -> sparse.csr_matrix:
    """Stack CSR matrices horizontally. When they share one sparsity pattern (the gradient
    components on the same pairs), row ``r`` of the result interleaves their entries, so the
    arrays are a plain ``np.stack(..., axis=1).ravel()`` (CSR needs no column order)."""
    mats = [sparse.csr_matrix(M) for M in mats]
    A, d = mats[0], len(mats)
    same = all(M.nnz == A.nnz and np.array_equal(M.indptr, A.indptr) and np.array_equal(M.indices, A.indices)
               for M in mats[1:])
    if not same:
        return sparse.hstack(mats, format="csr")
    n_col = A.shape[1]
    data = np.stack([M.data for M in mats], axis=1).ravel()
    indices = np.stack([A.indices + k * n_col for k in range(d)], axis=1).ravel()
    indptr = d * A.indptr.astype(np.int64 if d * A.nnz >= 2**31 - 1 else A.indptr.dtype)
    return sparse.csr_matrix((data, indices, indptr), shape=(A.shape[0], d * n_col))


def brookshaw_weights(pairs: Pairs, kernel: Kernel, volume: FloatArray, eta: float = 0.1) -> FloatArray:
    """Pair weights of the Brookshaw / Cleary-Monaghan Laplacian (spec 3.1, source 5):

    .. math::  \\omega_{ij} = -V_j\\,\\frac{\\mathbf x_{ij}\\cdot\\nabla_iW_{ij}}{r_{ij}^2 + \\eta^2 h_{ij}^2}
               = -V_j\\,\\frac{r_{ij}W'(r_{ij})}{r_{ij}^2 + \\eta^2 h_{ij}^2} \\ge 0,

    so that :math:`\\rho_i c_i\\dot T_i = \\sum_j \\frac{4k_ik_j}{k_i+k_j}\\,\\omega_{ij}(T_j - T_i)`
    (prefactor :math:`2k` for constant ``k``).
    """
    dim = pairs.xij.shape[0]
    return -_at_j(volume, pairs) * pairs.radial(lambda r, h: r * kernel.dr(r, h, dim) / (r**2 + (eta * h) ** 2))


def brookshaw_laplacian(pairs: Pairs, kernel: Kernel, volume: FloatArray, eta: float = 0.1) -> sparse.csr_matrix:
    """:math:`(L f)_i = \\sum_j 2\\omega_{ij}(f_j - f_i)`, the Brookshaw Laplacian with unit ``k``."""
    return _difference_matrix(pairs, 2.0 * brookshaw_weights(pairs, kernel, volume, eta))


@dataclass(frozen=True, eq=False)
class LaplacianForm:
    """A Laplacian-form discretisation with its gradient, and how Neumann data enter.

    ``lap @ f + sum_a lap_g[a] * g[a]`` approximates :math:`\\Delta f` and
    ``grad[b] @ f + sum_a grad_g[a][b] * g[a]`` approximates :math:`\\partial_b f`, where
    ``g[a]`` is the prescribed normal derivative :math:`\\partial_a f` on the Neumann
    particles of axis ``a`` (zero elsewhere).
    """

    lap: sparse.csr_matrix
    grad: list[sparse.csr_matrix]
    lap_g: list[FloatArray]
    grad_g: list[list[FloatArray]]
    fallbacks: int = 0
    info: dict = field(default_factory=dict)


def _second_derivatives(pairs: Pairs, kernel: Kernel, dim: int) -> tuple[FloatArray, FloatArray]:
    """``(W'/r, W'' - W'/r)`` per pair, for
    :math:`\\partial_\\alpha\\partial_\\beta W = (W'' - W'/r)\\,s_\\alpha s_\\beta/r^2 + (W'/r)\\delta_{\\alpha\\beta}`."""
    f1 = pairs.radial(lambda r, h: kernel.dr_over_r(r, h, dim))
    f2 = pairs.radial(lambda r, h: kernel.dr2(r, h, dim)) - f1
    return f1, f2


def cspm_operators(
    pairs: Pairs,
    kernel: Kernel,
    volume: FloatArray,
    neumann_rows: list[BoolArray],
    den_tol: float = 1e-8,
) -> LaplacianForm:
    """CSPM (Chen, Beraun & Carney 1999), spec 3.2, per axis with off-diagonal terms dropped:

    .. math::
        f_{,\\alpha i} &= \\frac{\\sum_j (f_j - f_i) W_{ij,\\alpha} V_j}{\\sum_j s^\\alpha_{ij} W_{ij,\\alpha} V_j},\\\\
        f_{,\\alpha\\alpha i} &= \\Big[\\sum_j (f_j - f_i) W_{ij,\\alpha\\alpha} V_j
                                 - f_{,\\alpha i}\\sum_j s^\\alpha_{ij} W_{ij,\\alpha\\alpha} V_j\\Big]
                                 \\Big/ \\tfrac12\\sum_j (s^\\alpha_{ij})^2 W_{ij,\\alpha\\alpha} V_j,

    derivatives of :math:`W` taken in :math:`\\mathbf s_{ij} = \\mathbf x_j - \\mathbf x_i`.
    On a Neumann particle of axis ``a`` the prescribed :math:`g_a` replaces
    :math:`f_{,a i}`. Where a denominator is tiny (``|D| < den_tol`` times its typical
    size) the particle falls back to the Brookshaw row, and the event is counted.
    """
    dim, n = pairs.xij.shape[0], pairs.n
    s = -pairs.xij
    Vj = volume[pairs.j]
    f1, f2 = _second_derivatives(pairs, kernel, dim)
    r2 = np.where(pairs.r > 0, pairs.r**2, 1.0)
    lap = None
    grad: list[sparse.csr_matrix] = []
    lap_g: list[FloatArray] = []
    grad_g: list[list[FloatArray]] = []
    bad = np.zeros(n, dtype=bool)
    for a in range(dim):
        Wa = f1 * s[a]
        Waa = f2 * s[a] ** 2 / r2 + f1
        D1 = np.bincount(pairs.i, weights=Vj * s[a] * Wa, minlength=n)
        E = np.bincount(pairs.i, weights=Vj * s[a] * Waa, minlength=n)
        D2 = 0.5 * np.bincount(pairs.i, weights=Vj * s[a] ** 2 * Waa, minlength=n)
        for D in (D1, D2):
            typical = np.median(np.abs(D))
            bad |= ~(np.abs(D) > den_tol * typical)
        D1s = np.where(bad, 1.0, D1)
        D2s = np.where(bad, 1.0, D2)
        C = _difference_matrix(pairs, Vj * Wa / D1s[pairs.i])
        known = neumann_rows[a]
        Ck = sparse.diags((~known).astype(float)) @ C  # f_{,a} replaced by g_a on Neumann rows
        S = _difference_matrix(pairs, Vj * Waa / D2s[pairs.i])
        La = S - sparse.diags(E / D2s) @ Ck
        lap = La if lap is None else lap + La
        grad.append(sparse.csr_matrix(Ck))
        lap_g.append(np.where(known, -E / D2s, 0.0))
        grad_g.append([np.where(known, 1.0, 0.0) if b == a else np.zeros(n) for b in range(dim)])
    lap = sparse.csr_matrix(lap)
    if bad.any():
        B = brookshaw_laplacian(pairs, kernel, volume)
        keep = sparse.diags((~bad).astype(float))
        lap = sparse.csr_matrix(keep @ lap + sparse.diags(bad.astype(float)) @ B)
        for a in range(dim):
            lap_g[a] = np.where(bad, 0.0, lap_g[a])
    return LaplacianForm(lap=lap, grad=grad, lap_g=lap_g, grad_g=grad_g, fallbacks=int(bad.sum()))


def _msph_basis(s: FloatArray) -> list[FloatArray]:
    """Taylor monomials :math:`P_m(\\mathbf s)`: 1, :math:`s_\\alpha`, :math:`s_\\alpha^2/2`, :math:`s_\\alpha s_\\beta` (α<β)."""
    dim = s.shape[0]
    P = [np.ones(s.shape[1])] + [s[a] for a in range(dim)] + [0.5 * s[a] ** 2 for a in range(dim)]
    P += [s[a] * s[b] for a in range(dim) for b in range(a + 1, dim)]
    return P


def _msph_tests(s: FloatArray, W: FloatArray, f1: FloatArray, f2: FloatArray, r2: FloatArray) -> list[FloatArray]:
    """Test functions :math:`\\psi_k`: W, :math:`W_{,\\alpha}`, :math:`W_{,\\alpha\\alpha}`, :math:`W_{,\\alpha\\beta}` (α<β)."""
    dim = s.shape[0]
    psi = [W] + [f1 * s[a] for a in range(dim)] + [f2 * s[a] ** 2 / r2 + f1 for a in range(dim)]
    psi += [f2 * s[a] * s[b] / r2 for a in range(dim) for b in range(a + 1, dim)]
    return psi


def msph_operators(
    pairs: Pairs,
    kernel: Kernel,
    volume: FloatArray,
    neumann_rows: list[BoolArray],
) -> LaplacianForm:
    """MSPH (Zhang & Batra 2004), spec 3.3: the second-order Taylor system

    .. math::  \\sum_j V_j f_j \\psi_k(\\mathbf s_{ij}) = \\sum_m M_{i,km} Q_{i,m},\\qquad
               M_{i,km} = \\sum_j V_j \\psi_k(\\mathbf s_{ij}) P_m(\\mathbf s_{ij}),

    :math:`Q = [f, f_{,\\alpha}, f_{,\\alpha\\alpha}, f_{,\\alpha\\beta}]`, the sums including
    :math:`j = i`; :math:`\\Delta f_i = \\sum_\\alpha Q_{i,\\alpha\\alpha}`. Exact for quadratics.
    On a Neumann particle of axis ``a`` the equation of :math:`\\psi = W_{,a}` is replaced by
    :math:`Q_a = g_a` (the prescribed normal derivative). ``pairs`` must include the
    self pairs (``find_pairs(..., include_self=True)``).
    """
    dim = pairs.xij.shape[0]
    s = -pairs.xij
    W = pairs.radial(lambda r, h: kernel.value(r, h, dim))
    f1, f2 = _second_derivatives(pairs, kernel, dim)
    r2 = np.where(pairs.r > 0, pairs.r**2, 1.0)
    return _taylor_form(pairs, _msph_basis(s), _msph_tests(s, W, f1, f2, r2), volume, neumann_rows, difference=False)


def taylor_moments(pairs: Pairs, P: list[FloatArray], psi: list[FloatArray], volume: FloatArray) -> FloatArray:
    """The moment matrices :math:`M_{i,kq} = \\sum_j V_j \\psi_k(\\mathbf s_{ij}) P_q(\\mathbf s_{ij})` of the
    per-particle Taylor systems, shape ``(n, m, m)`` (``P`` the monomials, ``psi`` the test functions per pair)."""
    n, m, Vj = pairs.n, len(P), volume[pairs.j]
    M = np.empty((n, m, m))
    for k in range(m):
        for q in range(m):
            M[:, k, q] = np.bincount(pairs.i, weights=Vj * psi[k] * P[q], minlength=n)
    return M


def solve_taylor(pairs: Pairs, M: FloatArray, replaced: BoolArray, psi: list[FloatArray], volume: FloatArray,
                 difference: bool) -> tuple[list[sparse.csr_matrix], FloatArray, int]:
    """Solve every particle's Taylor system :math:`M_i Q_i = b_i` for the Laplacian and the gradient.

    ``M`` from :func:`taylor_moments`, some of its rows already replaced by a boundary constraint
    (``replaced``, shape ``(n, m)``: those rows carry the prescribed datum, not the pair sums).
    ``difference=False``: ``Q = [f, f_{,a}, f_{,aa}, f_{,ab}]``; ``True``: no constant. Returns the
    operators ``[Lap, d/dx_1, ..., d/dx_d]`` (pair weights :math:`w^c_{ij} = V_j\\sum_k X_{i,kc}\\psi_k(\\mathbf s_{ij})`,
    ``k`` over the rows not replaced), the solutions ``X`` (shape ``(n, m, d + 1)``; the coefficient of a
    replaced row's datum is ``X[i, row, c]``) and the number of particles whose system was singular
    (too few neighbours: the minimum-norm solution there only).
    """
    dim, n, m = pairs.xij.shape[0], pairs.n, M.shape[1]
    off = 0 if difference else 1  # index of f_{,1} in Q
    Vj = volume[pairs.j]
    # selectors: the Laplacian (sum of the f_aa unknowns) and each gradient component
    sel = np.zeros((m, dim + 1))
    sel[off + dim : off + 2 * dim, 0] = 1.0
    for b in range(dim):
        sel[off + b, 1 + b] = 1.0
    MT = np.swapaxes(M, 1, 2)
    fallbacks = 0
    try:
        X = np.linalg.solve(MT, np.broadcast_to(sel, (n, m, dim + 1)))
    except np.linalg.LinAlgError:  # too few neighbours somewhere: the minimum-norm solution there only
        bad = np.linalg.matrix_rank(MT) < m
        X = np.empty((n, m, dim + 1))
        X[~bad] = np.linalg.solve(MT[~bad], np.broadcast_to(sel, (int((~bad).sum()), m, dim + 1)))
        X[bad] = np.linalg.pinv(MT[bad]) @ sel
        fallbacks = int(bad.sum())
    keep = ~replaced
    mats = []
    for c in range(dim + 1):
        Xc = X[:, :, c] * keep
        w = np.zeros(pairs.i.size)
        for k in range(m):
            w += Xc[:, k][pairs.i] * psi[k]
        mats.append(_difference_matrix(pairs, Vj * w) if difference else pairs.matrix(Vj * w))
    return mats, X, fallbacks


def _taylor_form(
    pairs: Pairs,
    P: list[FloatArray],
    psi: list[FloatArray],
    volume: FloatArray,
    neumann_rows: list[BoolArray],
    difference: bool,
) -> LaplacianForm:
    """Solve the per-particle Taylor system :math:`\\sum_j V_j \\psi_k(\\mathbf s_{ij})\\,[f_j\\ \\text{or}\\ f_j - f_i]
    = \\sum_m M_{i,km} Q_{i,m}` for the Laplacian and gradient rows (:func:`solve_taylor`).

    ``P`` are the monomials, ``psi`` the test functions per pair. ``difference=False``: ``P[0] = 1``
    and ``Q = [f, f_{,a}, f_{,aa}, f_{,ab}]`` (self pairs in ``pairs``); ``difference=True``: no
    constant, ``Q = [f_{,a}, f_{,aa}, f_{,ab}]`` against :math:`f_j - f_i`. On a Neumann particle of
    axis ``a`` the equation of :math:`Q_a` becomes :math:`Q_a = g_a`.
    """
    dim, n = pairs.xij.shape[0], pairs.n
    off = 0 if difference else 1  # index of f_{,1} in Q
    M = taylor_moments(pairs, P, psi, volume)
    replaced = np.zeros((n, len(P)), dtype=bool)  # rows of M replaced by Q_a = g_a
    for a in range(dim):
        rows = neumann_rows[a]
        replaced[rows, off + a] = True
        M[rows, off + a, :] = 0.0
        M[rows, off + a, off + a] = 1.0
    ops, X, fallbacks = solve_taylor(pairs, M, replaced, psi, volume, difference)
    lap_g = [np.where(neumann_rows[a], X[:, off + a, 0], 0.0) for a in range(dim)]
    grad_g = [[np.where(neumann_rows[a], X[:, off + a, 1 + b], 0.0) for b in range(dim)] for a in range(dim)]
    return LaplacianForm(lap=ops[0], grad=ops[1:], lap_g=lap_g, grad_g=grad_g, fallbacks=fallbacks)


TAYLOR_BASES: tuple[str, ...] = ("full", "difference")


def ssph_operators(
    pairs: Pairs,
    kernel: Kernel,
    volume: FloatArray,
    neumann_rows: list[BoolArray],
    basis: str = "full",
) -> LaplacianForm:
    """Second-order symmetric SPH (SSPH, Zhang & Batra, Comput Mech 43:321 (2009)), the operator of SO-SSPH
    (Song, Xing, Hou & Lu, Processes 6:215 (2018)): the second-order Taylor series of :math:`f_j` about
    :math:`\\mathbf x_i` multiplied by :math:`W_{ij} P_k(\\mathbf s_{ij}) V_j` and summed,

    .. math::  \\sum_j V_j W_{ij} P_k(\\mathbf s_{ij})\\, f_j = \\sum_m K_{i,km} Q_{i,m},\\qquad
               K_{i,km} = \\sum_j V_j W_{ij} P_k(\\mathbf s_{ij}) P_m(\\mathbf s_{ij}),

    a symmetric (positive definite) moment matrix :math:`K_i`, kernel values only (no kernel
    derivatives); :math:`\\Delta f_i = \\sum_\\alpha Q_{i,\\alpha\\alpha}`, exact for quadratics on any
    particle set with an invertible :math:`K_i`. It is the weighted least-squares fit of a quadratic to
    the neighbours with weights :math:`V_jW_{ij}`.

    ``basis="full"`` (Zhang-Batra): :math:`P = [1, s_\\alpha, s_\\alpha^2/2, s_\\alpha s_\\beta]` and
    :math:`f_j`, the sums including :math:`j = i` (``pairs`` with self pairs). ``basis="difference"``
    [A]: no constant, :math:`f_j - f_i` on the left, so :math:`f_i` itself is kept (interpolated) and
    the rows are differences. Neumann data as in MSPH: on a Neumann particle of axis ``a`` the
    equation of :math:`Q_a` is replaced by :math:`Q_a = g_a`.
    """
    P, psi = ssph_basis(pairs, kernel, basis)
    if basis == "full" and pairs.n_self != pairs.n:
        raise ValueError("basis='full' needs the self pairs (find_pairs(..., include_self=True))")
    return _taylor_form(pairs, P, psi, volume, neumann_rows, difference=basis == "difference")


def ssph_basis(pairs: Pairs, kernel: Kernel, basis: str = "full") -> tuple[list[FloatArray], list[FloatArray]]:
    """The monomials :math:`P_m(\\mathbf s_{ij})` and test functions :math:`W_{ij}P_k(\\mathbf s_{ij})` of
    :func:`ssph_operators` per pair (``basis`` ``"full"`` with the constant, ``"difference"`` without)."""
    if basis not in TAYLOR_BASES:
        raise ValueError(f"basis {basis!r} is not one of {', '.join(TAYLOR_BASES)}")
    dim = pairs.xij.shape[0]
    W = pairs.radial(lambda r, h: kernel.value(r, h, dim))
    P = _msph_basis(-pairs.xij)
    if basis == "difference":
        P = P[1:]  # a self pair (s = 0) adds nothing to these sums
    return P, [W * p for p in P]


def consistent_laplacian(
    pairs: Pairs,
    kernel: Kernel,
    volume: FloatArray,
    G: list[sparse.csr_matrix],
    neumann_rows: list[BoolArray],
    G_g: list[list[FloatArray]] | None = None,
) -> LaplacianForm:
    """A consistent one-pass Laplacian with a gradient correction, after Fatehi & Manzari, Comput Math
    Appl 61:482 (2011), the family Korzilius, Schilders & Anthonissen, JAMP 5:168 (2017) survey:

    .. math::  \\langle\\Delta f\\rangle_i = \\sum_j \\beta_{ij}\\,\\big(f_j - f_i
               - \\mathbf s_{ij}\\cdot\\langle\\nabla f\\rangle_i\\big),

    .. math::  \\beta_{ij} = 2V_j\\,\\frac{-W'_{ij}}{r_{ij}}\\,\\mathbf e_{ij}^{\\mathsf T}B_i\\mathbf e_{ij},

    with :math:`\\mathbf e_{ij} = \\mathbf s_{ij}/r_{ij}`, :math:`\\langle\\nabla f\\rangle_i = (G f)_i` the
    given gradient, and the symmetric :math:`B_i` solving the :math:`d(d+1)/2` equations
    :math:`\\sum_j V_j (-W'_{ij}/r_{ij})(\\mathbf e^{\\mathsf T}B_i\\mathbf e)\\,\\mathbf s\\mathbf s^{\\mathsf T} = I`, so
    that the row is exact for quadratics whenever the gradient is. The bracket vanishes for a linear
    field: the stencil needs no symmetric neighbourhood, and its difference part
    :math:`\\sum_j\\beta_{ij}(f_j - f_i)` has positive weights where :math:`B_i` is near isotropic
    (the Brookshaw form), which is what keeps it stable where the two-pass :math:`\\sum_\\beta G_\\beta G_\\beta`
    is not (see :mod:`.stability`).

    Consistency: with the first-order corrected gradient of FO-SSPH the gradient's O(h) error on a
    quadratic meets :math:`\\mathbf c_i = \\sum_j\\beta_{ij}\\mathbf s_{ij} = O(\\gamma/h)` on irregular
    particles: the truncation error is :math:`O(\\gamma^2)`, it does not vanish (second order on
    regular sets, where :math:`\\mathbf c_i = 0` inside; measured on the decaying sine mode, median of
    3 seeds: order 0.0 in 1D at jitter 0.5, 0.8 in 2D at 0.25 over N = 11-81, its pairwise orders
    falling to 0.4). With a second-order gradient (:func:`ssph_operators`' ``grad``, ``grad_g``) it is
    O(h), and the solution converges at second order (measured 2.0-2.1 in 1D and 2D, jitter 0.25
    and 0.5): that is the stabilisation offered to FO-SSPH.

    Neumann data: the gradient is ``G[b] @ f + sum_a G_g[a][b] * g[a]`` with ``g[a]`` the prescribed
    normal derivative on the Neumann particles of axis ``a`` (the convention of :class:`LaplacianForm`,
    e.g. ``ssph_operators(...).grad, .grad_g``); without ``G_g`` (a gradient of ``f`` alone, FO-SSPH's)
    the prescribed :math:`g_a` replaces :math:`\\langle\\partial_a f\\rangle_i` there, as in CSPM.
    Then ``lap_g[a] = -sum_b c_b G_g[a][b]``.
    """
    dim, n = pairs.xij.shape[0], pairs.n
    s = -pairs.xij
    f1 = -pairs.radial(lambda r, h: kernel.dr_over_r(r, h, dim))  # -W'/r >= 0
    Vj = _at_j(volume, pairs)
    r2 = np.where(pairs.r > 0, pairs.r**2, 1.0)
    comps = [(a, b) for a in range(dim) for b in range(a, dim)]
    E = [s[a] * s[b] / r2 * (1.0 if a == b else 2.0) for a, b in comps]  # e^T B e = sum_q B_q E_q
    m = len(comps)
    M = np.empty((n, m, m))
    for p, (a, b) in enumerate(comps):
        for q in range(m):
            M[:, p, q] = np.bincount(pairs.i, weights=Vj * f1 * E[q] * s[a] * s[b], minlength=n)
    rhs = np.array([1.0 if a == b else 0.0 for a, b in comps])
    det = np.linalg.det(M)
    bad = ~(np.abs(det) > 1e-12 * np.abs(np.trace(M, axis1=1, axis2=2) / m) ** m)
    M[bad] = np.eye(m)
    B = np.linalg.solve(M, np.broadcast_to(rhs, (n, m))[..., None])[..., 0]
    B[bad] = 0.0
    beta = 2.0 * Vj * f1 * sum(B[:, q][pairs.i] * E[q] for q in range(m))
    lap = _difference_matrix(pairs, beta)
    c = [np.bincount(pairs.i, weights=beta * s[a], minlength=n) for a in range(dim)]
    if G_g is None:  # g_a replaces component a on the Neumann rows of axis a
        grad = [sparse.csr_matrix(sparse.diags((~neumann_rows[a]).astype(float)) @ G[a]) for a in range(dim)]
        grad_g = [[np.where(neumann_rows[a], 1.0, 0.0) if b == a else np.zeros(n) for b in range(dim)] for a in range(dim)]
    else:
        grad, grad_g = [sparse.csr_matrix(Gb) for Gb in G], [[np.asarray(v, dtype=float) for v in row] for row in G_g]
    for b in range(dim):
        lap = lap - sparse.diags(c[b]) @ grad[b]
    lap_g = [-sum((c[b] * grad_g[a][b] for b in range(dim)), np.zeros(n)) for a in range(dim)]
    lap = sparse.csr_matrix(lap)
    if bad.any():
        Bk = brookshaw_laplacian(pairs, kernel, volume)
        lap = sparse.csr_matrix(sparse.diags((~bad).astype(float)) @ lap + sparse.diags(bad.astype(float)) @ Bk)
        lap_g = [np.where(bad, 0.0, g) for g in lap_g]
    return LaplacianForm(lap=lap, grad=grad, lap_g=lap_g, grad_g=grad_g, fallbacks=int(bad.sum()))


def adjoint_split_laplacian(
    G: list[sparse.csr_matrix], volume: FloatArray, flux_rows: list[BoolArray] | None = None
) -> sparse.csr_matrix:
    """The split with pass 2 the negative adjoint of pass 1 in the volume inner product:
    :math:`L = -V^{-1}\\sum_\\beta G_\\beta^{\\mathsf T} V P_\\beta G_\\beta`.

    :math:`V^{1/2} L V^{-1/2}` is symmetric negative semi-definite, so the eigenvalues are real and
    :math:`\\le 0` on any particle set (stable by construction), but :math:`-G^{\\mathsf T}` is not a
    consistent divergence where :math:`G` is not antisymmetric (boundaries, irregular particles):
    its column sums do not vanish. Measured on ``decay-2d``: order 0.85 on regular particles, 0.3 on
    jitter 0.25; kept as the negative result it is (see :mod:`.stability`), not offered to a solver.
    """
    Vd, Vi = sparse.diags(volume), sparse.diags(1.0 / volume)
    total = None
    for b, Gb in enumerate(G):
        right = Gb if flux_rows is None else sparse.diags((~flux_rows[b]).astype(float)) @ Gb
        term = Gb.T @ Vd @ right
        total = term if total is None else total + term
    return sparse.csr_matrix(-(Vi @ total))


# -- compiled assembly (numba) ----------------------------------------------------------------
# The split Laplacian is a sparse triple product; scipy's is one thread and needs the factors
# stacked first. The kernels below form sum_b G_b P_b G_b straight from the gradients' shared
# CSR pattern, over row blocks on all cores (a symbolic pass for the row lengths, then the
# numeric one), with scipy's structure: left factor with its explicit zeros, right factor
# without them, sums that are exactly zero dropped. The products of one right entry are summed
# over b before they are accumulated, so entries agree with scipy's to round-off (and a sum
# that is round-off in one order may be an exact zero, dropped, in the other). The
# gradients' data arrays come as a tuple (``data[b]``), not stacked: no copy of them.
@functools.cache
def _compiled():
    """The numba kernels of the assembly, or None without numba (then scipy is used)."""
    try:
        import numba
        from numba import prange
    except ImportError:  # pragma: no cover - numba is a dependency, scipy is the fallback
        return None

    @numba.njit(parallel=True, cache=True, nogil=True)
    def right_live(indptr, data, keep, live):  # pragma: no cover - compiled
        """Whether entry ``e`` (row ``k``) is a non-zero of some right factor P_b G_b."""
        dim = len(data)
        for k in prange(indptr.size - 1):
            for e in range(indptr[k], indptr[k + 1]):
                z = False
                for b in range(dim):
                    z = z or (data[b][e] != 0.0 and keep[b, k] != 0.0)
                live[e] = z
        return live

    @numba.njit(parallel=True, cache=True, nogil=True)
    def gpg_count(indptr, indices, live, n, nblocks, marks):  # pragma: no cover - compiled
        """Structural row lengths of G P G (``live``: the right factor's non-zeros)."""
        count = np.zeros(n, dtype=np.int64)
        size = (n + nblocks - 1) // nblocks
        for blk in prange(nblocks):
            mark = marks[numba.get_thread_id()]
            for i in range(blk * size, min(n, (blk + 1) * size)):
                c = 0
                for e1 in range(indptr[i], indptr[i + 1]):
                    k = indices[e1]
                    for e2 in range(indptr[k], indptr[k + 1]):
                        if live[e2]:
                            j = indices[e2]
                            if mark[j] != i:
                                mark[j] = i
                                c += 1
                count[i] = c
        return count

    @numba.njit(parallel=True, cache=True, nogil=True)
    def gpg_fill(indptr, indices, data, keep, live, start, n, nblocks, marks, accs, out_idx, out_val, nz):  # pragma: no cover
        """Row ``i`` of sum_b G_b P_b G_b into ``out_*[start[i]:]``; ``nz[i]``: its non-zeros."""
        dim = len(data)
        size = (n + nblocks - 1) // nblocks
        for blk in prange(nblocks):
            tid = numba.get_thread_id()
            mark, acc = marks[tid], accs[tid]
            g = np.empty(dim)
            for i in range(blk * size, min(n, (blk + 1) * size)):
                s0 = start[i]
                c = s0
                for e1 in range(indptr[i], indptr[i + 1]):
                    k = indices[e1]
                    for b in range(dim):
                        g[b] = data[b][e1] * keep[b, k]
                    for e2 in range(indptr[k], indptr[k + 1]):
                        if live[e2]:
                            j = indices[e2]
                            if mark[j] != i:
                                mark[j] = i
                                acc[j] = 0.0
                                out_idx[c] = j
                                c += 1
                            t = g[0] * data[0][e2]
                            for b in range(1, dim):
                                t += g[b] * data[b][e2]
                            acc[j] += t
                m = s0
                for e in range(s0, c):  # drop exact zeros, as scipy does
                    j = out_idx[e]
                    if acc[j] != 0.0:
                        out_idx[m] = j
                        out_val[m] = acc[j]
                        m += 1
                nz[i] = m - s0
        return nz

    @numba.njit(parallel=True, cache=True, nogil=True)
    def compact(start, nz, indptr, src_idx, src_val, dst_idx, dst_val):  # pragma: no cover - compiled
        """Copy row ``i`` from ``start[i]`` to ``indptr[i]``."""
        for i in prange(nz.size):
            s, d = start[i], indptr[i]
            for e in range(nz[i]):
                dst_idx[d + e] = src_idx[s + e]
                dst_val[d + e] = src_val[s + e]

    @numba.njit(cache=True, nogil=True)
    def compact_in_place(start, nz, indptr, idx, val):  # pragma: no cover - compiled
        """:func:`compact` onto the same arrays, in row order on one thread (a row's new place is at or
        before its old one, and after every earlier row's old place: each row is read before it is
        overwritten)."""
        for i in range(nz.size):
            s, d = start[i], indptr[i]
            for e in range(nz[i]):
                idx[d + e] = idx[s + e]
                val[d + e] = val[s + e]

    return (right_live, gpg_count, gpg_fill, compact, lambda: numba.config.NUMBA_NUM_THREADS, numba.parallel_chunksize,
            compact_in_place)


def _split_laplacian_compiled(G: list[sparse.csr_matrix], keep: FloatArray, kernels) -> sparse.csr_matrix:
    """sum_b G_b diag(keep_b) G_b for gradients on one CSR pattern (see :func:`_compiled`)."""
    right_live, gpg_count, gpg_fill, compact, threads, parallel_chunksize, compact_in_place = kernels
    A = G[0]
    n = A.shape[0]
    indptr, indices = A.indptr, A.indices
    data = tuple(np.ascontiguousarray(Gb.data, dtype=np.float64) for Gb in G)  # not stacked: no copy
    nblocks = max(1, min(n, 64 * threads()))  # many small blocks, handed out one at a time (load balance)
    marks = np.full((threads(), n), -1, dtype=np.int32)  # per thread: row that last saw column j
    with parallel_chunksize(1):
        live = right_live(indptr, data, keep, np.empty(indices.size, dtype=np.bool_))
        count = gpg_count(indptr, indices, live, n, nblocks, marks)
        start = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(count, out=start[1:])
        buf_idx = np.empty(int(start[-1]), dtype=np.int32 if n < 2**31 - 1 else np.int64)
        buf_val = np.empty(int(start[-1]))
        marks.fill(-1)
        accs = np.empty((threads(), n))
        nz = gpg_fill(indptr, indices, data, keep, live, start, n, nblocks, marks, accs, buf_idx, buf_val,
                      np.empty(n, dtype=np.int64))
    total = int(nz.sum())
    itype = np.int32 if total < 2**31 - 1 and n < 2**31 - 1 else np.int64
    out_ptr = np.zeros(n + 1, dtype=itype)
    np.cumsum(nz, out=out_ptr[1:])
    if total == start[-1]:
        out_idx, out_val = buf_idx.astype(itype, copy=False), buf_val
    elif buf_idx.dtype == itype:  # in place (each row moves towards the front): no second copy of the product
        compact_in_place(start, nz, out_ptr, buf_idx, buf_val)
        out_idx, out_val = buf_idx[:total], buf_val[:total]
    else:
        out_idx, out_val = np.empty(total, dtype=itype), np.empty(total)
        compact(start, nz, out_ptr, buf_idx, buf_val, out_idx, out_val)
    return sparse.csr_matrix((out_val, out_idx, out_ptr), shape=(n, n))


# The corrected gradient (FO-SSPH) straight into the CSR arrays of its matrices: per particle (row
# blocks on all cores) the moment matrix from the row's pairs, its guard and inverse, then the row's
# entries and diagonal. A row's pairs are found through the pattern's slots (``perm[slot]``: the pair
# of a slot); a CSR row lists its pairs in pair order, so the sums have bincount's order and the
# moment matrices are the numpy path's to the bit (the 3x3 inverse by cofactors, LAPACK's LU there:
# round-off).
@functools.cache
def _compiled_gradient():
    """The numba kernels of :func:`corrected_gradient`, or None without numba (then numpy is used)."""
    try:
        import numba
        from numba import prange
    except ImportError:  # pragma: no cover - numba is a dependency, numpy is the fallback
        return None

    @numba.njit(parallel=True, cache=True, nogil=True)
    def slot_pairs(pair_slot, perm):  # pragma: no cover - compiled
        """``perm[pair_slot[k]] = k`` (the diagonal slots hold the self pairs, if any)."""
        for k in prange(pair_slot.size):
            perm[pair_slot[k]] = k
        return perm

    @numba.njit(parallel=True, cache=True, nogil=True)
    def gradient_rows(indptr, diag_slot, perm, xij, c, sign, det_tol, nblocks, data, bad):  # pragma: no cover
        """Rows of the corrected gradient: ``w_ij = sign * x_ij * c_ij`` the pair weights, ``data[b]``
        the CSR data of component ``b`` (a tuple of arrays: each matrix owns its own), ``bad[i]`` where
        the guard gives the uncorrected row."""
        dim, n = xij.shape[0], indptr.size - 1
        size = (n + nblocks - 1) // nblocks
        for blk in prange(nblocks):
            S = np.empty((dim, dim))
            Ai = np.empty((dim, dim))
            w = np.empty(dim)
            rs = np.empty(dim)
            for i in range(blk * size, min(n, (blk + 1) * size)):
                d = diag_slot[i]
                S[:, :] = 0.0
                for e in range(indptr[i], indptr[i + 1]):
                    if e == d:
                        continue
                    k = perm[e]
                    for a in range(dim):
                        w[a] = sign * (xij[a, k] * c[k])
                    for a in range(dim):
                        for b in range(dim):
                            S[a, b] += w[a] * xij[b, k]
                # A = -S, symmetrised
                for a in range(dim):
                    Ai[a, a] = -S[a, a]
                    for b in range(a + 1, dim):
                        Ai[a, b] = 0.5 * (-S[a, b] + -S[b, a])
                        Ai[b, a] = Ai[a, b]
                tr = Ai[0, 0]
                for a in range(1, dim):
                    tr += Ai[a, a]
                scale = abs(tr / dim) ** dim
                if dim == 1:
                    det = Ai[0, 0]
                elif dim == 2:
                    det = Ai[0, 0] * Ai[1, 1] - Ai[0, 1] * Ai[1, 0]
                else:
                    c00 = Ai[1, 1] * Ai[2, 2] - Ai[1, 2] * Ai[1, 2]
                    c01 = Ai[0, 2] * Ai[1, 2] - Ai[0, 1] * Ai[2, 2]
                    c02 = Ai[0, 1] * Ai[1, 2] - Ai[0, 2] * Ai[1, 1]
                    det = Ai[0, 0] * c00 + Ai[0, 1] * c01 + Ai[0, 2] * c02
                is_bad = not (abs(det) > det_tol * scale) or not np.isfinite(det)
                bad[i] = is_bad
                if is_bad:
                    for a in range(dim):
                        for b in range(dim):
                            S[a, b] = 1.0 if a == b else 0.0
                elif dim == 1:
                    S[0, 0] = 1.0 / det
                elif dim == 2:
                    S[0, 0] = Ai[1, 1] / det
                    S[1, 1] = Ai[0, 0] / det
                    S[0, 1] = -Ai[0, 1] / det
                    S[1, 0] = S[0, 1]
                else:
                    S[0, 0] = c00 / det
                    S[0, 1] = c01 / det
                    S[0, 2] = c02 / det
                    S[1, 1] = (Ai[0, 0] * Ai[2, 2] - Ai[0, 2] * Ai[0, 2]) / det
                    S[1, 2] = (Ai[0, 1] * Ai[0, 2] - Ai[0, 0] * Ai[1, 2]) / det
                    S[2, 2] = (Ai[0, 0] * Ai[1, 1] - Ai[0, 1] * Ai[0, 1]) / det
                    S[1, 0], S[2, 0], S[2, 1] = S[0, 1], S[0, 2], S[1, 2]
                # the row: (A^-1 w)_b per pair, the diagonal minus their sum
                rs[:] = 0.0
                for e in range(indptr[i], indptr[i + 1]):
                    if e == d:
                        continue
                    k = perm[e]
                    for a in range(dim):
                        w[a] = sign * (xij[a, k] * c[k])
                    for b in range(dim):
                        t = S[b, 0] * w[0]
                        for a in range(1, dim):
                            t += S[b, a] * w[a]
                        data[b][e] = t
                        rs[b] += t
                for b in range(dim):
                    data[b][d] = -rs[b]
        return bad

    return slot_pairs, gradient_rows, lambda: numba.config.NUMBA_NUM_THREADS, numba.parallel_chunksize


def _corrected_gradient_compiled(
    pairs: Pairs, kernel: Kernel, volume: FloatArray, weights: str, det_tol: float, kernels
) -> tuple[list[sparse.csr_matrix], int]:
    """:func:`corrected_gradient` by the kernels of :func:`_compiled_gradient`: the pair weights
    ``sign * x_ij * c_ij`` with one scalar per pair, the matrices on the pairs' CSR pattern."""
    slot_pairs, gradient_rows, threads, parallel_chunksize = kernels
    dim, n = pairs.xij.shape[0], pairs.n
    indptr, indices, pair_slot, diag_slot = pairs.pattern
    if weights == "kgc":  # w = x_ij (V_j W'/r)
        c = _kernel_gradient_scale(pairs, kernel, volume)
        sign = 1.0
    else:  # w = -x_ij (V_j W)
        c = _at_j(volume, pairs) * pairs.radial(lambda r, h: kernel.value(r, h, dim))
        sign = -1.0
    perm = slot_pairs(pair_slot, np.empty(indices.size, dtype=np.int32 if pairs.i.size < 2**31 - 1 else np.int64))
    data = tuple(np.empty(indices.size) for _ in range(dim))  # one array each (scipy copies a row of a 2D one)
    bad = np.empty(n, dtype=np.bool_)
    nblocks = max(1, min(n, 64 * threads()))
    with parallel_chunksize(1):
        gradient_rows(indptr, diag_slot, perm, pairs.xij, c, sign, float(det_tol), nblocks, data, bad)
    del c
    rows = np.flatnonzero(bad)
    if rows.size and weights != "kgc":  # these rows take the uncorrected SPH weights V_j grad W
        lengths = indptr[rows + 1] - indptr[rows]
        first = np.repeat(indptr[rows] - np.cumsum(lengths) + lengths, lengths)
        slots = first + np.arange(int(lengths.sum()))
        row_of = np.repeat(np.arange(rows.size), lengths)
        off = slots != diag_slot[rows][row_of]
        slots, row_of = slots[off], row_of[off]
        k = perm[slots]
        h = pairs.h[k] if pairs.uniform_h is None else pairs.uniform_h
        f = kernel.dr_over_r(pairs.r[k], h, dim)
        f *= volume[pairs.j[k]]
        for b in range(dim):
            v = pairs.xij[b, k] * f
            data[b][slots] = v
            data[b][diag_slot[rows]] = -np.bincount(row_of, weights=v, minlength=rows.size)
    del perm
    G = [sparse.csr_matrix((data[b], indices.copy(), indptr.copy()), shape=(n, n)) for b in range(dim)]
    return G, int(rows.size)
