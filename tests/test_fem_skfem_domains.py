"""fem-skfem on the meshed domains: disks and annuli (curved; P2 isoparametric), polygons (the
L-shape, a square with a square hole) and a two-region gmsh model.

The manufactured T are linear in t, so the theta step is exact in time and the error measured is
the spatial one (plus the small transient of the initial interpolation error); the Bessel mode of
``disk-2d`` runs Crank-Nicolson with a small step. L2 norms are taken on the run's own mesh (for P2 on
a disk or annulus the curved one) by a rule of degree 10.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
import pytest
from support import Run, piecewise_T, two_regions_problem
from support import run as run_solver

from comparison import Dirichlet, Problem, get_problem, run_study
from comparison.geometry import Annulus, Disk, Polygon
from comparison.metrics import observed_order
from comparison.mms import manufactured
from methods.fem_skfem import FemSkfem

skfem = pytest.importorskip("skfem")
pytest.importorskip("gmsh")

run = partial(run_solver, FemSkfem)
RESOLUTIONS = (9, 17, 33)
#: expected L2 rates per degree (as scikit-fem's test_convergence states them)
RATE_L2 = {1: 2.0, 2: 3.0}
#: slack on an observed order: gmsh's unstructured meshes at 9-33 points per edge do not halve h exactly
SLACK = 0.25

L_SHAPE = Polygon([(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)])
HOLED = Polygon([(0, 0), (1, 0), (1, 1), (0, 1)], holes=[[(0.35, 0.35), (0.65, 0.35), (0.65, 0.65), (0.35, 0.65)]])
#: smooth, linear in t (the L-shape's corner does not matter for a T that is smooth across it)
SMOOTH_T = "(1 + t) * (sin(2*x + 0.3) * cos(1.5*y) + x*y)"


def l2_error(r: Run, exact: Callable, t: float) -> float:
    """The L2 norm of u_h - T on the run's mesh by a rule of degree 10 (the curved mesh for P2 on a circle)."""
    basis = skfem.Basis(r.solver.mesh, r.solver.basis.elem, intorder=10)  # same DOF numbering
    uh = np.asarray(basis.interpolate(r.solution.at(t)))
    x = np.asarray(basis.global_coordinates())
    u = exact(x.reshape(x.shape[0], -1), t).reshape(x.shape[1:])
    return float(np.sqrt(np.sum((uh - u) ** 2 * basis.dx)))


def orders(problem: Problem, degree: int, resolutions=RESOLUTIONS, **params) -> tuple[float, list[float]]:
    """The fitted L2 order over ``resolutions`` and the errors."""
    errors = []
    for n in resolutions:
        r = run(problem, n, degree=degree, **params)
        errors.append(l2_error(r, problem.exact, problem.t_end))
    return observed_order([problem.domain.spacing(n) for n in resolutions], errors).alpha, errors


def test_the_domain_features_are_listed_and_triangles_are_the_only_cell():
    assert FemSkfem.features >= {"domain:disk", "domain:annulus", "domain:polygon", "domain:gmshdomain"}
    disk = get_problem("disk-2d")
    assert FemSkfem(cell="quadrilateral").supports(disk) == (
        False, "cell 'quadrilateral' does not fit a Disk mesh (use one of triangle)")
    r = run(disk, 9)
    assert r.solver.cell == "triangle" and type(r.solver.mesh).__name__ == "MeshTri1"
    assert type(run(disk, 9, degree=2).solver.mesh).__name__ == "MeshTri2"  # isoparametric on the circle
    assert type(run(l_shape_problem(), 9, degree=2).solver.mesh).__name__ == "MeshTri1"  # straight edges are exact
    assert FemSkfem().expected_order(disk, {"degree": 2}) == 3.0


def l_shape_problem() -> Problem:
    kinds = {f"edge{i}": k for i, k in enumerate(("dirichlet", "neumann", ("convection", {"h": 2.0}),
                                                  "neumann", "dirichlet", "dirichlet"))}
    return manufactured(SMOOTH_T, L_SHAPE, kinds, name="lshape-smooth", output_times=(0.1,))


def holed_problem() -> Problem:
    kinds = {"edge0": "dirichlet", "edge1": ("convection", {"h": 3.0}), "edge2": "neumann", "edge3": "dirichlet",
             "hole0": ("convection", {"h": 1.0})}
    return manufactured(SMOOTH_T, HOLED, kinds, name="holed-square", output_times=(0.1,))


def test_p2_midpoints_lie_on_the_circles_and_dirichlet_dofs_on_their_part():
    ring = Annulus((0.0, 0.0), 0.5, 1.0)
    p = manufactured("x + y", ring, {"inner": "dirichlet", "outer": "convection"})
    s = run(p, 9, degree=2).solver
    for part, radius in (("inner", 0.5), ("outer", 1.0)):
        x = s.doflocs[:, s.boundary_dofs(part)]
        np.testing.assert_allclose(np.hypot(*x), radius, rtol=1e-14)  # midpoints projected: r = R to round-off
    np.testing.assert_array_equal(s.dirichlet_dofs, np.sort(s.boundary_dofs("inner")))


# -- the built-in curved problems ----------------------------------------------------------------
@pytest.mark.parametrize("degree, slow", [(1, 2.0 - SLACK), (2, 3.0 - SLACK)])
def test_disk_2d_meets_the_bessel_mode_and_converges(degree, slow):
    p = get_problem("disk-2d")
    alpha, errors = orders(p, degree, theta=0.5, dt=p.t_end / 400)
    assert alpha >= slow, (alpha, errors)
    # P1 at 33 points: L2 error 1e-3 of a mode of amplitude 0.37 (h^2 |T''|); P2: 1e-5 (isoparametric, h^3)
    assert errors[-1] < {1: 2e-3, 2: 1e-5}[degree]


def test_annulus_2d_meets_its_steady_profile_and_converges_at_order_2():
    p = get_problem("annulus-2d")
    alpha, errors = orders(p, 1, dt=p.t_end / 20)  # steady data: backward Euler makes no time error beyond the initial transient
    assert alpha >= 2.0 - SLACK, (alpha, errors)
    r = run(p, 33, dt=p.t_end / 20)
    assert r.max_error < 1e-3  # h^2 |T''| / 8 with h = 1/16 and |T''| <= 1/r^2 |B| ~ 2.5


# -- polygons: straight edges are exact, so P2 keeps order 3 ---------------------------------------
@pytest.mark.parametrize("make", [l_shape_problem, holed_problem], ids=["l-shape", "holed-square"])
@pytest.mark.parametrize("degree", [1, 2])
def test_manufactured_problems_on_polygons_converge_at_degree_plus_one(make, degree):
    alpha, errors = orders(make(), degree)
    assert alpha >= RATE_L2[degree] - SLACK, (alpha, errors)


@pytest.mark.parametrize("degree", [1, 2])
def test_manufactured_problem_on_a_disk_with_a_neumann_rim_converges(degree):
    # the normal flux follows the circle's normal; P2 isoparametric keeps order 3
    p = manufactured(SMOOTH_T, Disk((0.2, 0.1), 0.8), {"boundary": "neumann"}, output_times=(0.1,))
    alpha, errors = orders(p, degree)
    assert alpha >= RATE_L2[degree] - SLACK, (alpha, errors)


# -- two regions of a gmsh model --------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_regions(tmp_path_factory) -> Problem:
    return two_regions_problem(tmp_path_factory.mktemp("geo"))


@pytest.mark.parametrize("degree", [1, 2])
def test_two_regions_of_a_gmsh_model_reproduce_the_piecewise_linear_solution(two_regions, degree):
    r = run(two_regions, 9, degree=degree, dt=0.025)
    assert two_regions.features == {"regions", "domain:gmshdomain"}
    # T is in the FE space (the mesh follows the interface) and linear in t: exact to round-off
    assert r.max_error < 1e-10
    x = np.array([[0.5, 1.0, 1.5, 2.0], [0.3, 0.5, 0.7, 0.2]])
    np.testing.assert_allclose(r.solution.evaluate(x, 0.1), piecewise_T(x, 0.1), atol=1e-10)  # probes in either region


def test_energy_balance_across_two_regions(two_regions):
    """From T = 0, west at 1, east at 0: the heat stored, int rho c T, grows by what enters through the
    Dirichlet sides (their reactions), step by step (backward Euler: M (T^n+1 - T^n) / dt + K T^n+1 = F)."""
    p = two_regions.with_(boundary={"west": Dirichlet(1.0), "east": Dirichlet(0.0)}, initial=0.0, source=0.0,
                          exact=None, output_times=(0.05, 0.1))
    r = run(p, 9, dt=0.05)
    s = r.solver
    T1, T2 = r.solution.values[0], r.solution.values[1]
    reaction = s.M @ (T2 - T1) / 0.05 + s.K @ T2  # heat entering through each Dirichlet DOF; zero elsewhere
    np.testing.assert_allclose(reaction[s.free_dofs], 0.0, atol=1e-10)  # the interior balances exactly
    stored = np.ones(s.basis.N) @ s.M @ (T2 - T1)
    assert stored == pytest.approx(0.05 * reaction[s.dirichlet_dofs].sum(), rel=1e-10)  # sum over rows: K 1 = 0
    assert np.all(T2 >= -1e-12) and np.all(T2 <= 1 + 1e-12)  # between the wall temperatures


# -- the harness, default settings ----------------------------------------------------------------
def test_disk_2d_runs_through_run_study_with_default_settings():
    study = run_study("disk-2d", "fem-skfem", [17])
    row = study.runs.iloc[0]
    assert row.status == "ok", row.message
    # dt = "auto" (backward Euler) and P1 at h = 1/8: within 2 % of the mode's amplitude 0.37
    assert row.max_error < 0.02 * 0.37
