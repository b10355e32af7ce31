"""Moving least squares (MLS) shape functions on scattered nodes, as pure array functions.

Belytschko, Lu & Gu, "Element-free Galerkin methods", IJNME 37 (1994) 229-256:

* :func:`weight_function` -- cubic spline (method-spec 3.5), quartic spline, Gaussian, and ``dw/dr``;
* :func:`basis_exponents`, :func:`monomials` -- the complete linear or quadratic basis;
* :func:`mls_shape_functions` -- ``phi_I(x)`` and their gradients for a batch of points, with
  neighbour lists from :class:`scipy.spatial.cKDTree` (:func:`query_neighbours`) and the
  stacked ``m x m`` moment matrices solved in one :func:`numpy.linalg.solve`;
* :func:`shape_matrix` -- the values as a sparse ``(points, nodes)`` matrix;
* :func:`hat_functions` -- the piecewise-linear functions of the boundary multipliers.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.spatial import cKDTree

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

#: Shape parameter of the Gaussian weight, ``alpha`` in Belytschko-Lu-Gu (1994).
GAUSSIAN_ALPHA = 0.4

WEIGHTS = ("cubic", "quartic", "gaussian")
SUPPORTS = ("rectangular", "circular")
BASES = ("linear", "quadratic")


# --------------------------------------------------------------------------------------
# Weight functions
# --------------------------------------------------------------------------------------
def weight_function(r: FloatArray, kind: str = "cubic") -> tuple[FloatArray, FloatArray]:
    """MLS weight ``w(r)`` and ``dw/dr`` of the normalised distance ``r = |x - x_I| / d_mI``.

    cubic spline (method-spec 3.5; Belytschko, Lu & Gu 1994, eq. 33)::

        w = 2/3 - 4 r^2 + 4 r^3                 r <= 1/2
        w = 4/3 - 4 r + 4 r^2 - 4/3 r^3         1/2 < r <= 1

    quartic spline: ``w = 1 - 6 r^2 + 8 r^3 - 3 r^4`` for ``r <= 1``.

    Gaussian (Belytschko, Lu & Gu 1994, eq. 31, ``alpha = 0.4``)::

        w = (exp(-(r/alpha)^2) - exp(-(1/alpha)^2)) / (1 - exp(-(1/alpha)^2))

    All vanish for ``r > 1``.
    """
    r = np.asarray(r, dtype=float)
    inside = r <= 1.0
    if kind == "cubic":
        near = r <= 0.5
        w = np.where(near, 2 / 3 + r * r * (-4 + 4 * r), 4 / 3 + r * (-4 + r * (4 - 4 / 3 * r)))
        dw = np.where(near, r * (-8 + 12 * r), -4 + r * (8 - 4 * r))
    elif kind == "quartic":
        w = 1 + r * r * (-6 + r * (8 - 3 * r))
        dw = r * (-12 + r * (24 - 12 * r))
    elif kind == "gaussian":
        a = GAUSSIAN_ALPHA
        e1 = np.exp(-((1 / a) ** 2))
        e = np.exp(-((r / a) ** 2))
        w = (e - e1) / (1 - e1)
        dw = -2 * r / a**2 * e / (1 - e1)
    else:
        raise ValueError(f"unknown MLS weight {kind!r}; choose one of {', '.join(WEIGHTS)}")
    return np.where(inside, w, 0.0), np.where(inside, dw, 0.0)


# --------------------------------------------------------------------------------------
# Polynomial basis
# --------------------------------------------------------------------------------------
def basis_exponents(dim: int, basis: str = "linear") -> IntArray:
    """Exponents of the monomials of the complete linear or quadratic basis, shape ``(m, dim)``.

    Linear: ``p = [1, x, y]``; quadratic: ``p = [1, x, y, x^2, xy, y^2]`` (2D).
    """
    if basis not in BASES:
        raise ValueError(f"unknown MLS basis {basis!r}; choose one of {', '.join(BASES)}")
    degree = 1 if basis == "linear" else 2
    exps = [e for total in range(degree + 1) for e in _exponents_of_degree(dim, total)]
    return np.array(exps, dtype=np.intp).reshape(-1, dim)


def _exponents_of_degree(dim: int, total: int) -> list[tuple[int, ...]]:
    if dim == 1:
        return [(total,)]
    return [(first, *rest) for first in range(total, -1, -1) for rest in _exponents_of_degree(dim - 1, total - first)]


def monomials(xi: FloatArray, exponents: IntArray) -> FloatArray:
    """``p(xi)`` for points ``xi`` of shape ``(..., dim)``; returns ``(..., m)``."""
    powers = [[np.ones(xi.shape[:-1])] for _ in range(xi.shape[-1])]
    for d, pw in enumerate(powers):  # xi_d^e by repeated multiplication, e <= degree
        for _ in range(int(exponents[:, d].max())):
            pw.append(pw[-1] * xi[..., d])
    return np.stack([np.prod([powers[d][e] for d, e in enumerate(row)], axis=0) for row in exponents], axis=-1)


# --------------------------------------------------------------------------------------
# MLS shape functions
# --------------------------------------------------------------------------------------
def mls_shape_functions(
    x: npt.ArrayLike,
    nodes: FloatArray,
    support: float | FloatArray,
    *,
    basis: str = "linear",
    weight: str = "cubic",
    shape: str = "rectangular",
    tree: cKDTree | None = None,
    gradient: bool = True,
    neighbours: tuple[IntArray, npt.NDArray[np.bool_]] | None = None,
) -> tuple[IntArray, npt.NDArray[np.bool_], FloatArray, FloatArray | None]:
    r"""MLS shape functions and gradients at points ``x`` (Belytschko, Lu & Gu 1994).

    .. math::

        \phi_I(x) = p^T(x) A^{-1}(x) B_I(x),\quad A = \sum_I w_I(x) p(x_I) p^T(x_I),\quad
        B_I = w_I(x) p(x_I),

        \partial_k\phi_I = p^T A^{-1}\partial_k B_I + (\partial_k p^T - p^T A^{-1}\partial_k A) A^{-1} B_I .

    The basis is shifted and scaled, ``p((x_I - \bar x)/s)`` with ``\bar x`` the evaluation
    point held fixed while differentiating (MLS is invariant under this shift), so that
    ``p(x) = e_0`` and ``\partial_k p(x) = e_{1+k}/s``: well-conditioned ``A`` at any scale.

    Weights: ``w_I = w(|x - x_I|/d_I)`` (circular) or ``w(|x - x_I|/d_I) w(|y - y_I|/d_I)``
    (rectangular, tensor product), :func:`weight_function`.

    Parameters
    ----------
    x
        Evaluation points, shape ``(dim, n)``.
    nodes
        Node coordinates, shape ``(dim, N)``.
    support
        ``d_mI``, a number or one per node, shape ``(N,)``.
    tree
        A ``cKDTree`` of ``nodes.T`` (built when not given).
    neighbours
        Candidate lists ``(idx (n, K), in_list (n, K))`` instead of the tree query (the
        nodes of a whole background cell, say); candidates outside a support get ``w = 0``.

    Returns
    -------
    idx, valid, phi, dphi
        Neighbour indices ``(n, K)``; ``valid`` where ``x`` lies in the support of the
        node (``w_I(x) > 0``; padding entries point at node 0 and are not valid);
        ``phi`` ``(n, K)`` and ``dphi`` ``(dim, n, K)`` (None without ``gradient``), zero
        where not valid.
    """
    x = np.asarray(x, dtype=float)
    nodes = np.asarray(nodes, dtype=float)
    dim, n = x.shape
    n_nodes = nodes.shape[1]
    support = np.broadcast_to(np.asarray(support, dtype=float), (n_nodes,))
    if shape not in SUPPORTS:
        raise ValueError(f"unknown support shape {shape!r}; choose one of {', '.join(SUPPORTS)}")
    tree = cKDTree(nodes.T) if tree is None else tree
    exps = basis_exponents(dim, basis)
    m = exps.shape[0]
    norm = np.inf if shape == "rectangular" else 2.0
    radius = float(support.max())
    scale = float(support.mean())

    if neighbours is None:
        idx, valid = query_neighbours(tree, x, radius, norm)
    else:
        idx, valid = neighbours
    K = idx.shape[1]

    d = support[idx]  # (n, K)
    diff = x.T[:, None, :] - nodes.T[idx]  # (n, K, dim): x - x_I
    if shape == "circular":
        dist = np.sqrt(np.sum(diff**2, axis=-1))
        w, dwdr = weight_function(dist / d, weight)
        dw = None
        if gradient:
            with np.errstate(invalid="ignore", divide="ignore"):
                unit = np.where(dist[..., None] > 0, diff / dist[..., None], 0.0)
            dw = np.moveaxis(dwdr[..., None] * unit / d[..., None], -1, 0)  # (dim, n, K)
    else:
        wa, dwa = weight_function(np.abs(diff) / d[..., None], weight)  # (n, K, dim)
        w = np.prod(wa, axis=-1)
        dw = None
        if gradient:
            dw = np.empty((dim, n, K))
            for k in range(dim):  # loop over space dimensions, not points
                others = np.prod(np.delete(wa, k, axis=-1), axis=-1) if dim > 1 else 1.0
                dw[k] = dwa[..., k] * np.sign(diff[..., k]) / d * others
    valid = valid & (w > 0)
    w = np.where(valid, w, 0.0)
    P = monomials(-diff / scale, exps)  # p((x_I - x)/s), (n, K, m)
    A = np.einsum("nk,nki,nkj->nij", w, P, P)
    e0 = np.zeros((n, m, 1))
    e0[:, 0, 0] = 1.0
    try:
        gamma = np.linalg.solve(A, e0)[..., 0]  # A^{-1} p(x), (n, m)
    except np.linalg.LinAlgError:
        raise ValueError(
            "MLS moment matrix is singular at some point: too few nodes in its support "
            f"(basis={basis!r} needs {m}); increase d_max"
        ) from None
    PB = np.einsum("nkm,nm->nk", P, gamma)  # p_I^T gamma
    phi = w * PB
    if not gradient:
        return idx, valid, phi, None
    dw = np.where(valid, dw, 0.0)
    # d gamma_k = A^{-1} (d_k p - d_k A gamma), with d_k p(x) = e_{1+k} / s
    rhs = -np.einsum("dnk,nki,nk->ndi", dw, P, PB)  # -(d_k A) gamma, (n, dim, m)
    for k in range(dim):
        rhs[:, k, 1 + k] += 1.0 / scale
    dgamma = np.linalg.solve(A, np.swapaxes(rhs, 1, 2))  # (n, m, dim)
    dphi = dw * PB[None] + np.einsum("nk,nkm,nmd->dnk", w, P, dgamma)
    return idx, valid, phi, dphi


def query_neighbours(
    tree: cKDTree, x: FloatArray, radius: float, norm: float
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Padded neighbour lists: nodes within ``radius`` (``norm``: inf for boxes, 2 for balls)
    of each point of ``x`` (shape ``(dim, n)``); returns ``(idx (n, K), in_list (n, K))``."""
    counts = tree.query_ball_point(x.T, r=radius, p=norm, return_length=True)
    K = int(np.max(counts)) if counts.size else 0
    if K == 0:
        raise ValueError("MLS: a point has no node within its support (d_max too small?)")
    _, idx = tree.query(x.T, k=list(range(1, K + 1)), p=norm, distance_upper_bound=radius * (1 + 1e-12))
    in_list = idx < tree.n
    return np.where(in_list, idx, 0), in_list


def shape_matrix(idx: IntArray, valid: npt.NDArray[np.bool_], values: FloatArray, n_nodes: int) -> sp.csr_matrix:
    """Sparse ``(n_points, n_nodes)`` matrix of shape-function values ``phi_J(x_q)``."""
    n, K = idx.shape
    rows = np.broadcast_to(np.arange(n)[:, None], (n, K))
    return sp.csr_matrix((values[valid], (rows[valid], idx[valid])), shape=(n, n_nodes))


def pad_neighbours(parts: tuple, K: int) -> tuple:
    """Pad ``(idx, valid, phi, dphi)`` of one batch to ``K`` neighbours per point."""
    idx, valid, phi, dphi = parts
    extra = K - idx.shape[1]
    if extra == 0:
        return parts
    pad2 = ((0, 0), (0, extra))
    return (
        np.pad(idx, pad2),
        np.pad(valid, pad2),
        np.pad(phi, pad2),
        None if dphi is None else np.pad(dphi, ((0, 0), (0, 0), (0, extra))),
    )


# --------------------------------------------------------------------------------------
# The multipliers' shape functions
# --------------------------------------------------------------------------------------
def hat_functions(s: FloatArray, knots: FloatArray) -> sp.csr_matrix:
    """Piecewise-linear hat functions on sorted ``knots`` at points ``s``: ``(len(s), len(knots))``."""
    j = np.clip(np.searchsorted(knots, s, side="right") - 1, 0, knots.size - 2)
    t = (s - knots[j]) / (knots[j + 1] - knots[j])
    rows = np.concatenate([np.arange(s.size)] * 2)
    return sp.csr_matrix((np.concatenate([1 - t, t]), (rows, np.concatenate([j, j + 1]))), shape=(s.size, knots.size))
