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
