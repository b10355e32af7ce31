"""The blocked-diagonal Euler kernel for every remainder of its passes over a block.

``dia_euler`` adds the diagonals of a row block eight per pass, then at most one pass each of
four, two and one: the diagonal counts 1..19 take every combination of those passes (and two
or more eight-passes), with rows that do not fill the last block.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

kn = pytest.importorskip("methods.particles.kernels_numba")


@pytest.mark.parametrize("nd", range(1, 20))
def test_dia_kernel_is_the_plain_euler_loop_for_every_pass_remainder(nd: int) -> None:
    n = 203  # not a multiple of the block: the last block is partly padding
    rng = np.random.default_rng(nd)
    offsets = np.sort(rng.choice(np.arange(-30, 31), size=nd, replace=False))
    L = sparse.diags([rng.standard_normal(n) for _ in offsets], offsets, shape=(n, n), format="csr")
    c, u0, h = rng.standard_normal(n), rng.standard_normal(n), 1e-3
    E = kn.CompiledEuler(L, block=48)
    assert E.format == "dia"
    ref = u0.copy()
    for _ in range(5):
        ref = ref + h * (L @ ref + c)
    # same products added in the same order from zero (FMA rounding aside): a few ulp per step
    assert np.abs(E.run(u0, c, h, 5) - ref).max() <= 1e-14 * np.abs(ref).max()
