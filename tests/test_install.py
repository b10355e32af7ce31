"""The fem extra is a real dependency: DOLFINx 0.11 imports and assembles a form."""

import numpy as np


def test_dolfinx_installed_and_working():
    import dolfinx_solver  # noqa: F401, I001  (must come before dolfinx)
    import dolfinx
    import ufl
    from dolfinx import fem, mesh
    from mpi4py import MPI

    assert dolfinx.__version__.startswith("0.11")
    m = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    V = fem.functionspace(m, ("Lagrange", 1))
    one = fem.Constant(m, 1.0)
    area = fem.assemble_scalar(fem.form(one * ufl.dx(domain=m)))
    assert np.isclose(area, 1.0, atol=1e-14)  # the unit square, by quadrature
    assert V.dofmap.index_map.size_global == 25
