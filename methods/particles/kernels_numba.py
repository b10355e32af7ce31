"""Compiled (numba) kernels for explicit Euler on a linear semi-discrete system.

One step of explicit Euler on :math:`\\dot u = L u + c` is

.. math::  u^{n+1}_i = u^n_i + h\\,\\Big(\\sum_j L_{ij}\\,u^n_j + c_i\\Big),

computed here in one pass over the sparse operator per step (no temporaries), the rows
split over the cores (``numba.prange``), and many steps per call: the state alternates
between two buffers and is left in the first one. Two storage layouts (:class:`CompiledEuler`
picks one):

* **CSR** (any operator): scipy's ``indptr``, ``indices``, ``data``.
* **Row segments** (an operator with few distinct offsets ``j - i``, as a particle lattice
  in its natural order has). A lattice operator repeats itself: along a line of particles
  away from the boundary every row is the same stencil, so a run of equal rows is stored
  once (its non-zero weights) and applied to the run in tiles of 512 rows, the weights in
  registers (format ``"stencil"``: at 1001 x 1001 the plate's 41-point operator, 327 MB as
  diagonals, takes 3.6 MB, nearly all of it the 0.8 % of rows near the sides, and a step
  moves little more than its four vectors, 32 MB). The other rows are blocked diagonals,
  ``coef[c0 + k m + r] = L[i, i + off[k]]`` for the block's ``m`` rows ``i = r0 + r``
  (zero where absent): one contiguous stream, read once per step, eight diagonals per
  pass over the block while its result stays in L2 (format ``"dia"`` when no run is
  shared). The state lives in a zero-padded buffer, so every
  diagonal of every segment is a plain vectorisable loop.

With the offsets in increasing order all segments add the products of a row in increasing
column order starting from zero, as scipy's ``csr_matvec`` does, so a step gives the values
of ``u + h * (L @ u + c)`` up to the rounding of fused multiply-adds (contraction is the
only fast-math flag: a few units in the last place per step), and the values do not depend
on the number of threads.

Compiled with ``cache=True`` (the machine code is stored next to this module and loaded by
later processes). This module imports numba at its top: import it only where numba is
wanted (:func:`methods.particles.integrators.compiled_euler` does).
"""

from __future__ import annotations

import functools
import math
import time
import types

import numba
import numpy as np
import numpy.typing as npt
from numba import prange
from scipy import sparse

from .lanczos import START_LEVELS, START_POWER, lanczos_status, largest_weight

FloatArray = npt.NDArray[np.float64]

#: floating-point flags of the kernels: fused multiply-add allowed (one rounding per product
#: and sum instead of two; its gain is measured by section 4 of ``benchmarks/bench_particles.py``),
#: no reassociation, so a row is still summed in increasing column order
_CONTRACT = {"contract"}


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_CONTRACT)
def csr_euler(indptr, indices, data, u, C, h, steps, buf):  # pragma: no cover - compiled
    """``steps`` explicit Euler steps ``u <- u + h (L u + c)``, ``L`` in CSR, ``c`` the row
    ``s % len(C)`` of ``C`` at step ``s`` (one row: constant); ``buf`` is scratch of ``u``'s
    size; the result is in ``u``."""
    n = u.size
    for s in range(steps):
        c = C[s % C.shape[0]]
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


@numba.njit(cache=True, nogil=True)
def row_runs(D, rtol):  # pragma: no cover - compiled
    """Starts of the runs of consecutive rows of ``D`` (rows: the entries of a row on the common
    offsets) that agree with the run's first row to ``rtol`` times its largest magnitude; the
    last entry is ``n``."""
    n, nd = D.shape
    starts = [0]
    first = 0
    tol = rtol * np.abs(D[0]).max() if n else 0.0
    for i in range(1, n):
        for k in range(nd):
            if not abs(D[i, k] - D[first, k]) <= tol:  # (a NaN is never equal)
                first = i
                starts.append(i)
                tol = rtol * np.abs(D[i]).max()
                break
    starts.append(n)
    return np.array(starts, dtype=np.int64)


# One pass of the row loop over eight, four, two or one diagonals: ``acc[r] += sum_q w_q src[base + off_q + r]``,
# products added in increasing offset order (a chain of fused multiply-adds). ``_shared*``:
# one weight per diagonal (a run of equal rows); ``_own*``: a weight per row, ``coef[j + q rs + r]``.
@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _shared8(acc, mt, src, base, offs, k, coef, j):  # pragma: no cover - compiled
    w0, w1, w2, w3 = coef[j], coef[j + 1], coef[j + 2], coef[j + 3]
    w4, w5, w6, w7 = coef[j + 4], coef[j + 5], coef[j + 6], coef[j + 7]
    s0, s1, s2, s3 = src[base + offs[k]:], src[base + offs[k + 1]:], src[base + offs[k + 2]:], src[base + offs[k + 3]:]
    s4, s5, s6, s7 = src[base + offs[k + 4]:], src[base + offs[k + 5]:], src[base + offs[k + 6]:], src[base + offs[k + 7]:]
    for r in range(mt):
        acc[r] = (acc[r] + w0 * s0[r] + w1 * s1[r] + w2 * s2[r] + w3 * s3[r]
                  + w4 * s4[r] + w5 * s5[r] + w6 * s6[r] + w7 * s7[r])


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _shared4(acc, mt, src, base, offs, k, coef, j):  # pragma: no cover - compiled
    w0, w1, w2, w3 = coef[j], coef[j + 1], coef[j + 2], coef[j + 3]
    s0, s1, s2, s3 = src[base + offs[k]:], src[base + offs[k + 1]:], src[base + offs[k + 2]:], src[base + offs[k + 3]:]
    for r in range(mt):
        acc[r] = acc[r] + w0 * s0[r] + w1 * s1[r] + w2 * s2[r] + w3 * s3[r]


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _shared2(acc, mt, src, base, offs, k, coef, j):  # pragma: no cover - compiled
    w0, w1 = coef[j], coef[j + 1]
    s0, s1 = src[base + offs[k]:], src[base + offs[k + 1]:]
    for r in range(mt):
        acc[r] = acc[r] + w0 * s0[r] + w1 * s1[r]


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _shared1(acc, mt, src, base, offs, k, coef, j):  # pragma: no cover - compiled
    w0, s0 = coef[j], src[base + offs[k]:]
    for r in range(mt):
        acc[r] = acc[r] + w0 * s0[r]


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _own8(acc, mt, src, base, offs, k, coef, j, rs):  # pragma: no cover - compiled
    d0, d1, d2, d3 = coef[j:], coef[j + rs:], coef[j + 2 * rs:], coef[j + 3 * rs:]
    d4, d5, d6, d7 = coef[j + 4 * rs:], coef[j + 5 * rs:], coef[j + 6 * rs:], coef[j + 7 * rs:]
    s0, s1, s2, s3 = src[base + offs[k]:], src[base + offs[k + 1]:], src[base + offs[k + 2]:], src[base + offs[k + 3]:]
    s4, s5, s6, s7 = src[base + offs[k + 4]:], src[base + offs[k + 5]:], src[base + offs[k + 6]:], src[base + offs[k + 7]:]
    for r in range(mt):
        acc[r] = (acc[r] + d0[r] * s0[r] + d1[r] * s1[r] + d2[r] * s2[r] + d3[r] * s3[r]
                  + d4[r] * s4[r] + d5[r] * s5[r] + d6[r] * s6[r] + d7[r] * s7[r])


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _own4(acc, mt, src, base, offs, k, coef, j, rs):  # pragma: no cover - compiled
    d0, d1, d2, d3 = coef[j:], coef[j + rs:], coef[j + 2 * rs:], coef[j + 3 * rs:]
    s0, s1, s2, s3 = src[base + offs[k]:], src[base + offs[k + 1]:], src[base + offs[k + 2]:], src[base + offs[k + 3]:]
    for r in range(mt):
        acc[r] = acc[r] + d0[r] * s0[r] + d1[r] * s1[r] + d2[r] * s2[r] + d3[r] * s3[r]


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _own2(acc, mt, src, base, offs, k, coef, j, rs):  # pragma: no cover - compiled
    d0, d1 = coef[j:], coef[j + rs:]
    s0, s1 = src[base + offs[k]:], src[base + offs[k + 1]:]
    for r in range(mt):
        acc[r] = acc[r] + d0[r] * s0[r] + d1[r] * s1[r]


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _own1(acc, mt, src, base, offs, k, coef, j, rs):  # pragma: no cover - compiled
    d0, s0 = coef[j:], src[base + offs[k]:]
    for r in range(mt):
        acc[r] = acc[r] + d0[r] * s0[r]


@numba.njit(inline="always", fastmath=_CONTRACT, boundscheck=False)
def _tile(acc, mt, src, base, offs, coef, k0, k1, c0, rs, t0):  # pragma: no cover - compiled
    """``acc[r] = sum_k w_k src[base + offs[k] + r]`` for the ``mt`` rows of a tile starting ``t0`` rows
    into its segment (offsets ``k0:k1``, weights from ``c0``, ``rs`` rows a diagonal or 0 when shared),
    eight diagonals a pass, in increasing offset order."""
    for r in range(mt):
        acc[r] = 0.0
    k = k0
    if rs == 0:
        while k + 8 <= k1:
            _shared8(acc, mt, src, base, offs, k, coef, c0 + k - k0)
            k += 8
        if k + 4 <= k1:
            _shared4(acc, mt, src, base, offs, k, coef, c0 + k - k0)
            k += 4
        if k + 2 <= k1:
            _shared2(acc, mt, src, base, offs, k, coef, c0 + k - k0)
            k += 2
        if k < k1:
            _shared1(acc, mt, src, base, offs, k, coef, c0 + k - k0)
    else:
        while k + 8 <= k1:
            _own8(acc, mt, src, base, offs, k, coef, c0 + (k - k0) * rs + t0, rs)
            k += 8
        if k + 4 <= k1:
            _own4(acc, mt, src, base, offs, k, coef, c0 + (k - k0) * rs + t0, rs)
            k += 4
        if k + 2 <= k1:
            _own2(acc, mt, src, base, offs, k, coef, c0 + (k - k0) * rs + t0, rs)
            k += 2
        if k < k1:
            _own1(acc, mt, src, base, offs, k, coef, c0 + (k - k0) * rs + t0, rs)


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_CONTRACT, boundscheck=False)
def segment_euler(seg, groups, offs, coef, up, bp, pad, C, h, steps, tile, acc_size):  # pragma: no cover - compiled
    """``steps`` explicit Euler steps with ``L`` as row segments (see :class:`CompiledEuler`):
    segment ``q`` is rows ``r0 = seg[q, 0]`` to ``r0 + m`` (``m = seg[q, 1]``) on the offsets
    ``offs[k0:k1]`` (``seg[q, 2:4]``), with the weight of row ``r0 + r`` on offset ``k`` at
    ``coef[c0 + (k - k0) * rs + r]`` (``c0, rs = seg[q, 4:6]``; ``rs = 0``: the rows share
    their weights). The thread group ``g`` takes segments ``groups[g]`` to
    ``groups[g + 1]``. ``up`` holds the state at ``pad:pad + n`` between zero pads, ``bp`` is
    scratch of the same layout; the result is in ``up``."""
    ng = groups.size - 1
    for s in range(steps):
        c = C[s % C.shape[0]]
        if s % 2 == 0:
            src, dst = up, bp
        else:
            src, dst = bp, up
        for g in prange(ng):
            acc = np.empty(acc_size)
            for q in range(groups[g], groups[g + 1]):
                r0, m, k0, k1, c0, rs = seg[q, 0], seg[q, 1], seg[q, 2], seg[q, 3], seg[q, 4], seg[q, 5]
                step = tile if rs == 0 else m  # rows of their own: the whole segment at once
                for t0 in range(0, m, step):
                    mt = min(step, m - t0)
                    base = pad + r0 + t0
                    _tile(acc, mt, src, base, offs, coef, k0, k1, c0, rs, t0)
                    sb, cb, db = src[base:base + mt], c[r0 + t0:r0 + t0 + mt], dst[base:base + mt]
                    for r in range(mt):
                        db[r] = sb[r] + h * (acc[r] + cb[r])
    if steps % 2 == 1:
        for i in prange(up.size):
            up[i] = bp[i]


def _one_thread(kernel, **flags):
    """``kernel``'s loops compiled without ``parallel=True`` (``prange`` runs as ``range``), under a
    name of its own (its own cache file): on one thread the same arithmetic, in the same order, but
    without the parallel region's launch at every step, about 0.6 us (on the slab's 120 particles a
    step takes 0.22 us instead of 0.86 us; on 6000 and more the two are alike)."""
    py = kernel.py_func
    fn = types.FunctionType(py.__code__, py.__globals__, py.__name__ + "_one_thread", py.__defaults__, py.__closure__)
    fn.__qualname__ = py.__qualname__ + "_one_thread"
    fn.__doc__ = py.__doc__
    return numba.njit(cache=True, nogil=True, **flags)(fn)


csr_euler_one_thread = _one_thread(csr_euler, fastmath=_CONTRACT)
segment_euler_one_thread = _one_thread(segment_euler, fastmath=_CONTRACT, boundscheck=False)


@numba.njit(cache=True, nogil=True)
def _disc_ends(d, radius):  # pragma: no cover - compiled
    """``(min(d - radius), max(d + radius))`` over the rows."""
    lo, hi = np.inf, -np.inf
    for i in range(d.size):
        lo = min(lo, d[i] - radius[i])
        hi = max(hi, d[i] + radius[i])
    return lo, hi


@numba.njit(parallel=True, cache=True, nogil=True)
def csr_gershgorin(indptr, indices, data, nt):  # pragma: no cover - compiled
    """The ends of the Gershgorin discs of the symmetric part ``(L + L^T)/2`` of a CSR ``L``:
    centres ``L_ii``, radii ``(sum_j |L_ij| + sum_j |L_ji|) / 2`` over ``j != i``, in one pass over
    ``L``, the rows split over the ``nt`` threads (each adds its column sums into a vector of its own)."""
    n = indptr.size - 1
    d, radius = np.zeros(n), np.zeros(n)
    cols = np.zeros((nt, n))
    size = (n + nt - 1) // nt
    for t in prange(nt):
        mine = cols[numba.get_thread_id()]
        for i in range(t * size, min(n, (t + 1) * size)):
            for k in range(indptr[i], indptr[i + 1]):
                j = indices[k]
                if j == i:
                    d[i] += data[k]
                else:
                    a = 0.5 * abs(data[k])
                    radius[i] += a
                    mine[j] += a
    for t in range(nt):
        radius += cols[t]
    return _disc_ends(d, radius)


@numba.njit(parallel=True, cache=True, nogil=True)
def segment_gershgorin(seg, offs, coef, n, nt):  # pragma: no cover - compiled
    """:func:`csr_gershgorin` of an operator stored as row segments: a shared segment adds its
    few weights to whole ranges of rows and columns (a difference array, summed once), rows of
    their own one by one, the segments split over the threads (disjoint rows; each thread adds its
    column sums into a vector of its own); the cost is one pass over ``n`` plus the stored weights."""
    d, radius = np.zeros(n), np.zeros(n)
    cols = np.zeros((nt, n))
    dd, dr = np.zeros(n + 1), np.zeros(n + 1)  # range adds: += at the start, -= past the end
    for q in range(seg.shape[0]):  # the shared segments: a few weights each, on one thread
        r0, m, k0, k1, c0, rs = seg[q, 0], seg[q, 1], seg[q, 2], seg[q, 3], seg[q, 4], seg[q, 5]
        if rs != 0:
            continue
        for k in range(k0, k1):
            off = offs[k]
            w = coef[c0 + k - k0]
            if off == 0:
                dd[r0] += w
                dd[r0 + m] -= w
            elif w != 0.0:
                a = 0.5 * abs(w)
                dr[r0] += a  # the rows r0 .. r0 + m - 1
                dr[r0 + m] -= a
                c_lo, c_hi = max(r0 + off, 0), min(r0 + m + off, n)  # their columns r0 + off .. r0 + m - 1 + off
                if c_hi > c_lo:  # (a weight below the run's rtol may stand for a column past an end)
                    dr[c_lo] += a
                    dr[c_hi] -= a
    for q in prange(seg.shape[0]):  # the rows with weights of their own
        r0, m, k0, k1, c0, rs = seg[q, 0], seg[q, 1], seg[q, 2], seg[q, 3], seg[q, 4], seg[q, 5]
        if rs == 0:
            continue
        mine = cols[numba.get_thread_id()]
        for k in range(k0, k1):
            off = offs[k]
            w = coef[c0 + (k - k0) * rs:]
            if off == 0:
                for r in range(m):
                    d[r0 + r] += w[r]
                continue
            # the rows whose column r0 + r + off lies in the operator (outside it the stored weights
            # are zeros): a loop without branches, which vectorises
            lo, hi = max(0, -(r0 + off)), min(m, n - r0 - off)
            if hi <= lo:
                continue
            ws, row, col = w[lo:hi], radius[r0 + lo:r0 + hi], mine[r0 + lo + off:r0 + hi + off]
            for r in range(hi - lo):
                row[r] += 0.5 * abs(ws[r])
            for r in range(hi - lo):
                col[r] += 0.5 * abs(ws[r])
    acc_d = acc_r = 0.0
    for i in range(n):
        acc_d += dd[i]
        acc_r += dr[i]
        s = acc_r
        for t in range(nt):
            s += cols[t, i]
        d[i] += acc_d
        radius[i] += s
    return _disc_ends(d, radius)


# -- Lanczos products ---------------------------------------------------------------------------
# One Lanczos step on M = I + h L (or on the symmetric part, I + h (L + L^T)/2) with the vectors kept
# unnormalised, v_j = p / c: the product writes g = M v_j - b_{j-1} v_{j-1} over v_{j-1}'s storage q
# (coefficients inv_c = 1/c_j and bc = b_{j-1}/c_{j-1}) and returns the sums p . g and q_old . g; the
# orthogonalisation q <- g - (a/c_j) p then returns |q|^2 = b_j^2, q being p_{j+1} with c_{j+1} = b_j.
# Two passes over the vectors a step, besides the operator: the cost of about one Euler step.
#: rows a partial sum of the CSR passes, their orthogonalisation's and the start's (fixed: the sums do not
#: depend on the number of threads; on row segments a layout's thread groups, fixed when it is built, hold
#: the partial sums)
LANCZOS_CHUNK = 2048
#: the Lanczos passes may also reassociate sums: their dot products are then vectorised, not a
#: chain of dependent adds (a pass over 25 000 rows: 38 -> 8 us), and their values, the
#: estimate's, are those of one fixed order on the machine (still not of the thread count); not the CSR
#: product (:func:`csr_lanczos`), whose row sums it vectorises by gathers, slower than the scalar loop
#: (:func:`csr_lanczos_symmetric_part`, which also scatters ``L^T p``, keeps it: the same rows and time
#: without it, 1.15-1.19 Euler steps a step on msph's jittered sets, 161 to 641 a side)
_LANCZOS_FLAGS = {"contract", "reassoc"}


@numba.njit(inline="always", fastmath=_LANCZOS_FLAGS)
def _lanczos_rows(ps, qs, fs, hh, inv_c, bc, m, d1, d2):  # pragma: no cover - compiled
    """The product's update of ``m`` rows, ``q <- (p + hh f) inv_c - bc q`` (``f`` the rows of the
    operator's product); returns ``(d1 + p . q_new, d2 + q_old . q_new)``, their terms added in row order."""
    for i in range(m):
        old = qs[i]
        new = (ps[i] + hh * fs[i]) * inv_c - bc * old
        qs[i] = new
        d1 += ps[i] * new
        d2 += old * new
    return d1, d2


@numba.njit(inline="always")
def _pair_sums(part):  # pragma: no cover - compiled
    """The partial sums ``part[j] = (d1, d2)`` added in the order of ``j``."""
    d1 = d2 = 0.0
    for j in range(part.shape[0]):
        d1 += part[j, 0]
        d2 += part[j, 1]
    return d1, d2


@numba.njit(inline="always")
def _ordered_sum(part):  # pragma: no cover - compiled
    """The partial sums ``part[j]`` added in the order of ``j`` (a pass's sums do not depend on the thread count)."""
    ss = 0.0
    for j in range(part.shape[0]):
        ss += part[j]
    return ss


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_CONTRACT)
def csr_lanczos(indptr, indices, data, h, p, q, inv_c, bc):  # pragma: no cover - compiled
    """``q <- (p + h L p) inv_c - bc q`` (``L`` in CSR); returns ``(p . q_new, q_old . q_new)``.

    Without reassociation (unlike the other Lanczos passes): with it the row sums are vectorised by
    gathers, and a step took 1.09-1.15 Euler steps of the same layout where it takes 0.92-0.98 without
    (msph's jittered 161 x 161 set in CSR, 16 non-zeros a row); the two dot products are two adds a row."""
    n = indptr.size - 1
    nch = (n + LANCZOS_CHUNK - 1) // LANCZOS_CHUNK
    part = np.zeros((nch, 2))
    for ch in prange(nch):
        d1 = d2 = 0.0
        for i in range(ch * LANCZOS_CHUNK, min(n, (ch + 1) * LANCZOS_CHUNK)):
            acc = 0.0
            for k in range(indptr[i], indptr[i + 1]):
                acc += data[k] * p[indices[k]]
            # (the update of _lanczos_rows, row by row: a chunk's products gathered first into an
            # array, as it takes them, sum in another order)
            old = q[i]
            new = (p[i] + h * acc) * inv_c - bc * old
            q[i] = new
            d1 += p[i] * new
            d2 += old * new
        part[ch, 0], part[ch, 1] = d1, d2
    return _pair_sums(part)


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_LANCZOS_FLAGS)
def csr_lanczos_symmetric_part(indptr, indices, data, h, p, q, inv_c, bc, f, t):  # pragma: no cover - compiled
    """:func:`csr_lanczos` on ``(L + L^T)/2``: each of the ``len(t)`` shares of rows puts its rows of
    ``L p`` into ``f`` and scatters its part of ``L^T p`` into its own row of ``t``; then the
    combination ``q <- (p + h (f + sum t)/2) inv_c - bc q``."""
    n = indptr.size - 1
    shares = t.shape[0]
    for g in prange(shares):
        tg = t[g]
        for i in range(tg.size):
            tg[i] = 0.0
        for i in range(g * n // shares, (g + 1) * n // shares):
            acc = 0.0
            pi = p[i]
            for k in range(indptr[i], indptr[i + 1]):
                j = indices[k]
                acc += data[k] * p[j]
                tg[j] += data[k] * pi
            f[i] = acc
    return _combine(p, q, f, t, 0.5 * h, inv_c, bc, 0, n)


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_LANCZOS_FLAGS)
def _combine(p, q, f, t, hh, inv_c, bc, lo, hi):  # pragma: no cover - compiled
    """``q <- (p + hh (f + sum_g t[g])) inv_c - bc q`` on ``lo:hi``; returns ``(p . q_new, q_old . q_new)``
    there."""
    nch = (hi - lo + LANCZOS_CHUNK - 1) // LANCZOS_CHUNK
    part = np.zeros((nch, 2))
    for ch in prange(nch):
        i0 = lo + ch * LANCZOS_CHUNK
        i1 = min(hi, i0 + LANCZOS_CHUNK)
        fs = f[i0:i1]  # (views: no index wraparound tests, vectorised)
        for g in range(t.shape[0]):
            tg = t[g, i0:i1]
            for i in range(i1 - i0):
                fs[i] += tg[i]
        part[ch, 0], part[ch, 1] = _lanczos_rows(p[i0:i1], q[i0:i1], fs, hh, inv_c, bc, i1 - i0, 0.0, 0.0)
    return _pair_sums(part)


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_LANCZOS_FLAGS, boundscheck=False)
def segment_lanczos(seg, groups, offs, coef, pad, h, p, q, inv_c, bc, tile, acc_size):  # pragma: no cover - compiled
    """:func:`csr_lanczos` with ``L`` as row segments (padded vectors, see :func:`segment_euler`): the
    rows of each thread group in one pass, its partial sums added in the groups' order. The rows' products
    are summed in the vectors' precision (float32 vectors on float32 weights: eight lanes a vector
    instruction, not four, and no conversion of each weight; the dot products in float64)."""
    ng = groups.size - 1
    part = np.zeros((ng, 2))
    for g in prange(ng):
        acc = np.empty(acc_size, p.dtype)
        d1 = d2 = 0.0
        for s in range(groups[g], groups[g + 1]):
            r0, m, k0, k1, c0, rs = seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3], seg[s, 4], seg[s, 5]
            step = tile if rs == 0 else m
            for t0 in range(0, m, step):
                mt = min(step, m - t0)
                base = pad + r0 + t0
                _tile(acc, mt, p, base, offs, coef, k0, k1, c0, rs, t0)
                d1, d2 = _lanczos_rows(p[base:base + mt], q[base:base + mt], acc, h, inv_c, bc, mt, d1, d2)
        part[g, 0], part[g, 1] = d1, d2
    return _pair_sums(part)


@numba.njit(parallel=True, cache=True, nogil=True, fastmath=_LANCZOS_FLAGS)
def lanczos_orthogonalise(q, p, a_c, shares):  # pragma: no cover - compiled
    """``q <- q - a_c p`` on the rows ``shares[g]:shares[g + 1]`` of each share ``g``, the product pass's (its
    chunks in CSR, its thread groups on row segments: each thread updates the rows it has just written, in
    its own cache; split in chunks of their own, a step cost 1.86 Euler steps where it now costs 1.63, on the
    plate's 81 x 81 lattice); returns ``|q|^2`` there, the shares' sums added in order."""
    ns = shares.size - 1
    part = np.zeros(ns)
    for ch in prange(ns):
        i0, i1 = shares[ch], shares[ch + 1]
        qs, ps = q[i0:i1], p[i0:i1]
        ss = 0.0
        for i in range(i1 - i0):
            x = qs[i] - a_c * ps[i]
            qs[i] = x
            ss += x * x
        part[ch] = ss
    return _ordered_sum(part)


#: the start vector's generator (splitmix64, Steele, Lea & Flood 2014): a hash of the index and seed (a 32-bit
#: hash, vectorised, would take 0.6 of its time, but MurmurHash3's finaliser of ``i XOR key`` needed a margin of
#: 2.91 % and of a Weyl sequence 3.97 % in the survey, 48 seeds, where this one needs 1.37 %)
_GOLDEN, _MIX1, _MIX2 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


@numba.njit(inline="always")
def _start_key(seed):  # pragma: no cover - compiled
    """The seed's offset ``s0`` of :func:`_start_entry`."""
    return np.uint64(seed) * _MIX2


@numba.njit(inline="always")
def _start_entry(s0, i):  # pragma: no cover - compiled
    """``u_i - 1`` where ``u_i < 1/2``, else ``u_i`` (a random sign times a magnitude uniform in ``[1/2, 1]``),
    ``u_i`` uniform in ``[0, 1)``: splitmix64 of ``s0 + (i + 1) * golden`` (:func:`~.integrators.start_vector`)."""
    z = s0 + np.uint64(i + 1) * _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    z = z ^ (z >> np.uint64(31))
    u = float(z >> np.uint64(11)) * 2.0**-53
    return u - 1.0 if u < 0.5 else u


@numba.njit(fastmath=_LANCZOS_FLAGS)
def _sum_of_squares(a, lo, hi):  # pragma: no cover - compiled
    """``sum(a[lo:hi]^2)``, reassociated: vectorised, where a chain of dependent adds inside the weighted start's
    loop kept it from vectorising (:func:`segment_start` at 161 x 161 jittered: 65 -> 53 us with the power unrolled)."""
    ss = 0.0
    for i in range(lo, hi):
        ss += a[i] * a[i]
    return ss


@numba.njit(parallel=True, cache=True, nogil=True)
def start_vector(out, lo, n, seed):  # pragma: no cover - compiled
    """``out[lo + i]`` for ``i < n``: a random sign times a magnitude uniform in ``[1/2, 1]``, from splitmix64 of
    ``(seed, i)`` (:func:`_start_entry`; numpy's generator costs 2 Euler steps at 10^5 rows); returns their sum of
    squares."""
    nch = (n + LANCZOS_CHUNK - 1) // LANCZOS_CHUNK
    part = np.zeros(nch)
    key = _start_key(seed)
    for ch in prange(nch):
        ss = 0.0
        for i in range(ch * LANCZOS_CHUNK, min(n, (ch + 1) * LANCZOS_CHUNK)):
            x = _start_entry(key, i)
            out[lo + i] = x
            ss += x * x
        part[ch] = ss
    return _ordered_sum(part)


@numba.njit(inline="always")
def _start_weight(d, inv_scale, levels, power):  # pragma: no cover - compiled
    """The start's weight of a row of diagonal ``d``: ``(max(round(levels |d| / scale), 1) / levels) ** power``
    (:func:`~.integrators.start_weights`, the same operations). The default power 4 is written out, so that the
    start pass vectorises (a loop of a trip count known only at run time kept it scalar: 2.3 times slower)."""
    q = max(math.floor(levels * (abs(d) * inv_scale) + 0.5), 1.0) * (1.0 / levels)
    if power == 4:
        return ((q * q) * q) * q  # (the loop's products in its order: 1 q, then q q, ...)
    w = 1.0
    for _ in range(power):  # (an integer power: products, not pow)
        w *= q
    return w


@numba.njit(parallel=True, cache=True, nogil=True)
def segment_start(seg, groups, offs, coef, out, pad, seed, inv_scale, levels, power):  # pragma: no cover - compiled
    """:func:`start_vector` of a layout in row segments (into the padded ``out``) times each row's weight from its
    diagonal (:func:`_start_weight`), a segment at a time, each thread group's segments by one thread (the rows
    its steps then take); returns the sum of squares (the segments' in order)."""
    ns = seg.shape[0]
    part = np.zeros(ns)
    key = _start_key(seed)
    for g in prange(groups.size - 1):
        for s in range(groups[g], groups[g + 1]):
            r0, m, k0, k1, c0, rs = seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3], seg[s, 4], seg[s, 5]
            k = _last_at_most(offs, k0, k1, 0)
            os = out[pad + r0:pad + r0 + m]  # (views: no index wraparound tests, vectorised)
            if k >= k0 and offs[k] == 0 and rs != 0:  # rows of their own: a weight a row
                ds = coef[c0 + (k - k0) * rs:c0 + (k - k0) * rs + m]
                for r in range(m):
                    os[r] = _start_entry(key, r0 + r) * _start_weight(ds[r], inv_scale, levels, power)
            else:  # a shared pattern's diagonal, or none
                w = _start_weight(coef[c0 + k - k0] if k >= k0 and offs[k] == 0 else 0.0, inv_scale, levels, power)
                for r in range(m):
                    os[r] = _start_entry(key, r0 + r) * w
            part[s] = _sum_of_squares(os, 0, m)
    return _ordered_sum(part)


@numba.njit(parallel=True, cache=True, nogil=True)
def csr_start(indptr, indices, data, out, seed, inv_scale, levels, power):  # pragma: no cover - compiled
    """:func:`segment_start` of a CSR layout (its columns sorted in each row: the diagonal by bisection)."""
    n = indptr.size - 1
    nch = (n + LANCZOS_CHUNK - 1) // LANCZOS_CHUNK
    part = np.zeros(nch)
    key = _start_key(seed)
    for ch in prange(nch):
        i0, i1 = ch * LANCZOS_CHUNK, min(n, (ch + 1) * LANCZOS_CHUNK)
        for i in range(i0, i1):
            k = _last_at_most(indices, indptr[i], indptr[i + 1], i)
            d = data[k] if k >= indptr[i] and indices[k] == i else 0.0
            out[i] = _start_entry(key, i) * _start_weight(d, inv_scale, levels, power)
        part[ch] = _sum_of_squares(out, i0, i1)
    return _ordered_sum(part)


@numba.njit(inline="always")
def _lanczos_scalars(d1, d2, q, p, st, shares, out, j):  # pragma: no cover - compiled
    """The step's ``alpha`` and ``orth`` from the product pass's sums, the orthogonalisation pass
    (``beta``), the state ``st = (c, c_prev, b)`` moved on and the step's row ``out[j]``."""
    c, c_prev = st[0], st[1]
    a = d1 / c
    b = math.sqrt(lanczos_orthogonalise(q, p, a / c, shares))
    st[0], st[1], st[2] = b, c, b
    out[j, 0], out[j, 1], out[j, 2] = a, b, d2 / c_prev


@numba.njit(cache=True, nogil=True)
def csr_lanczos_steps(indptr, indices, data, h, pq, cur, st, symmetric_part, f, t, shares, ab, rule, k_min, rtol,
                      check, ends, work):  # pragma: no cover - compiled
    """Up to ``len(ab)`` Lanczos steps (:class:`KernelLanczos`) on a CSR operator, compiled end to end, their rows
    ``(alpha, beta, orth)`` into ``ab``; ``pq[cur]`` is ``p``, ``shares`` the orthogonalisation's rows
    (:func:`lanczos_orthogonalise`). With ``rule``, ``ab`` holds every step from the first and the steps stop by
    :func:`~.lanczos.lanczos_status` (``k_min``, ``rtol``, ``check``; ``ends``, ``work``). Returns
    ``(cur, steps taken, status)`` (status 1 also after a zero ``beta``)."""
    for j in range(ab.shape[0]):
        if st[0] == 0.0:
            return cur, j, 1
        p, q = pq[cur], pq[1 - cur]
        inv_c, bc = 1.0 / st[0], st[2] / st[1]
        if symmetric_part:
            d1, d2 = csr_lanczos_symmetric_part(indptr, indices, data, h, p, q, inv_c, bc, f, t)
        else:
            d1, d2 = csr_lanczos(indptr, indices, data, h, p, q, inv_c, bc)
        _lanczos_scalars(d1, d2, q, p, st, shares, ab, j)
        cur = 1 - cur
        if rule:
            status = lanczos_status(ab, j + 1, k_min, rtol, check, ends, work)
            if status != 0:
                return cur, j + 1, status
    return cur, ab.shape[0], 0


@numba.njit(cache=True, nogil=True)
def segment_lanczos_steps(seg, groups, offs, coef, pad, shares, h, pq, cur, st, tile, acc_size, ab, rule, k_min,
                          rtol, check, ends, work):  # pragma: no cover - compiled
    """:func:`csr_lanczos_steps` with ``L`` as row segments (padded vectors; a symmetric part is a layout
    of its own, :meth:`CompiledEuler.symmetric_part`)."""
    for j in range(ab.shape[0]):
        if st[0] == 0.0:
            return cur, j, 1
        p, q = pq[cur], pq[1 - cur]
        d1, d2 = segment_lanczos(seg, groups, offs, coef, pad, h, p, q, 1.0 / st[0], st[2] / st[1], tile, acc_size)
        _lanczos_scalars(d1, d2, q, p, st, shares, ab, j)
        cur = 1 - cur
        if rule:
            status = lanczos_status(ab, j + 1, k_min, rtol, check, ends, work)
            if status != 0:
                return cur, j + 1, status
    return cur, ab.shape[0], 0


# -- a sample of mirror pairs: a non-symmetric operator told apart without products ------------------------
#: rows a sample of :meth:`CompiledEuler.asymmetric` checks against their mirrors, at most
SYMMETRY_SAMPLE_ROWS = 8
#: two mirror weights differ when they do by more than this part of the operator's largest weight (the rows of a
#: pattern class differ by round-off, 1e-13 of it, and a kernel's tail leaves weights of 1e-30 of it that one row
#: stores and its mirror's pattern class does not; the plate's non-symmetric operators differ by 1e-3 and more)
SYMMETRY_SAMPLE_RTOL = 1e-8


@numba.njit(inline="always")
def _segment_weight(seg, offs, coef, starts, i, o):  # pragma: no cover - compiled
    """``L[i, i + o]`` of a layout in row segments (0 where not stored): the segment of row ``i`` by
    bisection on their first rows, the offset by bisection on its offsets."""
    t = _last_at_most(starts, 0, starts.size, i)
    k0, k1 = seg[t, 2], seg[t, 3]
    k = _last_at_most(offs, k0, k1, o)
    if k < k0 or offs[k] != o:
        return 0.0
    rs = seg[t, 5]
    return coef[seg[t, 4] + k - k0] if rs == 0 else coef[seg[t, 4] + (k - k0) * rs + i - seg[t, 0]]


@numba.njit(cache=True, nogil=True)
def segment_asymmetric(seg, offs, coef, n, rows, atol):  # pragma: no cover - compiled
    """Whether some ``L[i, j]`` of ``rows`` rows differs from ``L[j, i]`` by more than ``atol``
    (stops at the first such pair): rows spread evenly over the segments with weights of their own, or over all
    rows where there are none (:meth:`CompiledEuler.asymmetric`)."""
    starts = np.ascontiguousarray(seg[:, 0])
    pool = 0
    for t in range(seg.shape[0]):
        pool += seg[t, 1] if seg[t, 5] > 0 else 0
    own = pool > 0
    if not own:
        pool = n
    count = min(rows, pool)
    t, before = 0, 0  # the segment of the pool's row at, and the pool's rows before it
    for q in range(count):
        at = (q * pool) // count
        if own:
            while seg[t, 5] == 0 or before + seg[t, 1] <= at:
                before += seg[t, 1] if seg[t, 5] > 0 else 0
                t += 1
            i = seg[t, 0] + at - before
        else:
            i = at
        u = _last_at_most(starts, 0, starts.size, i)
        rs = seg[u, 5]
        for k in range(seg[u, 2], seg[u, 3]):
            o = offs[k]
            if i + o < 0 or i + o >= n:
                continue
            w = coef[seg[u, 4] + k - seg[u, 2]] if rs == 0 else coef[seg[u, 4] + (k - seg[u, 2]) * rs + i - seg[u, 0]]
            if abs(w - _segment_weight(seg, offs, coef, starts, i + o, -o)) > atol:
                return True
    return False


@numba.njit(cache=True, nogil=True)
def csr_asymmetric(indptr, indices, data, rows, atol):  # pragma: no cover - compiled
    """:func:`segment_asymmetric` of a CSR layout (its columns sorted in each row), the rows spread evenly."""
    n = indptr.size - 1
    count = min(rows, n)
    for q in range(count):
        i = (q * n) // count
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            lo, hi = indptr[j], indptr[j + 1]
            while lo < hi:  # the first column of row j at least i
                mid = (lo + hi) // 2
                if indices[mid] < i:
                    lo = mid + 1
                else:
                    hi = mid
            m = data[lo] if lo < indptr[j + 1] and indices[lo] == i else 0.0
            if abs(data[k] - m) > atol:
                return True
    return False


# -- the symmetric part (L + L^T)/2 of a layout, as a layout of its own ---------------------------------
@numba.njit(cache=True, nogil=True)
def _pattern_classes(seg, offs, coef, rtol):  # pragma: no cover - compiled
    """A class a shared segment (-1: rows of their own): equal patterns, the same offsets and weights
    equal to ``rtol`` times their largest (as the rows of a run are, :class:`CompiledEuler`: the
    interiors of a lattice's lines, stored as patterns apart, are one class); the first segment of a
    class is its representative, ``reps[class]``."""
    ns = seg.shape[0]
    cls = np.full(ns, -1, dtype=np.int64)
    reps = np.empty(ns, dtype=np.int64)
    nr = 0
    for s in range(ns):
        if seg[s, 5] != 0:
            continue
        k0, k1, c0 = seg[s, 2], seg[s, 3], seg[s, 4]
        for r in range(nr):
            t = reps[r]
            j0, j1, d0 = seg[t, 2], seg[t, 3], seg[t, 4]
            if j1 - j0 != k1 - k0:
                continue
            big = 0.0
            for k in range(k1 - k0):
                big = max(big, abs(coef[d0 + k]))
            same = True
            for k in range(k1 - k0):
                if offs[k0 + k] != offs[j0 + k] or abs(coef[c0 + k] - coef[d0 + k]) > rtol * big:
                    same = False
                    break
            if same:
                cls[s] = r
                break
        if cls[s] < 0:
            reps[nr] = s
            cls[s] = nr
            nr += 1
    return cls, reps[:nr]


@numba.njit(parallel=True, cache=True, nogil=True)
def _clean_rows(seg, cls, U):  # pragma: no cover - compiled
    """For each shared segment, the longest stretch ``[lo, hi)`` of its rows ``i`` every ``i + o``
    (``o`` in the offsets ``U``, closed under negation) of which is outside the operator or in a shared
    segment of the same pattern class (:func:`_pattern_classes`): there ``L^T``'s row is the pattern
    reflected, and the symmetric part's row the pattern symmetrised. Own segments: an empty stretch."""
    ns = seg.shape[0]
    starts = seg[:, 0]
    n = seg[ns - 1, 0] + seg[ns - 1, 1]
    out = np.empty((ns, 2), dtype=np.int64)
    for s in prange(ns):
        lo, hi = seg[s, 0], seg[s, 0] + seg[s, 1]
        if cls[s] < 0:
            hi = lo
        for o in U:
            if lo >= hi:
                break
            a, b = max(lo + o, 0), min(hi + o, n)  # the rows reached
            if a >= b:
                continue
            t = np.searchsorted(starts, a, side="right") - 1
            best_lo, best_hi, cur = lo, lo, lo
            while t < ns and starts[t] < b:
                if cls[t] != cls[s]:  # another pattern: its preimage cuts the stretch
                    x, y = max(starts[t], a) - o, min(starts[t] + seg[t, 1], b) - o
                    if x - cur > best_hi - best_lo:
                        best_lo, best_hi = cur, x
                    cur = y
                t += 1
            if hi - cur > best_hi - best_lo:
                best_lo, best_hi = cur, hi
            lo, hi = best_lo, best_hi
        out[s, 0], out[s, 1] = lo, max(lo, hi)
    return out


@numba.njit(inline="always")
def _last_at_most(a, lo, hi, x):  # pragma: no cover - compiled
    """The last index ``j`` in ``[lo, hi)`` of the sorted ``a`` with ``a[j] <= x`` (``lo - 1`` if none)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo - 1


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _offset_table(seg, offs, U):  # pragma: no cover - compiled
    """``table[t, u]``: the position ``k - k0`` of the offset ``U[u]`` in segment ``t``'s offsets, or -1."""
    table = np.full((seg.shape[0], U.size), -1, dtype=np.int64)
    for t in range(seg.shape[0]):
        u = 0
        for k in range(seg[t, 2], seg[t, 3]):  # both sorted: one merge
            while U[u] < offs[k]:
                u += 1
            table[t, u] = k - seg[t, 2]
    return table


@numba.njit(inline="always", boundscheck=False)
def _add_diagonal(seg, starts, table, coef, n, u, x, m, t, out, scale):  # pragma: no cover - compiled
    """``out[i - x] += scale L[i, i + U[u]]`` for the rows ``i`` in ``[x, x + m)`` inside the operator,
    from segment ``t`` on (the one holding ``max(x, 0)`` or before it); returns the segment holding
    ``max(x, 0)`` (the next call's start when ``x`` grows)."""
    xa, ya = max(x, 0), min(x + m, n)
    if xa >= ya:
        return t
    while t + 1 < starts.size and starts[t + 1] <= xa:
        t += 1
    first = t
    while True:
        r0, sm, c0, rs = seg[t, 0], seg[t, 1], seg[t, 4], seg[t, 5]
        k = table[t, u]
        lo, hi = max(r0, xa), min(r0 + sm, ya)
        if k >= 0:
            if rs == 0:
                w = scale * coef[c0 + k]
                for i in range(lo - x, hi - x):
                    out[i] += w
            else:
                ws = coef[c0 + k * rs + lo - r0:]
                ot = out[lo - x:]
                for i in range(hi - lo):
                    ot[i] += scale * ws[i]
        if r0 + sm >= ya or t + 1 >= starts.size:
            return first
        t += 1


@numba.njit(parallel=True, cache=True, nogil=True, boundscheck=False)
def _symmetric_rows(seg, offs, coef, n, U, rows, at, out):  # pragma: no cover - compiled
    """The weights ``(L[i, i+o] + L[i+o, i]) / 2`` of the stretches of rows ``rows[p] = (first, count)``
    over the offsets ``U`` (sorted, closed under negation: ``U[-1 - u] = -U[u]``), written as blocked
    diagonals from ``out[at[p]]``: each diagonal summed in float64 and rounded once to ``out``'s type, so
    that ``H[i, i+o]`` and ``H[i+o, i]`` (the same two terms, added in either order) are equal."""
    starts = np.ascontiguousarray(seg[:, 0])
    table = _offset_table(seg, offs, U)
    nu = U.size
    for p in prange(rows.shape[0]):
        a, m = rows[p, 0], rows[p, 1]
        here = _last_at_most(starts, 0, starts.size, a)  # the segment of row a
        there = _last_at_most(starts, 0, starts.size, max(a + U[0], 0))  # of the first row reaching it
        acc = np.zeros(m)  # (at most ``block`` rows: in L2)
        for u in range(nu):
            _add_diagonal(seg, starts, table, coef, n, u, a, m, here, acc, 0.5)  # L's own row
            there = _add_diagonal(seg, starts, table, coef, n, nu - 1 - u, a + U[u], m, there, acc, 0.5)  # L^T's
            dst = out[at[p] + u * m:at[p] + (u + 1) * m]
            for r in range(m):
                dst[r] = acc[r]
                acc[r] = 0.0


@numba.njit(cache=True, nogil=True)
def _symmetric_plan(seg, groups, cls, clean, block):  # pragma: no cover - compiled
    """The segments of the symmetric part in row order, ``(first, rows, class)`` (class -1: rows of their
    own, :func:`_symmetric_rows`), and each one's thread group: each segment of ``L`` split into its
    clean stretch (:func:`_clean_rows`), shared with its class's pattern symmetrised, and the rows
    before and after it, which join the run of own rows before them when it is of the same group and
    stays within ``block`` rows."""
    ns = seg.shape[0]
    out = np.empty((3 * ns, 4), dtype=np.int64)
    r, g = -1, 0
    for s in range(ns):
        while groups[g + 1] <= s:
            g += 1
        ends = (seg[s, 0], clean[s, 0], clean[s, 1], seg[s, 0] + seg[s, 1])
        for j in range(3):
            a, m = ends[j], ends[j + 1] - ends[j]
            if m <= 0:
                continue
            c = cls[s] if j == 1 else -1
            if c < 0 and r >= 0 and out[r, 2] < 0 and out[r, 3] == g and out[r, 0] + out[r, 1] == a \
                    and out[r, 1] + m <= block:
                out[r, 1] += m
            else:
                r += 1
                out[r, 0], out[r, 1], out[r, 2], out[r, 3] = a, m, c, g
    return out[:r + 1]


@numba.njit(cache=True, nogil=True)
def _symmetrised_patterns(seg, offs, coef, reps, U, k_base, c_base, o_out, w_out):  # pragma: no cover - compiled
    """Each class representative's pattern symmetrised, ``(w(o) + w(-o))/2`` over ``U`` (its zeros left
    out, at least one kept): the offsets into ``o_out[k_base:]`` and the weights into ``w_out[c_base:]``,
    one after another (room for ``len(reps) * len(U)`` each); returns each one's ``(k0, k1, c0)``."""
    nu = U.size
    table = _offset_table(seg[reps], offs, U)
    o_out, w_out = o_out[k_base:], w_out[c_base:]
    at = np.empty((reps.size, 3), dtype=np.int64)
    j = 0
    for r in range(reps.size):
        c0 = seg[reps[r], 4]
        start = j
        for u in range(nu):
            w = 0.0
            if table[r, u] >= 0:
                w += coef[c0 + table[r, u]]
            if table[r, nu - 1 - u] >= 0:
                w += coef[c0 + table[r, nu - 1 - u]]
            if w != 0.0:
                o_out[j], w_out[j] = U[u], 0.5 * w
                j += 1
        if j == start:  # a pattern of zeros: one offset, as every segment has one
            o_out[j], w_out[j] = U[0], 0.0
            j += 1
        at[r, 0], at[r, 1], at[r, 2] = k_base + start, k_base + j, c_base + start
    return at


@numba.njit(cache=True, nogil=True)
def _symmetric_layout(seg, groups, offs, coef, n, rtol, U, block, limit, proto):  # pragma: no cover - compiled
    """:meth:`CompiledEuler.symmetric_part` of a layout in row segments in one compiled call: the symmetric
    part's ``(seg, groups, offsets, weights, rows of their own, longest own segment)``, the weights of
    ``proto``'s type, or empty arrays and ``-1`` rows where they would take more than ``limit`` bytes."""
    nu = U.size
    cls, reps = _pattern_classes(seg, offs, coef, rtol)
    plan = _symmetric_plan(seg, groups, cls, _clean_rows(seg, cls, U), block)
    ns = plan.shape[0]
    n_own, own_rows, longest = 0, 0, 0
    for s in range(ns):
        if plan[s, 2] < 0:
            n_own += 1
            own_rows += plan[s, 1]
            longest = max(longest, plan[s, 1])
    if proto.itemsize * nu * own_rows > limit:
        return (np.empty((0, 6), dtype=np.int64), np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64),
                np.empty(0, dtype=proto.dtype), -1, 0)
    rows = np.empty((n_own, 2), dtype=np.int64)
    at = np.empty(n_own, dtype=np.int64)
    j, c = 0, 0
    for s in range(ns):
        if plan[s, 2] < 0:
            rows[j, 0], rows[j, 1], at[j] = plan[s, 0], plan[s, 1], c
            c += nu * plan[s, 1]
            j += 1
    weights = np.empty(c + nu * reps.size, dtype=proto.dtype)  # the own rows', then the patterns' (no copy)
    offsets = np.empty(nu * (1 + reps.size), dtype=np.int64)
    offsets[:nu] = U
    _symmetric_rows(seg, offs, coef, n, U, rows, at, weights)
    p_at = _symmetrised_patterns(seg, offs, coef, reps, U, nu, c, offsets, weights)
    H_seg = np.empty((ns, 6), dtype=np.int64)
    j = 0
    for s in range(ns):
        H_seg[s, 0], H_seg[s, 1] = plan[s, 0], plan[s, 1]
        if plan[s, 2] < 0:
            H_seg[s, 2], H_seg[s, 3], H_seg[s, 4], H_seg[s, 5] = 0, nu, at[j], plan[s, 1]
            j += 1
        else:
            r = plan[s, 2]
            H_seg[s, 2], H_seg[s, 3], H_seg[s, 4], H_seg[s, 5] = p_at[r, 0], p_at[r, 1], p_at[r, 2], 0
    H_groups = np.searchsorted(plan[:, 3], np.arange(groups.size))
    return H_seg, H_groups, offsets, weights, own_rows, longest


class KernelLanczos:
    """Lanczos steps on ``M = I + h L`` (``symmetric_part``: on ``I + h (L + L^T)/2``) by the compiled
    operator ``op``'s own layout, from a random start (seeded, :func:`start_vector`). :meth:`run` takes ``m`` steps
    in one compiled call and returns a row ``(alpha, beta, v_{j-1} . (M v_j - b_{j-1} v_{j-1}))`` a
    step (:meth:`step`: one); the last is zero to round-off when ``M`` is symmetric
    (``v_{j-1}^T M v_j = beta_{j-1}``), the test of symmetry at the second step.

    Each step is the product pass and one orthogonalisation pass, with the thread count the
    operator's steps run with; the two vectors live in ``work`` (flat, at least twice the padded
    length; another instance's ``work``: memory already mapped) or a new array, kept as ``work``.
    On row segments the symmetric part is a layout of its own (:meth:`CompiledEuler.symmetric_part`,
    built here; ``ValueError`` where it would take more than ``max_bytes``), of float32 weights, and the
    vectors are float32 too (their dot products summed in float64): a product then runs eight lanes a
    vector instruction, 0.61 Euler steps where float64 vectors took 0.92 (msph's jittered 161 x 161 set;
    the estimate 1.10 -> 0.88 of 20 steps, at 321 x 321 1.08 -> 0.78), and the estimate moves by about
    1e-8 of itself, against the 3 % margin. A CSR product adds
    ``L^T p`` instead, scattered by each of two shares of rows into a vector of its own, and one pass
    that adds them (:func:`csr_lanczos_symmetric_part`; two shares at any thread count, so that the
    sums do not depend on it): on msph's jittered sets a step costs 1.17-1.27 Euler steps, where
    building ``(L + L^T)/2`` by a counting sort cost 4.3-8.6 steps (161 to 641 a side) and its steps
    1.05-1.29.
    """

    def __init__(self, op: CompiledEuler, h: float, symmetric_part: bool = False, seed: int = 0,
                 work: FloatArray | None = None, max_bytes: int | None = None) -> None:
        if symmetric_part and op.format != "csr":  # (CSR: no build, its product scatters L^T p)
            H = op.symmetric_part(max_bytes=max_bytes)
            if H is None:
                raise ValueError("the symmetric part of this layout is too large to build")
            op, symmetric_part = H, False
        self.op, self.h, self.symmetric_part = op, float(h), bool(symmetric_part)
        self.products_per_step = 2 if self.symmetric_part else 1  # by L, or by L and L^T (CSR's symmetric part)
        size = op.n if op.format == "csr" else op.size
        lo = 0 if op.format == "csr" else op.pad
        #: the vectors' precision: that of the weights on row segments (a symmetric part's, float32, see
        #: :meth:`CompiledEuler.symmetric_part`), else float64
        self.dtype = np.dtype(np.float64 if op.format == "csr" else op.coef.dtype)
        if work is not None and work.nbytes >= 2 * size * self.dtype.itemsize:  # another run's vectors (their
            self.work = work.view(self.dtype)  # pages already mapped)
            self.work[:2 * size] = 0.0
        else:
            self.work = np.zeros(2 * size, self.dtype)
        self.pq, self.cur = self.work[:2 * size].reshape(2, size), 0  # p = pq[cur], q the other
        self.shares = op.shares  # (the orthogonalisation's rows, the product's: its chunks or thread groups)
        # a random start (:func:`~.integrators.start_vector`) weighted toward the rows of large diagonal
        # (:func:`~.integrators.start_weights`)
        inv = 1.0 / op.scale if op.scale > 0.0 else 0.0
        if op.format == "csr":
            ss = csr_start(op.indptr, op.indices, op.data, self.pq[0], seed, inv, float(START_LEVELS), int(START_POWER))
        else:
            ss = segment_start(op.seg, op.groups, op.offsets, op.coef, self.pq[0], lo, seed, inv, float(START_LEVELS),
                               int(START_POWER))
        self.st = np.array([math.sqrt(ss), 1.0, 0.0])  # (c, c_prev, b)
        # CSR's symmetric part: L p, and L^T p in parts, one a share of rows
        self.f = np.zeros(size if self.symmetric_part else 0)
        self.t = np.zeros((2, size) if self.symmetric_part else (2, 0))

    def _steps(self, ab: FloatArray, rule: bool, k_min: int = 0, rtol: float = 0.0,
               check: bool = False) -> tuple[int, int, FloatArray]:
        """The compiled steps into ``ab`` (see :func:`csr_lanczos_steps`): ``(steps, status, ends)``."""
        op, ends, work = self.op, np.zeros(4), np.empty(2 * ab.shape[0])
        if op.format == "csr":
            self.cur, done, status = csr_lanczos_steps(op.indptr, op.indices, op.data, self.h, self.pq, self.cur,
                                                       self.st, self.symmetric_part, self.f, self.t, self.shares, ab,
                                                       rule, k_min, rtol, check, ends, work)
        else:
            self.cur, done, status = segment_lanczos_steps(op.seg, op.groups, op.offsets, op.coef, op.pad, self.shares,
                                                           self.h, self.pq, self.cur, self.st, op.tile, op.acc_size,
                                                           ab, rule, k_min, rtol, check, ends, work)
        return done, status, ends

    def run(self, m: int) -> FloatArray:
        """``m`` steps; their rows ``(alpha, beta, orth)`` (fewer rows after a zero ``beta``)."""
        out = np.empty((int(m), 3))
        done, _, _ = self._steps(out, False)
        return out[:done]

    def estimate(self, k_min: int, k_max: int, rtol: float, check: bool) -> tuple[float, float, float, float, int, bool]:
        """The steps from the first until :func:`~.lanczos.lanczos_status` stops them (at most ``k_max``),
        in one compiled call: ``(theta_min, r_min, theta_max, r_max, k, symmetric)`` as
        :func:`~.integrators._lanczos` returns them."""
        done, status, ends = self._steps(np.empty((int(k_max), 3)), True, int(k_min), float(rtol), bool(check))
        return float(ends[0]), float(ends[1]), float(ends[2]), float(ends[3]), done, status != 2

    def step(self) -> tuple[float, float, float]:
        """One step's ``(alpha, beta, orth)`` (NaN after a zero ``beta``)."""
        row = self.run(1)
        return (float(row[0, 0]), float(row[0, 1]), float(row[0, 2])) if row.size else (math.nan,) * 3


@functools.cache
def warm_lanczos(layouts: tuple[str, ...] = ("segments", "csr")) -> None:
    """Compile (or load from the cache), once a process, the Lanczos kernels of the ``layouts`` (row ``"segments"``,
    ``"csr"``), on the operator and on its symmetric part (row segments: its build too), by steps of each kind
    on tiny operators of the same argument types (a 1D Laplacian as row segments and as CSR)."""
    unknown = set(layouts) - {"segments", "csr"}
    if unknown:
        raise ValueError(f"warm_lanczos: unknown layouts {sorted(unknown)!r} (row 'segments', 'csr')")
    n = 40
    L = sparse.diags([np.ones(n - 1), -2.0 * np.ones(n), np.ones(n - 1)], [-1, 0, 1], format="csr")
    ops = ([CompiledEuler(L)] if "segments" in layouts else []) + (
        [CompiledEuler(L, dia_fill=0.0)] if "csr" in layouts else [])
    for op in ops:
        op.asymmetric()
        for symmetric_part in (False, True):
            KernelLanczos(op, 0.25, symmetric_part).run(2)  # (a symmetric part in row segments: its build too)


class CompiledEuler:
    """Explicit Euler steps of ``du/dt = L u + c`` by the compiled kernels.

    An operator with few distinct offsets ``j - i`` (at most ``dia_fill`` times its non-zeros
    when stored as diagonals, as a particle lattice in its natural order has) is stored as
    **row segments** over those offsets, else as CSR. Rows are *equal* when they agree with
    a reference row to ``rtol`` times its largest entry: on the plate's lattice, rows of one
    class differ by the assembly's round-off (at most 1.3e-13 of their largest entry at
    1001 x 1001) and rows of different classes by at least 1e-4, so the default
    ``rtol = 1e-9`` merges exactly the rows that are equal in exact arithmetic.

    * A run of at least ``min_run`` consecutive equal rows (the interior of a lattice line:
      one stencil) is a *shared* segment: the first row's non-zeros, stored once, applied in
      tiles of ``tile`` rows (format ``"stencil"``).
    * The other rows form segments of at most ``block`` rows with their own weights, stored as
      blocked diagonals ``coef[c0 + k m + r]`` (format ``"dia"`` when no row is shared, as
      with ``stencil=False``).

    The segments are split where the rows are cut into equal shares, one per thread.
    """

    def __init__(self, L: sparse.spmatrix, dia_fill: float = 1.5, block: int = 16384, stencil: bool = True,
                 rtol: float = 1e-9, min_run: int = 16, tile: int = 512) -> None:
        A = sparse.csr_matrix(L, dtype=np.float64, copy=True)
        A.sum_duplicates()
        A.sort_indices()
        self.n = n = A.shape[0]
        self.nnz = A.nnz
        self.rtol = float(rtol)
        #: the largest weight in modulus (the scale of the diagonal: the Lanczos steps' ``h`` is its inverse)
        self.scale = largest_weight(A)
        rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(A.indptr))
        offs = A.indices.astype(np.int64) - rows
        self.all_offsets = offsets = np.unique(offs)
        #: the offsets and their negatives, sorted (the symmetric part's)
        self.mirrored_offsets = np.union1d(offsets, -offsets)
        self.threads = ThreadChooser()
        if not (n and offsets.size and offsets.size * n <= dia_fill * A.nnz):
            self.format = "csr"
            # unsigned column indices: numba then skips the negative-index wraparound test
            # (measured by section 4 of benchmarks/bench_particles.py); the row pointers as intp
            self.indptr = A.indptr.astype(np.intp)
            self.indices = A.indices.astype(np.uint32 if n < 2**32 else np.uint64)
            self.data = A.data
            self._bytes = self.data.nbytes + self.indices.nbytes + self.indptr.nbytes
            #: the rows of the Lanczos orthogonalisation's shares (:func:`lanczos_orthogonalise`): the
            #: product's chunks
            self.shares = np.append(np.arange(0, n, LANCZOS_CHUNK), n).astype(np.int64)
            return
        D = np.zeros((n, offsets.size))
        D[rows, np.searchsorted(offsets, offs)] = A.data
        del rows, offs
        shared, own = _plan(D, stencil, float(rtol), int(min_run))
        threads = numba.get_num_threads()
        # the cuts between the threads' shares (distinct: more threads than rows leave some idle)
        cuts = np.unique([round(g * n / threads) for g in range(1, threads)]).astype(np.int64)
        store = _Store(offsets)
        pieces = []  # (first row, rows, k0, k1, c0, rs)
        for r0, m in shared:
            k0, k1, c0 = store.pattern(D[r0])
            pieces += [(a, b - a, k0, k1, c0, 0) for a, b in _cut(r0, r0 + m, cuts)]
        for r0, m in own:
            for a in range(r0, r0 + m, block):
                b = min(r0 + m, a + block)
                k0, k1, c0 = store.rows(D[a:b])
                pieces += [(p, q - p, k0, k1, c0 + p - a, b - a) for p, q in _cut(a, b, cuts)]
        del D
        pieces.sort()
        self.seg = np.array(pieces, dtype=np.int64).reshape(-1, 6)
        group_of = np.searchsorted(cuts, self.seg[:, 0], side="right")
        self.groups = np.searchsorted(group_of, np.arange(threads + 1)).astype(np.int64)
        self.offsets, self.coef = store.arrays()
        self.shared_rows = int(sum(m for _, m in shared))
        self.format = "stencil" if self.shared_rows else "dia"
        self.tile = int(tile)
        self.acc_size = int(max([tile] + [q[1] for q in pieces if q[5]]))
        # pads: every offset of every segment reads inside the buffer
        self.pad = int(max(-offsets.min(), 0)) + 8
        self.size = n + int(max(offsets.max(), 0)) + 2 * self.pad
        self._bytes = self.seg.nbytes + self.offsets.nbytes + self.coef.nbytes
        self.shares = _group_rows(self.seg, self.groups, n, self.pad)  # (its thread groups' rows)

    def symmetric_part(self, block: int = 16384, max_bytes: int | None = None,
                       dtype: npt.DTypeLike = np.float32) -> CompiledEuler | None:
        """The symmetric part ``H = (L + L^T)/2`` of this layout in row segments as a layout of its own,
        built from this one (not kept), its weights of ``dtype``; None where they would take more than
        ``max_bytes`` (default: twice this layout's and 16 doubles a row).

        A shared segment's rows every neighbour of which (the offsets of ``L`` and their negatives) is
        outside the operator or in a segment of the same pattern (:func:`_clean_rows`) share the
        pattern symmetrised, ``(w(o) + w(-o))/2``; every other row gets its own weights
        ``(L[i, i+o] + L[i+o, i])/2`` over all those offsets (:func:`_symmetric_rows`), consecutive
        such rows of one thread group merged into runs of at most ``block``. On the plate's
        lattice only rows near the boundary have their own, so a product by ``H`` costs what a step
        by ``L`` does and building it a few steps; on a layout without shared rows it is a pass
        over ``L``'s weights. The segments stay inside the thread groups of ``L``.

        The weights default to float32: rounding them moves ``H``'s eigenvalues by at most
        ``2^-24`` times its largest row sum of ``|H_ij|``, far inside the estimate's 3 % margin, and it
        halves the build's writes and the Lanczos steps' reads (msph's jittered 321 x 321 set: build
        5.5 -> 3.9 Euler steps, a Lanczos step 1.09 -> 0.98; at 641 x 641 10.0 -> 6.1 and 1.02 -> 0.55).
        A CSR layout has none (``ValueError``): its Lanczos steps scatter ``L^T p`` instead
        (:func:`csr_lanczos_symmetric_part`), cheaper at every size than building it."""
        if self.format == "csr":
            raise ValueError("symmetric_part: a CSR layout's Lanczos steps scatter L^T p; only row segments "
                             "lay the symmetric part out")
        U = self.mirrored_offsets
        limit = 2 * self._bytes + 16 * 8 * self.n if max_bytes is None else int(max_bytes)
        seg, groups, offsets, weights, own_rows, longest = _symmetric_layout(
            self.seg, self.groups, self.offsets, self.coef, self.n, self.rtol, U, int(block), limit,
            np.empty(0, dtype=dtype))
        if own_rows < 0:
            return None
        H = CompiledEuler.__new__(CompiledEuler)
        H.n, H.nnz, H.threads, H.format, H.tile, H.rtol = self.n, 0, self.threads, self.format, self.tile, self.rtol
        H.scale = self.scale  # (an upper bound: the symmetric part's weights are means of these)
        H.seg, H.groups, H.offsets, H.coef = seg, groups.astype(np.int64), offsets, weights
        H.all_offsets = H.mirrored_offsets = U
        H.shared_rows = int(self.n - own_rows)
        H.acc_size = int(max(self.tile, longest))
        H.pad = int(max(U[-1], 0)) + 8
        H.size = self.n + int(max(U[-1], 0)) + 2 * H.pad
        H._bytes = H.seg.nbytes + H.offsets.nbytes + H.coef.nbytes
        H.shares = _group_rows(H.seg, H.groups, H.n, H.pad)
        return H

    @property
    def bytes_moved(self) -> int:
        """Bytes a step reads and writes at least once (operator as stored, ``u``, ``c``, the
        result and its write-allocate read)."""
        return int(self._bytes + 4 * 8 * self.n)

    def _call(self, u: FloatArray, buf: FloatArray, c: FloatArray, h: float, steps: int) -> None:
        """``steps`` steps on the padded state ``u`` (scratch ``buf``); ``c`` one affine part for every
        step, or one row per step (shape ``(steps, n)``)."""
        if steps < 0:
            raise ValueError(f"steps={steps!r} must not be negative")
        if c.ndim == 1:
            c = c.reshape(1, -1)
        elif steps and c.shape[0] != steps:
            raise ValueError(f"{c.shape[0]} rows of c for {steps} steps")
        one = numba.get_num_threads() == 1  # the thread count the caller set (ThreadChooser, a pool's worker)
        if self.format == "csr":
            (csr_euler_one_thread if one else csr_euler)(self.indptr, self.indices, self.data, u, c, h, steps, buf)
        else:
            (segment_euler_one_thread if one else segment_euler)(self.seg, self.groups, self.offsets, self.coef, u, buf,
                                                                 self.pad, c, h, steps, self.tile, self.acc_size)

    def _state(self, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self.format == "csr":
            state = np.array(u, dtype=np.float64)
            return state, np.empty_like(state)
        state = np.zeros(self.size)
        state[self.pad:self.pad + self.n] = u
        return state, np.zeros(self.size)

    def _value(self, state: FloatArray) -> FloatArray:
        return state.copy() if self.format == "csr" else state[self.pad:self.pad + self.n].copy()

    def run(self, u: FloatArray, c: FloatArray, h: float, steps: int) -> FloatArray:
        """``steps`` steps of size ``h`` from ``u`` (returns a new array; ``u`` untouched)."""
        state, buf = self._state(u)
        self._call(state, buf, np.ascontiguousarray(c, dtype=np.float64), float(h), int(steps))
        return self._value(state)

    def stepper(self, u: FloatArray):
        """A stateful stepper starting from ``u``: ``advance(c, h, steps)`` and ``value()``,
        without copying the state in and out between calls."""
        return _Stepper(self, u)

    def warm(self) -> None:
        """Compile (or load from the cache) the kernel for this operator's argument types, in both forms its
        steps may take: with the caller's threads and on one thread (:func:`_one_thread`, which the steps'
        :class:`ThreadChooser` also times), so that neither compiles inside a run's solve (the one-thread
        form did, 4.7 s of msph's first run on a cold cache)."""
        self.run(np.zeros(self.n), np.zeros(self.n), 0.0, 0)
        threads = numba.get_num_threads()
        if threads > 1:
            numba.set_num_threads(1)
            try:
                self.run(np.zeros(self.n), np.zeros(self.n), 0.0, 0)
            finally:
                numba.set_num_threads(threads)

    def gershgorin(self) -> tuple[float, float]:
        """The ends ``(low, high)`` of the Gershgorin discs of the operator's symmetric part: every
        eigenvalue of ``L`` has its real part between them (Bendixson, with Gershgorin's theorem on
        ``(L + L^T)/2``). From the stored layout: a lattice operator's costs a pass over ``n``."""
        nt = numba.get_num_threads()
        if self.format == "csr":
            return csr_gershgorin(self.indptr, self.indices, self.data, nt)  # type: ignore[no-any-return]
        return segment_gershgorin(self.seg, self.offsets, self.coef, self.n, nt)  # type: ignore[no-any-return]

    def asymmetric(self, rows: int = SYMMETRY_SAMPLE_ROWS, rtol: float = SYMMETRY_SAMPLE_RTOL) -> bool:
        """Whether a sample of the operator's weights shows it is not symmetric: ``rows`` rows (spread
        evenly over the rows with weights of their own where there are such, as a lattice's near its
        boundary, where a particle operator's asymmetry lives; else over all rows), each weight against
        its mirror ``L[j, i]``; stops at the first pair that differs by more than ``rtol`` of the
        largest weight. True is certain; False says only that the sample found none (a few microseconds,
        where the symmetry test of :func:`~.integrators.dominant_eigenvalue` costs two products)."""
        atol = float(rtol) * self.scale
        if self.format == "csr":
            return bool(csr_asymmetric(self.indptr, self.indices, self.data, int(rows), atol))
        return bool(segment_asymmetric(self.seg, self.offsets, self.coef, self.n, int(rows), atol))


def _group_rows(seg: npt.NDArray[np.int64], groups: npt.NDArray[np.int64], n: int, pad: int) -> npt.NDArray[np.int64]:
    """The first padded row of each thread group of a layout in row segments, and ``pad + n``."""
    return (pad + np.append(seg[:, 0], n)[groups]).astype(np.int64)


def _nonzero(row: npt.NDArray) -> npt.NDArray[np.int64]:
    """The positions of ``row``'s non-zeros (the first position for a row of zeros, so that every
    segment has an offset)."""
    ks = np.flatnonzero(row)
    return ks if ks.size else np.zeros(1, dtype=np.int64)


def _cut(a: int, b: int, cuts: npt.NDArray[np.int64]) -> list[tuple[int, int]]:
    """``[a, b)`` split at the ``cuts`` inside it."""
    edges = [a, *(int(x) for x in cuts if a < x < b), b]
    return list(zip(edges[:-1], edges[1:]))


def _plan(D: FloatArray, stencil: bool, rtol: float, min_run: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """The rows of ``D`` as shared runs and as stretches of rows with their own weights, each
    ``(first row, rows)`` (see :class:`CompiledEuler`)."""
    n = D.shape[0]
    if not stencil:
        return [], [(0, n)]
    starts = row_runs(D, rtol)
    shared, own = [], []
    for a, b in zip(starts[:-1].tolist(), starts[1:].tolist()):
        if b - a >= min_run:
            shared.append((a, b - a))
        elif own and sum(own[-1]) == a:
            own[-1] = (own[-1][0], own[-1][1] + b - a)
        else:
            own.append((a, b - a))
    return shared, own


class _Store:
    """The offsets and weights of the segments, one flat array each; equal shared patterns
    are stored once."""

    def __init__(self, offsets: npt.NDArray[np.int64]) -> None:
        self.all_offsets = offsets
        self.offs: list[npt.NDArray[np.int64]] = []
        self.coef: list[FloatArray] = []
        self.nk = self.nc = 0
        self.seen: dict[tuple[bytes, bytes], tuple[int, int, int]] = {}

    def _add(self, ks: npt.NDArray[np.int64], w: FloatArray) -> tuple[int, int, int]:
        at = (self.nk, self.nk + ks.size, self.nc)
        self.offs.append(self.all_offsets[ks])
        self.coef.append(w)
        self.nk, self.nc = self.nk + ks.size, self.nc + w.size
        return at

    def pattern(self, row: FloatArray) -> tuple[int, int, int]:
        """``(k0, k1, c0)`` of one row shared by a segment."""
        ks = _nonzero(row)
        key = (ks.tobytes(), row[ks].tobytes())
        if key not in self.seen:
            self.seen[key] = self._add(ks, row[ks])
        return self.seen[key]

    def rows(self, block: FloatArray) -> tuple[int, int, int]:
        """``(k0, k1, c0)`` of a block of rows with their own weights (layout ``[k, r]``)."""
        ks = _nonzero(np.any(block != 0.0, axis=0))
        return self._add(ks, np.ascontiguousarray(block[:, ks].T).ravel())

    def arrays(self) -> tuple[npt.NDArray[np.int64], FloatArray]:
        if not self.offs:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return np.concatenate(self.offs), np.concatenate(self.coef)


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
        self.u, self.buf = op._state(u)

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
                op._call(self.u, self.buf, c, h, k)
                chooser.record(nt, (time.perf_counter() - start) / k)
                done += k
        finally:
            numba.set_num_threads(previous)

    def value(self) -> FloatArray:
        return self.op._value(self.u)
