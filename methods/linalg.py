"""Sparse LU for the implicit steps of the particle methods and scikit-fem, and the scale of a matrix's weights.

Their systems (``I - theta h L`` on a particle operator's pairs, ``M / h + theta K`` on a mesh,
a Newton step's Jacobian) have a symmetric pattern, where SuperLU's default column order
(``COLAMD``, made for unsymmetric patterns) fills more than a minimum-degree order of
``A + A^T``; symmetric mode keeps the rows in that order.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def factorize(A: sp.spmatrix) -> Any:
    """SuperLU of ``A`` (a symmetric pattern) in the minimum-degree order of ``A + A^T``, in
    symmetric mode: the rows take the columns' order, and a diagonal pivot is kept while it is the
    largest of its column (SuperLU's threshold 1), so as stable as partial pivoting.

    Measured against SuperLU's default (``COLAMD``), a backward-Euler solve on the plate: fo-ssph
    and sph at 81 x 81 (h = 0.01; 1.18e6 entries of the factors in place of 1.91e6 for fo-ssph)
    2.2-2.6 times faster, scikit-fem's P2 at 41 x 41 2 times, P1 at 81 x 81 and 161 x 161 1.1 and
    1.3 times; the particle operators of smaller stencils (sph-brookshaw, cspm, msph) alike.
    """
    return spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=1.0,
                     options={"SymmetricMode": True})


def largest_modulus(values: npt.NDArray[np.float64]) -> float:
    """The largest ``|v|`` of ``values`` (a matrix's stored weights), 0 for none, without the copy that
    ``abs(values)`` makes (1 GiB of a 3D particle set-up's peak at 10^6 particles)."""
    return float(max(values.max(), -values.min())) if values.size else 0.0
