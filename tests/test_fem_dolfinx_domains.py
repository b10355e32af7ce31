"""fem-dolfinx on the meshed domains (issue 11): disks, annuli, polygons and gmsh models, on the
gmsh triangles of ``domain.mesh(N)`` (``methods.fem_dolfinx.mesh.domain_mesh``), with the boundary
parts matched to mesh facets by their vertex pairs.

L2 norms are taken on the straight triangles of the ``DomainMesh`` by a rule of degree 10, with the
Solution's interpolator (DOLFINx point evaluation). Agreement with fem-skfem is checked on the same
``DomainMesh`` with the same quadrature degree, dt and theta: the same discrete system.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from support import Run, piecewise_T, two_regions_problem
from support import run as run_solver

from comparison import Problem, get_problem
from comparison.geometry import Disk, Polygon
from comparison.metrics import observed_order
from comparison.mms import manufactured

pytest.importorskip("dolfinx_solver")
pytest.importorskip("gmsh")
skfem = pytest.importorskip("skfem")
basix = pytest.importorskip("basix")

from methods.fem_dolfinx import FemDolfinx  # noqa: E402
from methods.fem_skfem import FemSkfem  # noqa: E402

run = partial(run_solver, FemDolfinx)
RESOLUTIONS = (9, 17, 33)
#: slack on an observed order: gmsh's unstructured meshes at 9-33 points per edge do not halve h exactly
SLACK = 0.25
L_SHAPE = Polygon([(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)])
SMOOTH_T = "(1 + t) * (sin(2*x + 0.3) * cos(1.5*y) + x*y)"


def l_shape_problem() -> Problem:
    kinds = {f"edge{i}": k for i, k in enumerate(("dirichlet", "neumann", ("convection", {"h": 2.0}),
                                                  "neumann", "dirichlet", "dirichlet"))}
    return manufactured(SMOOTH_T, L_SHAPE, kinds, name="lshape-smooth", output_times=(0.1,))


def NEUMANN_DISK() -> Problem:  # noqa: N802
    return manufactured(SMOOTH_T, Disk((0.2, 0.1), 0.8), {"boundary": "neumann"}, output_times=(0.05, 0.1))


@pytest.fixture(scope="module")
def two_regions(tmp_path_factory) -> Problem:
    return two_regions_problem(tmp_path_factory.mktemp("geo"))


def l2_error(r: Run, problem: Problem, n: int, t: float) -> float:
    """The L2 norm of u_h - T over the straight triangles of ``domain.mesh(n)`` by a rule of degree 10."""
    dm = problem.domain.mesh(n)
    X, w = basix.make_quadrature(basix.CellType.triangle, 10)
    p = np.asarray(dm.points)[:, np.asarray(dm.cells)]  # (2, m, 3)
    e1, e2 = p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0]
    x = p[:, :, :1] + e1[:, :, None] * X[:, 0] + e2[:, :, None] * X[:, 1]  # (2, m, q)
    jac = np.abs(e1[0] * e2[1] - e1[1] * e2[0])
    pts = x.reshape(2, -1)
    uh = r.solution.evaluate(pts, t).reshape(x.shape[1:])
    u = problem.exact(pts, t).reshape(x.shape[1:])
    return float(np.sqrt(np.sum((uh - u) ** 2 * w * jac[:, None])))


def orders(problem: Problem, degree: int = 1, **params) -> tuple[float, list[float]]:
    errors = [l2_error(run(problem, n, degree=degree, **params), problem, n, problem.t_end) for n in RESOLUTIONS]
    return observed_order([problem.domain.spacing(n) for n in RESOLUTIONS], errors).alpha, errors


def test_domain_features_cells_parts_and_expected_orders(two_regions):
    assert FemDolfinx.features >= {"domain:disk", "domain:annulus", "domain:polygon", "domain:gmshdomain"}
    disk, ring = get_problem("disk-2d"), get_problem("annulus-2d")
    assert FemDolfinx().supports(disk) == (True, None)
    assert FemDolfinx(cell="quadrilateral").supports(disk) == (
        False, "cell 'quadrilateral' does not fit a Disk mesh (use one of triangle)")
    assert FemDolfinx().expected_order(disk, {"degree": 2}) == 3.0  # isoparametric on the circle
    assert FemDolfinx().expected_order(two_regions, {"degree": 2}) == 2.0  # straight P2 triangles
    assert FemDolfinx().expected_order(l_shape_problem(), {"degree": 2}) == 3.0
    r = run(ring, 9)
    s, dm = r.solver, ring.domain.mesh(9)
    assert s.cell == "triangle" and r.solution.counters["cells"] == len(dm.cells)
    for i, part in enumerate(dm.parts):  # every segment of a part is one facet tagged with it
        assert s.side_facets[part].size == np.count_nonzero(dm.facet_parts == i)
        for degree in (1, 2):  # the P2 midpoints projected onto the circles: r = R to round-off
            s = run(ring, 9, degree=degree).solver
            x = s.x_local[:, s._side_dofs(part)]
            radius = {"inner": ring.domain.inner, "outer": ring.domain.outer}[part]
            np.testing.assert_allclose(np.hypot(*x), radius, rtol=1e-14)
            assert s.msh.geometry.cmaps[0].degree == degree


@pytest.mark.parametrize("degree", [1, 2])
def test_probes_between_a_chord_and_its_arc_and_outside_the_domain(degree):
    p = get_problem("disk-2d")
    r = run(p, 9, degree=degree)
    c, R = np.asarray(p.domain.center), p.domain.radius
    angles = np.linspace(0.0, 2 * np.pi, 50, endpoint=False)
    rim = c[:, None] + (R - 1e-12) * np.array([np.cos(angles), np.sin(angles)])  # mostly outside every cell
    v = r.solution.evaluate(rim, p.t_end)
    assert np.isfinite(v).all()
    assert np.abs(v - p.exact(rim, p.t_end)).max() < 0.05
    with pytest.raises(ValueError, match="outside the domain"):
        r.solution.evaluate(c[:, None] + [[2 * R], [0.0]], p.t_end)


def test_disk_2d_p1_converges_at_order_2():
    p = get_problem("disk-2d")
    alpha, errors = orders(p, theta=0.5, dt=p.t_end / 100)
    assert alpha >= 2.0 - SLACK, (alpha, errors)
    assert errors[-1] < 2e-3


def test_annulus_2d_p1_converges_at_order_2():
    p = get_problem("annulus-2d")
    alpha, errors = orders(p, dt=p.t_end / 20)
    assert alpha >= 2.0 - SLACK, (alpha, errors)


@pytest.mark.parametrize("degree", [1, 2])
def test_manufactured_l_shape_with_dirichlet_neumann_and_convection_parts(degree):
    alpha, errors = orders(l_shape_problem(), degree)
    assert alpha >= degree + 1 - SLACK, (alpha, errors)


@pytest.mark.parametrize("degree", [1, 2])
def test_manufactured_disk_with_a_neumann_rim_converges_at_degree_plus_one(degree):
    alpha, errors = orders(NEUMANN_DISK(), degree)  # P2 isoparametric keeps order 3
    assert alpha >= degree + 1 - SLACK, (alpha, errors)


@pytest.mark.parametrize("degree", [1, 2])
def test_two_regions_of_a_gmsh_model_reproduce_the_piecewise_linear_solution(two_regions, degree):
    r = run(two_regions, 9, degree=degree, dt=0.025)
    # T is in the FE space (the mesh follows the interface) and linear in t: exact to round-off
    assert r.max_error < 1e-10
    x = np.array([[0.5, 1.0, 1.5, 2.0], [0.3, 0.5, 0.7, 0.2]])
    np.testing.assert_allclose(r.solution.evaluate(x, 0.1), piecewise_T(x, 0.1), atol=1e-10)


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("make, n", [(lambda: get_problem("disk-2d"), 17), (l_shape_problem, 17),
                                     (lambda: get_problem("annulus-2d"), 9), (NEUMANN_DISK, 9)],
                         ids=["disk-2d", "l-shape", "annulus-2d", "neumann-disk"])
def test_agrees_with_fem_skfem_on_the_same_domain_mesh(make, n, degree):
    # P1: the same straight triangles; P2: the same isoparametric geometry on the circles
    p = make()
    params = dict(degree=degree, theta=0.5, dt=p.t_end / 10, quadrature_degree=4)
    a, b = run(p, n, **params).solution, run_solver(FemSkfem, p, n, **params).solution
    assert a.values.shape == b.values.shape
    for k, t in enumerate(p.output_times):
        np.testing.assert_allclose(a.evaluate(b.points, t), b.values[k], rtol=0, atol=1e-10)
