"""Quadrature rules and quadrature spaces: where ``fem-dolfinx`` evaluates the problem's data.

The data of a :class:`~comparison.Problem` (source, boundary data, x-dependent materials) are
numpy callables, not UFL. With ``data="quadrature"`` they are evaluated at the points of a
quadrature rule and held by functions of a *quadrature space*
(``basix.ufl.quadrature_element``): FFCx then integrates every form holding such a function
with the element's own points and weights, so

.. math::  \\int_K f\\,v \\;\\approx\\; \\sum_q w_q\\,f(x_q)\\,v(x_q)

with :math:`f(x_q)` the callable's own values. The rule is scikit-fem's
(``skfem.quadrature.get_quadrature``: Gauss-Legendre tensor rules on intervals,
quadrilaterals and hexahedra, the tabulated symmetric rules of Dunavant and Keast on
triangles and tetrahedra), of the degree scikit-fem's ``Basis`` uses by default, twice the
element's highest total degree (:func:`~methods.fem_common.default_quadrature_degree`), so that ``fem-dolfinx``
and ``fem-skfem`` integrate data at the same points. On the boundary the data live on a
submesh of the side's facets (``dolfinx.mesh.create_submesh``), in the quadrature space of the
facet cell, and enter the ``ds`` integrals of the parent mesh through the submesh's entity map.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

#: The facet cell of each cell.
FACET_CELLS: dict[str, str] = {"interval": "point", "triangle": "interval", "quadrilateral": "interval",
                               "tetrahedron": "triangle", "hexahedron": "quadrilateral"}


def quadrature_rule(cell: str, degree: int) -> tuple[FloatArray, FloatArray]:
    """scikit-fem's rule of ``degree`` on the reference ``cell``: points ``(n, tdim)`` and weights ``(n,)``.

    The reference cells of scikit-fem and basix coincide (unit interval, square and cube, the
    triangle and tetrahedron with a vertex at the origin). Without scikit-fem, basix's default
    rule of the degree (the same points on tensor cells, and on triangles for degrees 2 and 4).
    """
    try:
        from skfem import refdom
        from skfem.quadrature import get_quadrature
    except ImportError:  # pragma: no cover - scikit-fem is a dependency of heatbench
        import basix

        points, weights = basix.make_quadrature(getattr(basix.CellType, cell), int(degree))
        return np.ascontiguousarray(points, dtype=float), np.asarray(weights, dtype=float)
    ref = {"interval": refdom.RefLine, "triangle": refdom.RefTri, "quadrilateral": refdom.RefQuad,
           "tetrahedron": refdom.RefTet, "hexahedron": refdom.RefHex}[cell]
    points, weights = get_quadrature(ref, int(degree))
    return np.ascontiguousarray(np.asarray(points, dtype=float).T), np.asarray(weights, dtype=float)


@dataclass(frozen=True)
class Samples:
    """Where the values of a field are set: a function space, the DOFs to set, their coordinates.

    ``x`` has shape ``(dim, len(dofs))``, the layout of a :class:`~comparison.Problem` field's
    argument; owned and ghost DOFs are included, so no scatter is needed after setting them.
    """

    space: Any
    dofs: IntArray
    x: FloatArray


def lagrange_samples(V: Any, dim: int, dofs: IntArray | None = None) -> Samples:
    """The Lagrange nodes of ``V`` (all, or ``dofs``): the samples of an interpolated field."""
    x = V.tabulate_dof_coordinates()[:, :dim].T
    if dofs is None:
        dofs = np.arange(x.shape[1], dtype=np.int32)
    return Samples(V, np.asarray(dofs, dtype=np.int32), np.ascontiguousarray(x[:, dofs]))


def quadrature_samples(msh: Any, cell: str, degree: int, dim: int) -> Samples:
    """The quadrature space of :func:`quadrature_rule` on the cells of ``msh`` (a mesh, or a submesh
    of facets with ``cell`` its facet cell), and its points: one DOF per cell and point."""
    import basix.ufl
    from dolfinx import fem

    points, weights = quadrature_rule(cell, degree)
    Q = fem.functionspace(msh, basix.ufl.quadrature_element(cell, points=points, weights=weights))
    return lagrange_samples(Q, dim)


def interpolation_points(samples: Samples) -> FloatArray:
    """The reference points of a quadrature space (for ``fem.Expression``)."""
    return samples.space.element.interpolation_points
