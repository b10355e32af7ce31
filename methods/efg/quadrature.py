"""Gauss quadrature on the background cells, and its variationally consistent correction.

* :func:`gauss_cells`, :func:`gauss_grid` -- tensor Gauss-Legendre points on the cells of a grid;
* :func:`vci_correction` -- the linear variationally consistent correction of the test
  gradients (Chen, Hillman & Rueter 2013), which makes the discrete divergence theorem exact.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def gauss_cells(axes: list[FloatArray], order: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Tensor Gauss-Legendre points on the cells of the grid ``axes``, cell by cell.

    ``axes`` holds the cell boundaries per axis; ``order`` points per axis and cell (exact
    for polynomials of degree ``2 order - 1`` on each cell).

    Returns
    -------
    points, weights, centres, halves
        ``(dim, n_cells, n_q)``, ``(n_cells, n_q)``, and the cell centres and half widths
        ``(dim, n_cells)``.
    """
    g, gw = np.polynomial.legendre.leggauss(order)
    axes = [np.asarray(a, dtype=float) for a in axes]
    mids = [(a[1:] + a[:-1]) / 2 for a in axes]
    halves = [(a[1:] - a[:-1]) / 2 for a in axes]
    cell = [c.ravel() for c in np.meshgrid(*[np.arange(m.size) for m in mids], indexing="ij")]
    ref = [r.ravel() for r in np.meshgrid(*[np.arange(order)] * len(axes), indexing="ij")]
    centres = np.stack([m[c] for m, c in zip(mids, cell)])
    half = np.stack([h[c] for h, c in zip(halves, cell)])
    points = centres[:, :, None] + half[:, :, None] * np.stack([g[r] for r in ref])[:, None, :]
    weights = np.prod(half, axis=0)[:, None] * np.prod([gw[r] for r in ref], axis=0)[None, :]
    return points, weights, centres, half


def gauss_grid(axes: list[FloatArray], order: int) -> tuple[FloatArray, FloatArray]:
    """All Gauss points and weights of :func:`gauss_cells` as ``(dim, n)`` and ``(n,)``;
    with no axes (a point in 0D) one point of weight 1."""
    if not axes:
        return np.zeros((0, 1)), np.ones(1)
    points, weights, _, _ = gauss_cells(axes, order)
    return points.reshape(points.shape[0], -1), weights.ravel()



def vci_correction(domain: FloatArray, volume: FloatArray, boundary: FloatArray) -> FloatArray:
    r"""Linear variationally consistent integration (Chen, Hillman & Rueter, IJNME 95 (2013) 387).

    The corrected test gradients ``grad phi_I + xi_I`` on the support of ``phi_I`` satisfy
    the divergence theorem in the quadrature actually used,

    .. math::  \sum_q w_q (\nabla\phi_I + \xi_I)(x_q) = \sum_b w_b \phi_I(x_b) n(x_b),
               \qquad \xi_I = \frac{\sum_b w_b\phi_I n - \sum_q w_q\nabla\phi_I}{\sum_{q\in I} w_q},

    which is what a linear field needs to be reproduced exactly (the linear patch test).

    Parameters
    ----------
    domain
        ``sum_q w_q grad phi_I(x_q)``, shape ``(dim, N)``.
    volume
        ``sum_{q in supp I} w_q``, shape ``(N,)``.
    boundary
        ``sum_b w_b phi_I(x_b) n(x_b)``, shape ``(N, dim)`` or ``(dim, N)``.

    Returns ``xi``, shape ``(dim, N)``.
    """
    boundary = boundary if boundary.shape == domain.shape else boundary.T
    return (boundary - domain) / np.where(volume > 0, volume, 1.0)
