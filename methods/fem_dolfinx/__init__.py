"""Lagrange finite elements with DOLFINx 0.11: the anchor of heatbench.

* :mod:`.solver` -- the solver ``fem-dolfinx`` (:class:`FemDolfinx`): P1/P2, theta scheme,
  Newton (SNES) for k(T) and radiation, MPI-parallel;
* :mod:`.forms` -- the UFL forms term by term (mass, conduction, the flux of each condition);
* :mod:`.quadrature` -- scikit-fem's quadrature rules and the quadrature spaces that hold the data;
* :mod:`.data` -- the problem's fields as UFL coefficients at two time levels, materials at quadrature points;
* :mod:`.mesh` -- the structured meshes of a box, the meshes of the meshed domains (P2: isoparametric on
  circles) and point evaluation on a distributed mesh;
* :mod:`.bdf` -- variable-step BDF on graded steps (:class:`GradedBdf`), for the reference;
* :mod:`.grid` -- Lagrange fields on a structured node grid, with numpy only;
* :mod:`.reference` -- the reference ``"dolfinx"`` (:func:`dolfinx_reference`, a
  :class:`ReferenceField`), cached by :func:`comparison.references.cached`.

Importing the package registers the solver and the reference. DOLFINx itself is imported
only inside the solver's methods, when it runs.
"""

from .bdf import GradedBdf, bdf_coefficients, extrapolate, graded_times
from .grid import grid_difference, grid_table, q2_grid_evaluate, q2_grid_weights, q_grid_evaluate
from .mesh import DIAGONALS, PointEvaluator, structured_mesh
from .reference import REFERENCE_RESOLUTION, REFERENCE_VERSION, ReferenceField, dolfinx_reference
from .solver import ConvergenceError, FemDolfinx

__all__ = [
    "DIAGONALS",
    "REFERENCE_RESOLUTION",
    "REFERENCE_VERSION",
    "ConvergenceError",
    "FemDolfinx",
    "GradedBdf",
    "PointEvaluator",
    "ReferenceField",
    "bdf_coefficients",
    "dolfinx_reference",
    "extrapolate",
    "graded_times",
    "grid_difference",
    "grid_table",
    "q2_grid_evaluate",
    "q2_grid_weights",
    "q_grid_evaluate",
    "structured_mesh",
]
