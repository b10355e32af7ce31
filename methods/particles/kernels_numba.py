"""Compiled (numba) kernels for explicit Euler on a linear semi-discrete system.

One step of explicit Euler on :math:`\\dot u = L u + c` is

.. math::  u^{n+1}_i = u^n_i + h\\,\\Big(\\sum_j L_{ij}\\,u^n_j + c_i\\Big),

computed here in one pass over the sparse operator per step (no temporaries), the rows
split over the cores (``numba.prange``), and many steps per call: the state alternates
between two buffers and is left in the first one. Two storage layouts (:class:`CompiledEuler`
picks one):

* **CSR** (any operator): scipy's ``indptr``, ``indices``, ``data``.
* **Blocked diagonals** (an operator with few distinct offsets ``j - i``, as a particle
  lattice in its natural order has): for row blocks of ``B`` rows,
  ``D[b, k, r] = L[i, i + off[k]]`` with ``i = b B + r`` (zero where the entry is absent),
  so the whole operator is one contiguous stream, read once per step (eight diagonals per
  pass over a block, then at most one pass each of four, two and one) while the block of
  the result stays in L2; the state lives in a zero-padded buffer, so every diagonal of
  every block is a plain vectorisable loop (a padding zero times a padding zero adds 0).
  Long blocks (16 384 rows by default: the accumulator 128 KiB, the state it reads
  ~200 KiB at 1001 x 1001) stream the operator at the core's read bandwidth (measured on
  this machine: 16 GB/s on one core against 17 GB/s for a plain sum of an array; 1024-row
  blocks reached 12.5 GB/s).

With the offsets in increasing order both layouts add the products of a row in increasing
column order starting from zero, as scipy's ``csr_matvec`` does, so a step gives the values
of ``u + h * (L @ u + c)`` up to the rounding of fused multiply-adds (contraction is the
only fast-math flag: a few units in the last place per step), and the values do not depend
on the number of threads.

Compiled with ``cache=True`` (the machine code is stored next to this module and loaded by
later processes). This module imports numba at its top: import it only where numba is
wanted (:func:`methods.particles.integrators.compiled_euler` does).
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
import numpy.typing as npt
from numba import prange
from scipy import sparse

FloatArray = npt.NDArray[np.float64]

#: floating-point flags of the kernels: fused multiply-add allowed (one rounding per product
#: and sum instead of two, 10-15 % faster here), no reassociation, so a row is still summed
#: in increasing column order
_CONTRACT = {"contract"}


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_CONTRACT)
def csr_euler(indptr, indices, data, u, c, h, steps, buf):  # pragma: no cover - compiled
    """``steps`` explicit Euler steps ``u <- u + h (L u + c)``, ``L`` in CSR; ``buf`` is
    scratch of ``u``'s size; the result is in ``u``."""
    n = u.size
    for s in range(steps):
        if s % 2 == 0:
            src, dst = u, buf
        else:
            src, dst = buf, u
        for i in prange(n):
            acc = 0.0
            for k in range(indptr[i], indptr[i + 1]):
                acc += data[k] * src[indices[k]]
            dst[i] = src[i] + h * (acc + c[i])
    if steps % 2 == 1:
        for i in prange(n):
            u[i] = buf[i]


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_CONTRACT, boundscheck=False)
def dia_euler(offsets, D, up, bp, pad, c, h, steps):  # pragma: no cover - compiled
    """``steps`` explicit Euler steps with ``L`` as blocked diagonals ``D[b, k, r]`` (see the
    module); ``up`` holds the state at ``pad:pad + n`` between zero pads, ``bp`` is scratch
    of the same layout; the result is in ``up``."""
    n = c.size
    nd = offsets.size
    nb, B = D.shape[0], D.shape[2]
    for s in range(steps):
        if s % 2 == 0:
            src, dst = up, bp
        else:
            src, dst = bp, up
        for b in prange(nb):
            r0 = b * B
            m = min(n, r0 + B) - r0
            base = pad + r0
            blk = D[b]
            acc = np.zeros(B)
            k = 0
            while k + 8 <= nd:  # eight diagonals per pass over the block
                d0, d1, d2, d3 = blk[k], blk[k + 1], blk[k + 2], blk[k + 3]
                d4, d5, d6, d7 = blk[k + 4], blk[k + 5], blk[k + 6], blk[k + 7]
                s0, s1 = src[base + offsets[k]:], src[base + offsets[k + 1]:]
                s2, s3 = src[base + offsets[k + 2]:], src[base + offsets[k + 3]:]
                s4, s5 = src[base + offsets[k + 4]:], src[base + offsets[k + 5]:]
                s6, s7 = src[base + offsets[k + 6]:], src[base + offsets[k + 7]:]
                for r in range(B):
                    acc[r] = (acc[r] + d0[r] * s0[r] + d1[r] * s1[r] + d2[r] * s2[r] + d3[r] * s3[r]
                              + d4[r] * s4[r] + d5[r] * s5[r] + d6[r] * s6[r] + d7[r] * s7[r])
                k += 8
            if k + 4 <= nd:  # the rest: at most one pass each of four, two and one diagonals
                d0, d1, d2, d3 = blk[k], blk[k + 1], blk[k + 2], blk[k + 3]
                s0, s1 = src[base + offsets[k]:], src[base + offsets[k + 1]:]
                s2, s3 = src[base + offsets[k + 2]:], src[base + offsets[k + 3]:]
                for r in range(B):
                    acc[r] = acc[r] + d0[r] * s0[r] + d1[r] * s1[r] + d2[r] * s2[r] + d3[r] * s3[r]
                k += 4
            if k + 2 <= nd:
                d0, d1 = blk[k], blk[k + 1]
                s0, s1 = src[base + offsets[k]:], src[base + offsets[k + 1]:]
                for r in range(B):
                    acc[r] = acc[r] + d0[r] * s0[r] + d1[r] * s1[r]
                k += 2
            if k < nd:
                d0, s0 = blk[k], src[base + offsets[k]:]
                for r in range(B):
                    acc[r] = acc[r] + d0[r] * s0[r]
            sb, cb, db = src[base:base + m], c[r0:r0 + m], dst[base:base + m]
            for r in range(m):
                db[r] = sb[r] + h * (acc[r] + cb[r])
    if steps % 2 == 1:
        n_all = up.size
        for i in prange(n_all):
            up[i] = bp[i]


class CompiledEuler:
    """Explicit Euler steps of ``du/dt = L u + c`` by the compiled kernels.

    Blocked diagonals when they store at most ``dia_fill`` times the non-zeros, else CSR.
    The row blocks (at most ``block`` rows, a multiple of 8) are as many as a multiple of the
    thread count, so the threads get equal contiguous shares.
    """

    def __init__(self, L: sparse.spmatrix, dia_fill: float = 1.5, block: int = 16384) -> None:
        A = sparse.csr_matrix(L, dtype=np.float64, copy=True)
        A.sum_duplicates()
        A.sort_indices()
        self.n = n = A.shape[0]
        self.nnz = A.nnz
        rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(A.indptr))
        offs = A.indices.astype(np.int64) - rows
        offsets = np.unique(offs)
        self.format = "dia" if n and offsets.size * n <= dia_fill * max(A.nnz, 1) else "csr"
        if self.format == "dia":
            threads = numba.get_num_threads()
            nb = threads * max(1, math.ceil(n / (threads * block)))
            B = 8 * math.ceil(n / nb / 8)
            nb = math.ceil(n / B)
            D = np.zeros((nb, offsets.size, B))
            D[rows // B, np.searchsorted(offsets, offs), rows % B] = A.data
            # pads: every diagonal of every block reads inside the buffer
            self.pad = int(max(-offsets.min(), 0)) + 8
            self.size = nb * B + int(max(offsets.max(), 0)) + 2 * self.pad
            self.offsets, self.D = offsets, D
            self._bytes = D.nbytes + offsets.nbytes
        else:
            # unsigned column indices: numba then skips the negative-index wraparound test
            # (twice as fast); the row pointers as intp
            self.indptr = A.indptr.astype(np.intp)
            self.indices = A.indices.astype(np.uint32 if n < 2**32 else np.uint64)
            self.data = A.data
            self._bytes = self.data.nbytes + self.indices.nbytes + self.indptr.nbytes
        self.threads = ThreadChooser()

    @property
    def bytes_moved(self) -> int:
        """Bytes a step reads and writes at least once (operator, ``u``, ``c``, the result and
        its write-allocate read)."""
        return int(self._bytes + 4 * 8 * self.n)

    def run(self, u: FloatArray, c: FloatArray, h: float, steps: int) -> FloatArray:
        """``steps`` steps of size ``h`` from ``u`` (returns a new array; ``u`` untouched)."""
        c = np.ascontiguousarray(c, dtype=np.float64)
        if self.format == "csr":
            out = np.array(u, dtype=np.float64)
            csr_euler(self.indptr, self.indices, self.data, out, c, float(h), int(steps), np.empty_like(out))
            return out
        up, bp = np.zeros(self.size), np.zeros(self.size)
        up[self.pad:self.pad + self.n] = u
        dia_euler(self.offsets, self.D, up, bp, self.pad, c, float(h), int(steps))
        return up[self.pad:self.pad + self.n].copy()

    def stepper(self, u: FloatArray):
        """A stateful stepper starting from ``u``: ``advance(c, h, steps)`` and ``value()``,
        without copying the state in and out between calls."""
        return _Stepper(self, u)

    def warm(self) -> None:
        """Compile (or load from the cache) the kernel for this operator's argument types."""
        self.run(np.zeros(self.n), np.zeros(self.n), 0.0, 0)


class ThreadChooser:
    """The thread count for the next chunk of steps, from the measured time per step.

    On a shared machine a step split over all cores waits at its end for the slowest thread,
    and a thread that shares its core with another process loses whole time slices: the
    parallel kernel can then be many times slower than one thread. So each count (all
    threads, one thread) is timed, the faster one used, and the other tried again after
    ``explore`` chunks (doubling while it keeps losing, up to 64).
    """

    def __init__(self, threads: int | None = None) -> None:
        top = numba.get_num_threads() if threads is None else int(threads)
        self.options = [top, 1] if top > 1 else [1]
        self.per_step: dict[int, float] = {}
        self.explore, self._since = 4, 0

    def best(self) -> int:
        return min(self.per_step, key=self.per_step.get) if self.per_step else self.options[0]

    def pick(self) -> int:
        for o in self.options:
            if o not in self.per_step:
                return o
        self._since += 1
        best = self.best()
        if len(self.options) > 1 and self._since >= self.explore:
            self._since = 0
            return next(o for o in self.options if o != best)
        return best

    def record(self, threads: int, seconds_per_step: float) -> None:
        before = self.best() if len(self.per_step) == len(self.options) else None
        self.per_step[threads] = seconds_per_step
        if before is not None and threads != before:  # an exploration
            self.explore = 4 if self.best() == threads else min(64, 2 * self.explore)

    def chunk(self, threads: int, target_seconds: float = 0.01) -> int:
        """Steps per call with ``threads``: about ``target_seconds`` at its last measured speed."""
        if threads not in self.per_step:
            return 4
        return max(1, int(target_seconds / max(self.per_step[threads], 1e-9)))


class _Stepper:
    def __init__(self, op: CompiledEuler, u: FloatArray) -> None:
        self.op = op
        if op.format == "csr":
            self.u = np.array(u, dtype=np.float64)
            self.buf = np.empty_like(self.u)
        else:
            self.u, self.buf = np.zeros(op.size), np.zeros(op.size)
            self.u[op.pad:op.pad + op.n] = u

    def advance(self, c: FloatArray, h: float, steps: int) -> None:
        """``steps`` steps of size ``h`` with the affine part ``c``, in chunks of about 10 ms,
        each with the thread count :class:`ThreadChooser` picks (the values do not depend on
        it: every row is summed by one thread in the same order)."""
        op, chooser = self.op, self.op.threads
        c = np.ascontiguousarray(c, dtype=np.float64)
        h = float(h)
        done = 0
        previous = numba.get_num_threads()
        try:
            while done < steps:
                nt = chooser.pick()
                k = min(chooser.chunk(nt), steps - done)
                numba.set_num_threads(nt)
                start = time.perf_counter()
                if op.format == "csr":
                    csr_euler(op.indptr, op.indices, op.data, self.u, c, h, k, self.buf)
                else:
                    dia_euler(op.offsets, op.D, self.u, self.buf, op.pad, c, h, k)
                chooser.record(nt, (time.perf_counter() - start) / k)
                done += k
        finally:
            numba.set_num_threads(previous)

    def value(self) -> FloatArray:
        op = self.op
        return self.u.copy() if op.format == "csr" else self.u[op.pad:op.pad + op.n].copy()
