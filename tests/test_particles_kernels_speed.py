"""The row-segment Euler kernel for every remainder of its passes over a segment.

``segment_euler`` adds the diagonals of a segment eight per pass, then at most one pass each
of four, two and one, for rows with their own weights (blocked diagonals) and for runs of
rows sharing one stencil: the diagonal counts 1..19 take every combination of those passes
(and two or more eight-passes), with rows that do not fill the last block or tile.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

kn = pytest.importorskip("methods.particles.kernels_numba")


@pytest.mark.parametrize("layout", ["dia", "stencil"])
@pytest.mark.parametrize("nd", range(1, 20))
def test_segment_kernel_is_the_plain_euler_loop_for_every_pass_remainder(nd: int, layout: str) -> None:
    n = 203  # not a multiple of the block or the tile: the last ones are partly filled
    rng = np.random.default_rng(nd)
    offsets = np.sort(rng.choice(np.arange(-30, 31), size=nd, replace=False))
    # a weight per row, or one per diagonal (all rows away from the ends then share a stencil)
    diagonals = [rng.standard_normal(n) if layout == "dia" else rng.standard_normal() for _ in offsets]
    L = sparse.diags(diagonals, offsets, shape=(n, n), format="csr")
    c, u0, h = rng.standard_normal(n), rng.standard_normal(n), 1e-3
    E = kn.CompiledEuler(L, block=48, tile=40)
    assert E.format == layout
    ref = u0.copy()
    for _ in range(5):
        ref = ref + h * (L @ ref + c)
    # same products added in the same order from zero (FMA rounding aside): a few ulp per step
    assert np.abs(E.run(u0, c, h, 5) - ref).max() <= 1e-14 * np.abs(ref).max()


@pytest.mark.parametrize("dia_fill", [None, 0.0])  # the layout CompiledEuler picks (row segments), and CSR
def test_one_thread_kernels_are_the_parallel_ones_to_the_bit(dia_fill: float | None) -> None:
    """On one thread ``CompiledEuler`` runs the kernels compiled without ``parallel=True``
    (``*_one_thread``): the same sums in the same order, so the same bits as on two threads."""
    import numba

    n = 157
    rng = np.random.default_rng(3)
    L = sparse.diags([rng.standard_normal(n) for _ in range(5)], [-9, -1, 0, 1, 9], shape=(n, n), format="csr")
    E = kn.CompiledEuler(L) if dia_fill is None else kn.CompiledEuler(L, dia_fill=dia_fill)
    c, u0, h = rng.standard_normal(n), rng.standard_normal(n), 1e-3
    previous = numba.get_num_threads()
    try:
        out = {}
        for nt in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(nt)
            out[nt] = E.run(u0, c, h, 7)
    finally:
        numba.set_num_threads(previous)
    assert np.array_equal(out[1], out[max(out)])  # exact: a thread count changes nothing in a row's sum
    ref = u0.copy()
    for _ in range(7):
        ref = ref + h * (L @ ref + c)
    assert np.abs(out[1] - ref).max() <= 1e-14 * np.abs(ref).max()  # scipy's order, FMA rounding aside
