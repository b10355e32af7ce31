"""The fused explicit Euler step by scipy's compiled sparse kernels.

One step of explicit Euler on :math:`\\dot u = L u + c` with a fixed step ``dt`` is one
affine sparse product

.. math::  u^{n+1} = A\\,u^n + b,\\qquad A = I + \\Delta t\\,L,\\quad b = \\Delta t\\,c,

which scipy's ``dia_matvec`` / ``csr_matvec`` accumulate into a preallocated buffer holding
``b``: no temporaries. :class:`FusedStep` is the ``backend="scipy"`` counterpart of
:class:`~.kernels_numba.CompiledEuler`.
"""

from __future__ import annotations

import warnings

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import _sparsetools

FloatArray = npt.NDArray[np.float64]


class FusedStep:
    """``out <- A u + b`` with ``A = I + dt L``, into a preallocated buffer.

    ``A`` is stored as DIA (diagonals) when that stores at most ``dia_fill`` times its
    non-zeros (a particle lattice in its natural order: a regular set has a few dozen
    diagonals), otherwise as CSR with sorted indices; the kernels are scipy's compiled
    ``dia_matvec`` / ``csr_matvec``, which accumulate into ``out`` without temporaries.

    A large DIA operator (more than ``cache_bytes`` of diagonals) is applied in row blocks
    of ``block`` rows, one call per block and cluster of neighbouring diagonals, so that the
    block of ``out`` and the window of ``u`` stay in cache while the diagonals stream
    through once: the step then moves close to the minimum number of bytes.
    """

    def __init__(self, L: sparse.spmatrix, dt: float, dia_fill: float = 1.5, block: int = 8192,
                 cache_bytes: int = 8 << 20) -> None:
        A = sparse.csr_matrix(sparse.identity(L.shape[0], format="csr") + dt * sparse.csr_matrix(L))
        A.sum_duplicates()
        A.sort_indices()
        self.n = n = A.shape[0]
        self.nnz = A.nnz
        offsets = np.unique(A.indices.astype(np.int64) - np.repeat(np.arange(n), np.diff(A.indptr)))
        self.format = "dia" if offsets.size * n <= dia_fill * max(A.nnz, 1) else "csr"
        self.calls: list[tuple] = []
        if self.format == "dia":
            with warnings.catch_warnings():  # scipy warns above 100 diagonals; the fill test decides
                warnings.simplefilter("ignore", sparse.SparseEfficiencyWarning)
                D = A.todia()
            offs = np.asarray(D.offsets, dtype=np.int64)
            order = np.argsort(offs)
            offs, data = offs[order], np.ascontiguousarray(D.data[order])
            if data.nbytes <= cache_bytes:
                self.calls.append((slice(0, n), slice(0, n), n, n, offs.astype(np.int32), data))
            else:
                self.format = "dia-blocked"
                # clusters of diagonals: split where consecutive offsets are far apart
                cuts = np.flatnonzero(np.diff(offs) > 64) + 1
                groups = np.split(np.arange(offs.size), cuts)
                for r0 in range(0, n, block):
                    r1 = min(n, r0 + block)
                    for g in groups:
                        lo, hi = int(offs[g[0]]), int(offs[g[-1]])
                        c0, c1 = max(0, r0 + lo), min(n, r1 + hi)
                        if c1 <= c0:
                            continue
                        local = (offs[g] + r0 - c0).astype(np.int32)
                        self.calls.append((slice(r0, r1), slice(c0, c1), r1 - r0, c1 - c0, local,
                                           np.ascontiguousarray(data[g, c0:c1])))
        else:
            self.A = A

    @property
    def bytes_moved(self) -> int:
        """Bytes one step reads and writes at least once (matrix, ``u``, ``b``, ``out``)."""
        vectors = 4 * 8 * self.n
        if self.format.startswith("dia"):
            return int(sum(c[5].nbytes + c[4].nbytes for c in self.calls) + vectors)
        A = self.A
        return int(A.data.nbytes + A.indices.nbytes + A.indptr.nbytes + vectors)

    def __call__(self, u: FloatArray, b: FloatArray, out: FloatArray) -> FloatArray:
        np.copyto(out, b)
        if self.format == "csr":
            A = self.A
            _sparsetools.csr_matvec(self.n, self.n, A.indptr, A.indices, A.data, u, out)
            return out
        matvec = _sparsetools.dia_matvec
        for rows, cols, n_row, n_col, offsets, data in self.calls:
            matvec(n_row, n_col, offsets.size, n_col, offsets, data, u[cols], out[rows])
        return out


class Product:
    """``x -> A @ x`` for a CSR ``A`` by scipy's compiled ``csr_matvec``, without the sparse
    array's dispatch (about 5 us a call, which a run of 1e5 explicit steps on a few dozen
    particles pays several times per step); the same arithmetic as ``A @ x``."""

    def __init__(self, A: sparse.spmatrix) -> None:
        self.A = A = sparse.csr_matrix(A, dtype=np.float64)
        self.shape = A.shape

    def __call__(self, x: FloatArray) -> FloatArray:
        A = self.A
        y = np.zeros(self.shape[0])
        _sparsetools.csr_matvec(self.shape[0], self.shape[1], A.indptr, A.indices, A.data,
                                np.ascontiguousarray(x, dtype=np.float64), y)
        return y
