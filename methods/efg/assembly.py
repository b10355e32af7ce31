"""Sparse assembly of Galerkin matrices cell by cell from values at the Gauss points.

* :func:`cell_blocks` -- the dense ``K x K`` block of each background cell;
* :func:`assemble_cells` -- ``sum_q w_q L_I(x_q) R_J(x_q)`` summed cell by cell into a sparse
  matrix (capacity, conductivity, Newton's ``dk/dT`` term);
* :class:`CellPattern` -- the sparsity of all node pairs sharing a cell, for fast reassembly,
  and the linear map from values at the Gauss points to the data on it (:meth:`CellPattern.assembly_map`);
* :class:`SumPattern` -- the pattern of a sum of parts with fixed patterns (a saddle-point system),
  assembled by writing the parts' data, sparse (CSC) or dense;
* :func:`sum_sparse`, :class:`SparseSum` -- sums of sparse matrices through few COO conversions.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


def cell_blocks(left: FloatArray, right: FloatArray, weights: FloatArray) -> FloatArray:
    """Element blocks ``B_c,ij = sum_q w_cq sum_d L_d,cqi R_d,cqj``, shape ``(n_cells, K, K)``."""
    blocks = np.zeros((left.shape[1], left.shape[3], right.shape[3]))
    for d in range(left.shape[0]):  # loop over components (space dimensions)
        blocks += np.matmul(np.swapaxes(left[d] * weights[..., None], 1, 2), right[d])
    return blocks


class CellPattern:
    """The sparsity of all node pairs that share a background cell, for fast reassembly.

    ``matrix(assemble(blocks))`` equals :func:`assemble_cells` on the same batches, without
    building a COO matrix each time (the nonlinear iterations reassemble per iteration).
    """

    def __init__(self, cells: list[tuple[IntArray, npt.NDArray[np.bool_]]], n_nodes: int) -> None:
        self.n = n_nodes
        self.pairs, keys = [], []
        for idx_c, in_cell in cells:
            pair = in_cell[:, :, None] & in_cell[:, None, :]
            rows = np.broadcast_to(idx_c[:, :, None], pair.shape)[pair].astype(np.int64)
            cols = np.broadcast_to(idx_c[:, None, :], pair.shape)[pair]
            self.pairs.append(pair)
            keys.append(rows * n_nodes + cols)
        unique = np.unique(np.concatenate(keys))
        self.positions = [np.searchsorted(unique, k) for k in keys]
        self.indices = (unique % n_nodes).astype(np.int32)
        self.indptr = np.searchsorted(unique // n_nodes, np.arange(n_nodes + 1)).astype(np.int32)
        self.nnz = unique.size

    def assemble(self, blocks: list[FloatArray]) -> FloatArray:
        """The CSR data of ``sum_cells blocks`` (one ``(n_c, K, K)`` array per batch)."""
        data = np.zeros(self.nnz)
        for pos, pair, b in zip(self.positions, self.pairs, blocks):
            data += np.bincount(pos, weights=b[pair], minlength=self.nnz)
        return data

    def matrix(self, data: FloatArray) -> sp.csr_matrix:
        """The CSR matrix with this pattern and ``data``."""
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))

    def map_size(self, n_q: list[int], terms: int = 1) -> int:
        """The entries of :meth:`assembly_map` of ``terms`` terms (``n_q`` Gauss points per cell of each batch)."""
        return terms * sum(int(pair.sum()) * nq for pair, nq in zip(self.pairs, n_q))

    def assembly_map(self, terms: list[tuple[list[FloatArray], list[FloatArray]]]) -> sp.csr_matrix:
        r"""The matrix ``P`` with ``P @ [v_1, v_2, ...] = sum_t assemble(cell_blocks(L_t, R_t, v_t))``.

        Each term ``t`` is a pair ``(left, right)`` of lists of ``(c, n_c, n_q, K)`` functions,
        one per batch; its values ``v_t`` at the Gauss points go batch after batch, in each batch
        cell-major (the rows of ``v_b.ravel()``), and the terms' values follow one another. ``P``
        has one row per non-zero of the pattern and one column per term and Gauss point,
        ``P_(IJ),tq = sum_c L_t,c,I(x_q) R_t,c,J(x_q)``: a matrix whose entries are
        ``sum_q w_q k_q L_I R_J`` is reassembled as one product ``P @ (w k)``.
        """
        rows, cols, values = [], [], []
        offset = 0
        for left, right in terms:
            for pos, pair, L, R in zip(self.positions, self.pairs, left, right):
                _, nc, nq, _ = L.shape
                cell, i, j = np.nonzero(pair)  # each pair's cell and places, in the order of pos
                products = sum(L[d][cell, :, i] * R[d][cell, :, j] for d in range(L.shape[0]))  # (n_pairs, n_q)
                rows.append(np.repeat(pos, nq))
                cols.append((offset + cell[:, None] * nq + np.arange(nq)).ravel())
                values.append(products.ravel())
                offset += nc * nq
        index = (np.concatenate(rows), np.concatenate(cols))
        return sp.csr_matrix((np.concatenate(values), index), shape=(self.nnz, offset))


class SumPattern:
    """The pattern of a matrix summed from parts whose patterns are fixed, and where each part's
    entries go: the matrix is assembled by writing the parts' data, with no COO conversion.

    ``parts`` gives the ``(rows, cols)`` of each part's entries in the whole matrix (no
    repeated entry within a part; parts may overlap). ``dense``: assemble a dense
    (Fortran-ordered, as LAPACK takes it) array instead of a CSC matrix.
    """

    def __init__(self, shape: tuple[int, int], parts: list[tuple[IntArray, IntArray]], dense: bool = False) -> None:
        self.shape, self.dense = shape, dense
        keys = [np.asarray(cols, dtype=np.int64) * shape[0] + np.asarray(rows) for rows, cols in parts]  # column-major
        if dense:
            self.positions, self.size = keys, shape[0] * shape[1]
            return
        unique = np.unique(np.concatenate(keys))
        self.positions = [np.searchsorted(unique, k) for k in keys]
        self.size = unique.size
        self.indices = (unique % shape[0]).astype(np.int32)
        self.indptr = np.searchsorted(unique // shape[0], np.arange(shape[1] + 1)).astype(np.int32)

    def assemble(self, values: list[FloatArray]) -> sp.csc_matrix | FloatArray:
        """The sum of the parts with entries ``values`` (one array per part, in its entries' order)."""
        data = np.zeros(self.size)
        for pos, v in zip(self.positions, values):
            data[pos] += v  # unique positions within a part
        if self.dense:
            return data.reshape(self.shape, order="F")
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


def assemble_cells(
    idx: IntArray,
    in_cell: npt.NDArray[np.bool_],
    left: FloatArray,
    right: FloatArray,
    weights: FloatArray,
    n_nodes: int,
) -> sp.csr_matrix:
    r"""Sparse ``S_IJ = sum_cells sum_q w_q sum_c L_c,I(x_q) R_c,J(x_q)``, cell by cell.

    ``idx`` ``(n_cells, K)`` lists the nodes whose support meets each cell (``in_cell``
    marks the real entries), ``left`` and ``right`` ``(c, n_cells, n_q, K)`` the functions
    at the cell's Gauss points, ``weights`` ``(n_cells, n_q)``. ``L = R = phi`` gives the
    capacity matrix ``int rho c phi_I phi_J``, ``L = R = grad phi`` (``c = dim``) the
    conductivity matrix ``int k grad phi_I . grad phi_J``. The ``K x K`` block of a cell
    is summed over its Gauss points before the sparse assembly (one COO entry per cell
    and pair, not per Gauss point).
    """
    blocks = cell_blocks(left, right, weights)
    pair = in_cell[:, :, None] & in_cell[:, None, :]
    rows = np.broadcast_to(idx[:, :, None], blocks.shape)[pair]
    cols = np.broadcast_to(idx[:, None, :], blocks.shape)[pair]
    return sp.csr_matrix((blocks[pair], (rows, cols)), shape=(n_nodes, n_nodes))


def sum_sparse(parts: list[sp.spmatrix], shape: tuple[int, int], stack: bool = False) -> sp.csr_matrix:
    """Sum (or, with ``stack``, stack row-wise) sparse matrices through one COO conversion."""
    if stack:
        return sp.vstack(parts, format="csr") if parts else sp.csr_matrix(shape)
    coos = [p.tocoo() for p in parts]
    if not coos:
        return sp.csr_matrix(shape)
    data = np.concatenate([c.data for c in coos])
    rows = np.concatenate([c.row for c in coos])
    cols = np.concatenate([c.col for c in coos])
    return sp.csr_matrix((data, (rows, cols)), shape=shape)


class SparseSum:
    """A running sum of sparse matrices that merges its pending COO parts once they hold
    ``limit`` entries, so the memory stays near the result's, not the sum of all parts."""

    def __init__(self, shape: tuple[int, int], limit: int = 1 << 22) -> None:
        self.shape, self.limit = shape, limit
        self.parts: list[sp.spmatrix] = []
        self.pending = 0

    def add(self, part: sp.spmatrix) -> None:
        self.parts.append(part)
        self.pending += part.nnz
        if self.pending > self.limit:
            self.parts = [sum_sparse(self.parts, self.shape)]
            self.pending = 0

    def total(self) -> sp.csr_matrix:
        return sum_sparse(self.parts, self.shape)
