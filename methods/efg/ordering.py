"""Fill-reducing orderings of EFG's sparse systems for SuperLU.

An MLS stencil couples every node with some 20-50 neighbours, so the backward-Euler saddle
point ``[[A, s C^T], [s C, 0]]`` of the plate has about 47 non-zeros a row. SuperLU's own column
orderings (``MMD_ATA``, ``COLAMD``) are minimum-degree heuristics, which carry no fill bound
in 2D; a geometric nested dissection of the nodes (George, SIAM J. Numer. Anal. 10 (1973) 345)
fills ``O(n log n)`` and factorises in ``O(n^1.5)``. :func:`nested_dissection` orders the nodes
so, the multipliers after all of them (their pivots are then the negative definite Schur
complement ``-C A^-1 C^T``, not zeros), and :class:`PermutedLU` hands SuperLU the permuted
matrix with its column order kept (``NATURAL``) and diagonal pivots preferred (``SymmetricMode``,
threshold 0.01: with 0 the saddle point is unstable, residuals 1e1-1e17).

Measured on the plate's system (``benchmarks/bench_efg.py``, 101 to 201 nodes a side): 20-30 %
less fill than ``MMD_ATA``, factorisation 1.8-2.6 times and a solve (one step) 1.2-1.9 times faster.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

#: the orderings of ``efg``'s ``ordering`` parameter
ORDERINGS = ("nested-dissection", "mmd_ata", "colamd")
#: parts of at most this many vertices keep their own order (below it a split saves no fill)
LEAF = 64
#: SuperLU's diagonal pivot threshold for the permuted system: the diagonal is taken while it is
#: at least this fraction of its column's largest entry
DIAG_PIVOT_THRESH = 0.01


def nested_dissection(graph: sp.spmatrix, xy: FloatArray, leaf: int = LEAF) -> IntArray:
    """A geometric nested-dissection order of the vertices of ``graph`` (a symmetric pattern) at
    the points ``xy`` (``(d, n)``).

    Each part is split at the median of its longer extent; the vertices of the lower half that
    touch the upper half are the separator, ordered after both halves, recursively; parts of at
    most ``leaf`` vertices keep their order. Returns a permutation of ``0 .. n-1``.
    """
    graph = sp.csr_matrix(graph)
    n = graph.shape[0]
    xy = np.asarray(xy, dtype=float).reshape(-1, n)
    upper = np.zeros(n, dtype=bool)
    out: list[IntArray] = []
    stack: list[tuple[IntArray, bool]] = [(np.arange(n), False)]
    while stack:  # depth first: lower half, upper half, then the separator (pushed in reverse)
        idx, emit = stack.pop()
        if emit or idx.size <= leaf:
            out.append(idx)
            continue
        c = xy[:, idx]
        axis = int(np.argmax(c.max(axis=1) - c.min(axis=1)))
        low = c[axis] < np.median(c[axis])
        lower, higher = idx[low], idx[~low]
        if lower.size == 0 or higher.size == 0:
            out.append(idx)
            continue
        upper[higher] = True
        part = graph[lower]
        rows = np.repeat(np.arange(lower.size), np.diff(part.indptr))
        touches = np.zeros(lower.size, dtype=bool)
        touches[rows[upper[part.indices]]] = True
        upper[higher] = False
        stack += [(lower[touches], True), (higher, False), (lower[~touches], False)]
    return np.concatenate(out) if out else np.arange(0)


def system_order(S: sp.spmatrix, nodes: FloatArray) -> IntArray:
    """The symmetric permutation of a system whose first ``nodes.shape[1]`` rows are the nodes
    (any further rows, the multipliers, stay after them): :func:`nested_dissection` of the graph
    of the node block."""
    n = np.shape(nodes)[-1]
    A = abs(sp.csr_matrix(S)[:n, :n])
    return np.concatenate([nested_dissection((A + A.T).tocsr(), nodes), np.arange(n, S.shape[0])])


class PermutedLU:
    """SuperLU of ``S[p][:, p]`` in the order ``p`` (kept: ``NATURAL`` columns, diagonal pivots
    preferred); :meth:`solve` solves ``S x = b`` as SuperLU's factors do."""

    def __init__(self, S: sp.spmatrix, p: IntArray) -> None:
        self.p = np.asarray(p)
        S = sp.csr_matrix(S)
        self.lu = spla.splu(S[self.p][:, self.p].tocsc(), permc_spec="NATURAL",
                            diag_pivot_thresh=DIAG_PIVOT_THRESH, options={"SymmetricMode": True})

    @property
    def nnz(self) -> int:
        """Entries of the factors ``L`` and ``U``."""
        return int(self.lu.L.nnz + self.lu.U.nnz)

    def solve(self, b: FloatArray) -> FloatArray:
        x = np.empty_like(np.asarray(b, dtype=float))
        x[self.p] = self.lu.solve(np.asarray(b, dtype=float)[self.p])
        return x


def factorize(S: sp.spmatrix, ordering: str, order: IntArray | None = None) -> Any:
    """SuperLU of ``S`` with ``ordering`` (one of :data:`ORDERINGS`); ``order`` is the
    nested-dissection permutation (:func:`system_order`) for ``"nested-dissection"``."""
    if ordering == "nested-dissection":
        if order is None:
            raise ValueError("efg: the nested-dissection ordering needs the order of the system's rows")
        return PermutedLU(S, order)
    return spla.splu(sp.csc_matrix(S), permc_spec=ordering.upper())
