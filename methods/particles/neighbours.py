"""Neighbour search: all pairs within the kernel support, as flat arrays.

One :class:`scipy.spatial.cKDTree` query (``query_pairs``, O(N log N)) gives the unordered
pairs within the largest support; pairs beyond their own support
:math:`\\kappa h_{ij}`, with :math:`h_{ij} = h_{\\mathrm{factor}}(d_i + d_j)/2`, are dropped.
The result lists every pair in both directions (unsorted: sums over neighbours are
``np.bincount`` or sparse matrices, whose COO -> CSR conversion is a counting sort).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import _sparsetools
from scipy.spatial import cKDTree

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class Pairs:
    """Directed neighbour pairs ``(i, j)``, in no particular order.

    Attributes
    ----------
    i, j
        Particle indices, shape ``(m,)``.
    r
        Distances :math:`r_{ij}`.
    xij
        :math:`\\mathbf x_i - \\mathbf x_j`, shape ``(dim, m)``.
    h
        Per-pair smoothing length :math:`h_{ij}`.
    n
        Number of particles.
    half
        The first ``half`` entries are the unordered pairs ``i < j``, the next ``half``
        the same pairs reversed; self pairs (if any) come last.
    uniform_h
        The common smoothing length when every pair has the same one, else None.
    """

    i: IntArray
    j: IntArray
    r: FloatArray
    xij: FloatArray
    h: FloatArray
    n: int
    half: int = -1
    uniform_h: float | None = None

    def radial(self, fn: Callable[[FloatArray, FloatArray | float], FloatArray]) -> FloatArray:
        """``fn(r, h)`` for every pair, evaluated once per unordered pair (and self pair)."""
        hh = self.uniform_h
        if self.half < 0:
            return fn(self.r, self.h if hh is None else hh)
        m = self.half
        v = fn(self.r[:m], self.h[:m] if hh is None else hh)
        parts = [v, v]
        if self.i.size > 2 * m:
            parts.append(fn(self.r[2 * m :], self.h[2 * m :] if hh is None else hh))
        return np.concatenate(parts)

    @cached_property
    def n_self(self) -> int:
        """Number of self pairs ``(i, i)``."""
        return int(self.i.size - 2 * self.half) if self.half >= 0 else int(np.sum(self.i == self.j))

    def row_sum(self, values: FloatArray) -> FloatArray:
        """:math:`\\sum_j v_{ij}` per particle ``i``; ``values`` has shape ``(m, ...)``."""
        values = np.asarray(values, dtype=float)
        flat = values.reshape(values.shape[0], -1)
        out = np.stack([np.bincount(self.i, weights=flat[:, c], minlength=self.n) for c in range(flat.shape[1])], axis=1)
        return out.reshape((self.n,) + values.shape[1:])

    @cached_property
    def pattern(self) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        """CSR structure of the pairs plus the diagonal, computed once:
        ``(indptr, indices, slot of each pair, slot of each diagonal entry)``.

        The COO -> CSR conversion (a counting sort) carries the entry numbers as data, so
        its output is the permutation; every matrix on these pairs is then a scatter.
        Self pairs ``(i, i)`` share the diagonal slot.
        """
        n = self.n
        if self.n_self == 0:
            off = None
            i_off, j_off = self.i, self.j
        else:
            off = self.i != self.j
            i_off, j_off = self.i[off], self.j[off]
        itype = np.int32 if i_off.size + n < 2**31 - 1 else np.int64
        s = np.arange(n, dtype=itype)
        rows = np.concatenate([i_off.astype(itype), s])
        cols = np.concatenate([j_off.astype(itype), s])
        nnz = rows.size
        indptr = np.empty(n + 1, dtype=itype)
        indices = np.empty(nnz, dtype=itype)
        order = np.empty(nnz)
        # counting sort by row (scipy's compiled COO -> CSR); no duplicates by construction
        _sparsetools.coo_tocsr(n, n, nnz, rows, cols, np.arange(nnz, dtype=float), indptr, indices, order)
        slot = np.empty(nnz, dtype=np.intp)
        slot[order.astype(np.intp)] = np.arange(nnz)
        diag_slot = slot[i_off.size :]
        if off is None:
            pair_slot = slot[: i_off.size]
        else:
            pair_slot = np.empty(self.i.size, dtype=np.intp)
            pair_slot[off] = slot[: i_off.size]
            pair_slot[~off] = diag_slot[self.i[~off]]
        return indptr, indices, pair_slot, diag_slot

    def matrix(self, values: FloatArray, diagonal: FloatArray | None = None) -> sparse.csr_matrix:
        """The sparse ``n x n`` matrix with ``values`` at ``(i, j)`` (plus ``diagonal``)."""
        indptr, indices, pair_slot, diag_slot = self.pattern
        data = np.zeros(indices.size)
        data[pair_slot] = values
        if diagonal is not None:
            data[diag_slot] += diagonal
        return sparse.csr_matrix((data, indices.copy(), indptr.copy()), shape=(self.n, self.n))


def find_pairs(
    x: FloatArray,
    spacing: FloatArray,
    h_factor: float,
    support: float,
    include_self: bool = False,
) -> Pairs:
    """All directed pairs with :math:`r_{ij} < \\kappa h_{ij}`.

    Parameters
    ----------
    x
        Positions, shape ``(dim, n)``.
    spacing
        Local spacings :math:`d_i`, shape ``(n,)``.
    h_factor
        :math:`h/d`; :math:`h_{ij} = h_{\\mathrm{factor}}(d_i + d_j)/2`.
    support
        Kernel support :math:`\\kappa` in units of ``h``.
    include_self
        Also list ``(i, i)`` (with ``r = 0``, ``h = h_factor d_i``), for kernel sums that
        include the particle itself (MSPH).
    """
    x = np.ascontiguousarray(x, dtype=float)
    dim, n = x.shape
    spacing = np.asarray(spacing, dtype=float)
    radius = support * h_factor * float(spacing.max())
    tree = cKDTree(x.T, leafsize=16, balanced_tree=False, compact_nodes=False)  # fastest build for lattices
    ab = np.ascontiguousarray(tree.query_pairs(radius * (1 + 1e-12), output_type="ndarray").T)
    a, b = ab[0], ab[1]
    hij = (0.5 * h_factor) * (spacing[a] + spacing[b])
    xab = np.empty((dim, a.size))
    for d in range(dim):  # contiguous 1D gathers, much faster than x[:, a]
        np.subtract(x[d][a], x[d][b], out=xab[d])
    rab = np.sqrt(np.einsum("dm,dm->m", xab, xab))
    keep = rab < support * hij
    if not keep.all():
        a, b, hij, xab, rab = a[keep], b[keep], hij[keep], xab[:, keep], rab[keep]
    parts_i = [a, b]
    parts_j = [b, a]
    parts_x = [xab, -xab]
    parts_r = [rab, rab]
    parts_h = [hij, hij]
    if include_self:
        s = np.arange(n)
        parts_i.append(s)
        parts_j.append(s)
        parts_x.append(np.zeros((dim, n)))
        parts_r.append(np.zeros(n))
        parts_h.append(h_factor * spacing)
    i = np.concatenate(parts_i)
    j = np.concatenate(parts_j)
    return Pairs(
        i=i.astype(np.intp, copy=False),
        j=j.astype(np.intp, copy=False),
        r=np.concatenate(parts_r),
        xij=np.concatenate(parts_x, axis=1),
        h=np.concatenate(parts_h),
        n=n,
        half=int(a.size),
        uniform_h=float(h_factor * spacing[0]) if np.all(spacing == spacing[0]) else None,
    )
