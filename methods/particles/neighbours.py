"""Neighbour search: all pairs within the kernel support, as flat arrays.

One :class:`scipy.spatial.cKDTree` query (``query_pairs``, O(N log N)) gives the unordered
pairs within the largest support; pairs beyond their own support
:math:`\\kappa h_{ij}`, with :math:`h_{ij} = h_{\\mathrm{factor}}(d_i + d_j)/2`, are dropped.
The result lists every pair in both directions (unsorted: sums over neighbours are
``np.bincount`` or sparse matrices, whose COO -> CSR conversion is a counting sort).
With numba (a dependency; numpy/scipy are the fallback) the pair arrays and the counting
sort are compiled loops that write each output once, with the same arithmetic and order, so
the arrays are identical to the numpy ones.
"""

from __future__ import annotations

import functools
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
        sort = _compiled_csr_slots()
        if sort is not None:
            return sort(self.i, self.j, n, self.n_self)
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
    ab = tree.query_pairs(radius * (1 + 1e-12), output_type="ndarray")  # (m, 2), a < b
    uniform_h = float(h_factor * spacing[0]) if np.all(spacing == spacing[0]) else None
    n_self = n if include_self else 0
    compiled = _compiled_pair_arrays()
    if compiled is not None:
        i, j, r, xij, h, half = compiled(x, spacing, ab, h_factor, support, n_self)
    else:
        i, j, r, xij, h, half = _pair_arrays(x, spacing, ab, h_factor, support, n_self)
    return Pairs(i=i, j=j, r=r, xij=xij, h=h, n=n, half=half, uniform_h=uniform_h)


def _pair_arrays(
    x: FloatArray, spacing: FloatArray, ab: IntArray, h_factor: float, support: float, n_self: int
) -> tuple[IntArray, IntArray, FloatArray, FloatArray, FloatArray, int]:
    """The directed pair arrays ``(i, j, r, xij, h, half)`` of the unordered candidate pairs
    ``ab`` (shape ``(m, 2)``): the pairs within their own support, both directions, then the
    ``n_self`` first self pairs."""
    dim = x.shape[0]
    ab = np.ascontiguousarray(ab.T)
    a, b = ab[0], ab[1]
    hij = (0.5 * h_factor) * (spacing[a] + spacing[b])
    xab = np.empty((dim, a.size))
    for d in range(dim):  # contiguous 1D gathers, much faster than x[:, a]
        np.subtract(x[d][a], x[d][b], out=xab[d])
    rab = np.sqrt(np.einsum("dm,dm->m", xab, xab))
    keep = rab < support * hij
    if not keep.all():
        a, b, hij, xab, rab = a[keep], b[keep], hij[keep], xab[:, keep], rab[keep]
    s = np.arange(n_self)
    i = np.concatenate([a, b, s]).astype(np.intp, copy=False)
    j = np.concatenate([b, a, s]).astype(np.intp, copy=False)
    r = np.concatenate([rab, rab, np.zeros(n_self)])
    xij = np.concatenate([xab, -xab, np.zeros((dim, n_self))], axis=1)
    h = np.concatenate([hij, hij, h_factor * spacing[:n_self]])
    return i, j, r, xij, h, int(a.size)


@functools.cache
def _compiled_pair_arrays():
    """:func:`_pair_arrays` compiled by numba, on all cores (None without numba): the same
    arithmetic, each output written once, without temporaries."""
    try:
        import numba
        from numba import prange
    except ImportError:  # pragma: no cover - numba is a dependency, numpy is the fallback
        return None

    @numba.njit(parallel=True, cache=True, nogil=True)
    def within(x, spacing, ab, h_factor, support, keep):  # pragma: no cover - compiled
        dim = x.shape[0]
        for k in prange(ab.shape[0]):
            a, b = ab[k, 0], ab[k, 1]
            hij = (0.5 * h_factor) * (spacing[a] + spacing[b])
            r2 = 0.0
            for d in range(dim):
                t = x[d, a] - x[d, b]
                r2 += t * t
            keep[k] = np.sqrt(r2) < support * hij

    @numba.njit(parallel=True, cache=True, nogil=True)
    def fill(x, spacing, ab, h_factor, i, j, r, xij, h):  # pragma: no cover - compiled
        dim, m = x.shape[0], ab.shape[0]
        for k in prange(m):
            a, b = ab[k, 0], ab[k, 1]
            hij = (0.5 * h_factor) * (spacing[a] + spacing[b])
            r2 = 0.0
            for d in range(dim):
                t = x[d, a] - x[d, b]
                xij[d, k] = t
                xij[d, m + k] = -t
                r2 += t * t
            rab = np.sqrt(r2)
            i[k], j[k], i[m + k], j[m + k] = a, b, b, a
            r[k], r[m + k] = rab, rab
            h[k], h[m + k] = hij, hij

    def pair_arrays(x, spacing, ab, h_factor, support, n_self):
        keep = np.empty(ab.shape[0], dtype=np.bool_)
        within(x, spacing, ab, h_factor, support, keep)
        if not keep.all():
            ab = ab[keep]
        m, dim, tot = ab.shape[0], x.shape[0], 2 * ab.shape[0] + n_self
        i, j = np.empty(tot, dtype=np.intp), np.empty(tot, dtype=np.intp)
        r, xij, h = np.empty(tot), np.empty((dim, tot)), np.empty(tot)
        fill(x, spacing, ab, h_factor, i, j, r, xij, h)
        s = np.arange(n_self)
        i[2 * m :], j[2 * m :], r[2 * m :], xij[:, 2 * m :] = s, s, 0.0, 0.0
        h[2 * m :] = h_factor * spacing[:n_self]
        return i, j, r, xij, h, m

    return pair_arrays


@functools.cache
def _compiled_csr_slots():
    """The counting sort of :attr:`Pairs.pattern` compiled by numba (None without numba).

    The same CSR as scipy's COO -> CSR of the off-diagonal pairs followed by the diagonal:
    in each row the pairs in their order, the diagonal last; a self pair shares the diagonal slot.
    """
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency, scipy is the fallback
        return None

    @numba.njit(cache=True, nogil=True)
    def fill(i, j, indptr, indices, pair_slot, diag_slot):  # pragma: no cover - compiled
        m, n = i.size, diag_slot.size
        indptr[:] = 0
        for k in range(m):
            if i[k] != j[k]:
                indptr[i[k] + 1] += 1
        for r in range(n):
            indptr[r + 1] += indptr[r] + 1
        nxt = indptr[:-1].astype(np.int64)
        for k in range(m):
            r = i[k]
            if r != j[k]:
                e = nxt[r]
                nxt[r] = e + 1
                pair_slot[k] = e
                indices[e] = j[k]
        for r in range(n):
            e = nxt[r]
            diag_slot[r] = e
            indices[e] = r
        for k in range(m):
            if i[k] == j[k]:
                pair_slot[k] = diag_slot[i[k]]

    def csr_slots(i: IntArray, j: IntArray, n: int, n_self: int) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        nnz = i.size - n_self + n
        itype = np.int32 if nnz < 2**31 - 1 else np.int64
        indptr, indices = np.empty(n + 1, dtype=itype), np.empty(nnz, dtype=itype)
        pair_slot, diag_slot = np.empty(i.size, dtype=np.intp), np.empty(n, dtype=np.intp)
        fill(i, j, indptr, indices, pair_slot, diag_slot)
        return indptr, indices, pair_slot, diag_slot

    return csr_slots
