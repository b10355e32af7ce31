"""Lagrange fields of degree 1 or 2 on a structured tensor grid, with numpy only.

A fine DOLFINx run on interval / quadrilateral / hexahedron cells is a table of nodal values
on a uniform node grid. These pure functions put the DOFs on that grid (:func:`grid_table`),
evaluate the tensor-product Lagrange field anywhere (:func:`q_grid_evaluate`, exactly the
DOLFINx function) and compare a field with one on a twice coarser grid
(:func:`grid_difference`): what :mod:`methods.fem_dolfinx.reference` keeps and measures.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from comparison.problem import Box

FloatArray = npt.NDArray[np.float64]


def q2_grid_weights(x: FloatArray, lower: float, h: float, n_cells: int) -> tuple[npt.NDArray[np.intp], FloatArray]:
    """Piecewise-quadratic Lagrange interpolation on a uniform grid, one axis.

    The nodes are ``lower + j h/2``, ``j = 0 .. 2 n_cells``; the cell of ``x`` is
    :math:`e = \\lfloor (x - x_0)/h \\rfloor` (clipped), its local coordinate :math:`\\xi \\in [0, 1]`, and
    the weights of nodes :math:`2e, 2e+1, 2e+2` are the P2 shape functions
    :math:`(1-\\xi)(1-2\\xi),\\ 4\\xi(1-\\xi),\\ \\xi(2\\xi-1)`.

    Returns ``(index (3, n), weight (3, n))``.
    """
    s = (np.asarray(x, dtype=float) - lower) / h
    e = np.clip(np.floor(s).astype(np.intp), 0, n_cells - 1)
    xi = s - e
    w = np.stack([(1 - xi) * (1 - 2 * xi), 4 * xi * (1 - xi), xi * (2 * xi - 1)])
    idx = np.stack([2 * e, 2 * e + 1, 2 * e + 2])
    return idx, w


def q2_grid_evaluate(table: FloatArray, lower: tuple[float, ...], h: tuple[float, ...], x: FloatArray) -> FloatArray:
    """Evaluate the tensor-product P2 (Q2) field with nodal ``table`` (shape ``(2n_d+1, ...)``) at ``x``.

    ``h`` is the node spacing per axis (cells of size ``2 h``).

    :math:`T(x) = \\sum_{a,b,\\dots} w^{(0)}_a(x_0) w^{(1)}_b(x_1)\\cdots\\,T_{i_a j_b \\dots}`, with the
    one-axis weights of :func:`q2_grid_weights`. This is exactly the DOLFINx Lagrange P2
    function on a structured interval / quadrilateral / hexahedron mesh.
    """
    x = np.asarray(x, dtype=float).reshape(len(lower), -1)
    dim = len(lower)
    per_axis = [q2_grid_weights(x[d], lower[d], 2.0 * h[d], (table.shape[d] - 1) // 2) for d in range(dim)]
    out = np.zeros(x.shape[1])
    for combo in np.ndindex(*(3,) * dim):
        idx = tuple(per_axis[d][0][combo[d]] for d in range(dim))
        w = np.prod([per_axis[d][1][combo[d]] for d in range(dim)], axis=0)
        out += w * table[idx]
    return out


def q_grid_evaluate(
    table: FloatArray, lower: tuple[float, ...], h: tuple[float, ...], x: FloatArray, degree: int = 2
) -> FloatArray:
    """Evaluate the tensor-product Lagrange field of ``degree`` 1 or 2 with nodal ``table`` at ``x``.

    Degree 2 is :func:`q2_grid_evaluate`; degree 1 is multilinear interpolation with weights
    :math:`1-\\xi,\\ \\xi` on the nodes :math:`e, e+1`.
    """
    if degree == 2:
        return q2_grid_evaluate(table, lower, h, x)
    x = np.asarray(x, dtype=float).reshape(len(lower), -1)
    from scipy.interpolate import RegularGridInterpolator

    axes = [lo + hd * np.arange(n) for lo, hd, n in zip(lower, h, table.shape)]
    lo, up = np.array([a[0] for a in axes])[:, None], np.array([a[-1] for a in axes])[:, None]
    return RegularGridInterpolator(axes, table)(np.clip(x, lo, up).T)


def grid_table(
    points: FloatArray, values: FloatArray, domain: Box, resolution: int, degree: int
) -> tuple[FloatArray, tuple[float, ...]]:
    """Nodal ``values`` (m, DOFs) at ``points`` on the structured node grid: ``(tables (m, *shape), spacing)``."""
    cells = [s - 1 for s in domain.grid_shape(resolution)]
    spacing = tuple(length / (n * degree) for length, n in zip(domain.lengths, cells))
    shape = tuple(n * degree + 1 for n in cells)
    idx = tuple(np.rint((points[d] - domain.lower[d]) / spacing[d]).astype(np.intp) for d in range(domain.dim))
    flat = np.ravel_multi_index(idx, shape)
    if np.unique(flat).size != int(np.prod(shape)) or flat.size != int(np.prod(shape)):
        raise RuntimeError("the reference DOFs do not fill the structured node grid")
    tables = np.empty((values.shape[0], int(np.prod(shape))))
    tables[:, flat] = values
    return tables.reshape((-1, *shape)), spacing


def grid_difference(
    fine: FloatArray, h_fine: tuple[float, ...], coarse: FloatArray, lower: tuple[float, ...], degree: int
) -> FloatArray:
    """Max-norm difference per output time of two grid fields, at the nodes of the finer one.

    The coarser field (twice the node spacing) is evaluated by :func:`q_grid_evaluate` at every
    node of the finer one: its nodes, and in between them where its interpolation error is
    largest (for P2 a quarter and three quarters into each cell), so that the nodal
    superconvergence of Lagrange elements does not hide the error between the nodes.
    """
    axes = [lo + hd * np.arange(n) for lo, hd, n in zip(lower, h_fine, fine.shape[1:])]
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")])
    h_coarse = tuple(2.0 * hd for hd in h_fine)
    return np.array([np.max(np.abs(f.ravel() - q_grid_evaluate(c, lower, h_coarse, x, degree)))
                     for f, c in zip(fine, coarse)])

