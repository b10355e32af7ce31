"""fem-skfem on the wider problem model (boxes): convection, radiation, sums of fluxes, k(x), k(x, T),
rho c(x) and regions; the data treatment (``data``) and the quadrature degree.

Exactness first (a solution in the FE space, linear in t, is reproduced to round-off by every cell
and degree), then the L2 orders on smooth manufactured problems: their T is linear in t, so every
theta step is exact in time and the error measured is the spatial one alone.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
import pytest
from support import Run, observed_order
from support import run as run_solver

from comparison import Box, Dirichlet, Material, Neumann, ParameterError, Problem, run_study
from comparison.mms import manufactured
from comparison.problem import Convection, Radiation
from methods.fem_common import default_quadrature_degree
from methods.fem_skfem import FemSkfem

skfem = pytest.importorskip("skfem")

run = partial(run_solver, FemSkfem)
DIM_OF = {"interval": 1, "triangle": 2, "quadrilateral": 2, "tetrahedron": 3, "hexahedron": 3}
COORDS = ("x", "y", "z")
#: expected L2 rates per degree (as scikit-fem's test_convergence states them)
RATE_L2 = {1: 2.0, 2: 3.0}


def l2_error(r: Run, exact: Callable, t: float) -> float:
    """The L2 norm of u_h - T on the run's mesh by a rule of degree 10 (exact for the polynomial
    part, far finer than the discretisation error for the rest)."""
    basis = skfem.Basis(r.solver.mesh, r.solver.basis.elem, intorder=10)  # same DOF numbering
    uh = np.asarray(basis.interpolate(r.solution.at(t)))
    x = np.asarray(basis.global_coordinates())
    u = exact(x.reshape(x.shape[0], -1), t).reshape(x.shape[1:])
    return float(np.sqrt(np.sum((uh - u) ** 2 * basis.dx)))


def in_dim(expression: str, dim: int) -> str:
    """``expression`` with the coordinates beyond ``dim`` set to zero (a 3D formula read in 1D or 2D)."""
    import sympy as sp

    return str(sp.sympify(expression).subs({sp.Symbol(c): 0 for c in COORDS[dim:]}))


def unit_box(dim: int) -> Box:
    return Box((0.0,) * dim, (1.0,) * dim)


# -- features ----------------------------------------------------------------------------------
def test_every_feature_of_the_box_model_is_listed_and_runs_through_the_harness():
    assert FemSkfem.features >= {"convection", "radiation", "flux-sum", "k(x)", "heat-capacity(x)", "regions"}
    p = manufactured("350 + 20 * (1 + t) * sin(x + 0.3)", unit_box(1),
                     {"left": ("convection", {"h": 2.0}), "right": ("radiation", {"emissivity": 0.5, "ambient": 300.0})},
                     k="1 + x/2 + T/400", heat_capacity="2 + x", output_times=(0.5,))
    assert FemSkfem.missing_features(p) == ()
    runs = run_study(p, ["fem-skfem"], [9], params={"fem-skfem": {"dt": 0.25, "degree": 2}}).runs
    assert runs["status"].tolist() == ["ok"], runs["message"].tolist()
    # P2 on h = 1/8 against a smooth T of size 350 (measured 4e-6)
    assert runs["max_error"].iloc[0] < 1e-4


# -- exactness: solutions in the FE space ------------------------------------------------------------
#: T = t q(x) + r(x) in the space of each degree; k(x) and rho c(x) linear, so the source and every
#: boundary datum are polynomials of the element's degree (in V_h: "interpolation" is exact too)
POLYNOMIAL = {1: "2*t + 1 + x/2 - y/4 + z/5", 2: "t*(1 + x - y/2) + x*x/2 + x*y/3 - z*z/4 + y"}
K_LINEAR, RHO_C = "1 + x/2 + y/3 + z/4", "2 + y + x/3"


def polynomial_problem(dim: int, degree: int, k: str = K_LINEAR, scale: float = 1.0, offset: float = 0.0) -> Problem:
    """``offset + scale * POLYNOMIAL[degree]`` with Dirichlet, convection, Neumann and (on the last
    part) a flux sum ``[Convection(h, 0), Neumann(h * ambient)]``: the same flux as ``Convection(h, ambient)``."""
    box = unit_box(dim)
    kinds = {"left": "dirichlet", "right": ("convection", {"h": 3.0}), "bottom": "neumann",
             "top": ("convection", {"h": 0.5}), "back": "dirichlet", "front": ("convection", {"h": 2.0})}
    T = f"{offset} + {scale} * ({POLYNOMIAL[degree]})"
    p = manufactured(in_dim(T, dim), box, {s: kinds[s] for s in box.sides}, k=in_dim(k, dim),
                     heat_capacity=in_dim(RHO_C, dim), output_times=(0.05, 0.1))
    last = box.sides[-1]
    conv = p.condition(last)
    summed = [Convection(conv.h, 0.0), Neumann(lambda x, t: conv.h * conv.ambient(x, t))]
    return p.with_(boundary={**p.boundary, last: summed})


CELL_DEGREES = [(cell, degree) for cell in DIM_OF for degree in (1, 2)]


@pytest.mark.parametrize("data", ["quadrature", "interpolation"])
@pytest.mark.parametrize("cell, degree", CELL_DEGREES)
def test_polynomial_solution_with_convection_flux_sum_k_of_x_and_rho_c_of_x_is_reproduced(cell, degree, data):
    dim = DIM_OF[cell]
    problem = polynomial_problem(dim, degree)
    assert problem.is_linear and {"convection", "flux-sum", "k(x)", "heat-capacity(x)"} <= problem.features
    sol = run(problem, 3 if dim == 3 else 4, degree=degree, cell=cell, theta=0.5, dt=0.025, data=data).solution
    # every form is integrated exactly and the data are in V_h; T linear in t: round-off only
    assert np.abs(sol.at(0.1) - problem.exact(sol.points, 0.1)).max() < 1e-10
    # k(x) and convection with a constant h keep the linear path: one factorisation for dt = 0.025
    assert sol.counters["factorizations"] == 1 and "nonlinear_solver" not in sol.counters


@pytest.mark.parametrize("cell, degree", CELL_DEGREES)
def test_polynomial_solution_with_radiation_and_k_of_x_and_T_is_reproduced_by_newton(cell, degree):
    # the made-up Neumann flux of manufactured() cancels radiation at each quadrature point, and
    # k(x, T_h) grad T_h . grad v is a polynomial the rule integrates exactly: the discrete solution is T
    dim = DIM_OF[cell]
    box = unit_box(dim)
    kinds = {"left": "dirichlet", "right": ("radiation", {"emissivity": 0.6, "ambient": 280.0}), "bottom": "neumann",
             "top": ("radiation", {"emissivity": 0.2, "ambient": 320.0}), "back": "dirichlet", "front": "convection"}
    T = in_dim(f"300 + 40 * ({POLYNOMIAL[degree]})", dim)
    problem = manufactured(T, box, {s: kinds[s] for s in box.sides}, k=in_dim("1 + x/2 + T/300", dim),
                           heat_capacity=in_dim(RHO_C, dim), output_times=(0.1,))
    assert not problem.is_linear
    # k(x, T_h) dT/dn v on a facet has degree 3p - 1: the default rule of degree 4 on the triangles of
    # tetrahedra falls short for P2 (on segments, Gauss with 3 points is exact to degree 5)
    q = 5 if (cell, degree) == ("tetrahedron", 2) else None
    sol = run(problem, 3 if dim == 3 else 4, degree=degree, cell=cell, theta=0.5, dt=0.05, quadrature_degree=q).solution
    # Newton stops at an update below 1e-10 * 400; the error after it is far smaller (measured < 1e-11)
    assert np.abs(sol.at(0.1) - problem.exact(sol.points, 0.1)).max() < 1e-9
    assert sol.counters["nonlinear_solver"] == "newton" and sol.counters["nonlinear_iterations"] >= 2


@pytest.mark.parametrize("data", ["quadrature", "interpolation"])
def test_a_heat_transfer_coefficient_varying_in_time_refactorises_each_step(data):
    # h(t) = 3 (1 + 10 t) with the Neumann part that keeps the same T: every step has its own Robin
    # matrix (old and new in Crank-Nicolson), and T is still reproduced
    base = polynomial_problem(2, 2)
    conv = base.condition("right")
    h = lambda x, t: np.full(np.shape(x)[1], 3.0 * (1.0 + 10.0 * t))  # noqa: E731
    neumann = Neumann(lambda x, t: -conv.h * (base.exact(x, t) - conv.ambient(x, t)) + h(x, t) * base.exact(x, t))
    problem = base.with_(boundary={**base.boundary, "right": [Convection(h, 0.0), neumann]})
    sol = run(problem, 4, degree=2, cell="triangle", theta=0.5, dt=0.025, data=data).solution
    # exact as above: the Robin term and the Neumann flux cancel at every time level
    assert np.abs(sol.at(0.1) - problem.exact(sol.points, 0.1)).max() < 1e-10
    assert sol.counters["factorizations"] == sol.counters["steps"] == 4


@pytest.mark.parametrize("cell, degree", [("interval", 1), ("interval", 2), ("triangle", 2), ("quadrilateral", 1),
                                          ("quadrilateral", 2), ("hexahedron", 2)])
def test_two_layers_with_the_interface_on_element_edges_are_reproduced(cell, degree):
    # T piecewise in the space, kink at x = 0.5 with k T_x continuous: a vertex plane of every mesh here
    dim = DIM_OF[cell]
    problem = two_layers(dim, F=("linear", "quadratic")[degree - 1])
    sol = run(problem, 5, degree=degree, cell=cell, theta=1.0, dt=0.05).solution
    # the quadrature points lie inside the cells, so each cell is all in one material: round-off only
    assert np.abs(sol.at(0.1) - problem.exact(sol.points, 0.1)).max() < 1e-10


# -- two layers --------------------------------------------------------------------------------------
def two_layers(dim: int, k: tuple[float, float] = (1.0, 4.0), rho_c: tuple[float, float] = (1.0, 2.5),
               F: str = "sine", h: float = 2.0) -> Problem:
    """Two materials, ``x < 0.5`` (the box's) and ``x > 0.5`` (a region), on the unit box.

    With the stretched coordinate :math:`\\xi = x/k_1` left of the interface and
    :math:`0.5/k_1 + (x - 0.5)/k_2` right of it, :math:`T = (1 + t)\\,(F(\\xi)\\,G(y) + H(y))` is continuous
    and so is :math:`k T_x = (1 + t) F'(\\xi) G`: temperature and flux match at ``x = 0.5``. Inside
    layer i, :math:`\\nabla\\cdot(k\\nabla T) = (1 + t)(F'' G / k_i + k_i (F G'' + H''))`, which gives the
    source. ``F = "sine"``: :math:`\\sin(2\\xi + 0.3)`, G = cos(y) (insulated at y = 0), H = 0;
    ``"linear"`` / ``"quadratic"``: :math:`1 + \\xi` / :math:`1 + \\xi + \\xi^2`, G = 1, H = y/2 (T piecewise
    in P1 / P2). Dirichlet on the left and top, convection with ``h`` on the right, the exact
    Neumann flux at the bottom, insulated front and back.
    """
    k1, k2 = k
    c1, c2 = rho_c
    F0, F1, F2 = {
        "sine": (lambda s: np.sin(2 * s + 0.3), lambda s: 2 * np.cos(2 * s + 0.3), lambda s: -4 * np.sin(2 * s + 0.3)),
        "linear": (lambda s: 1 + s, lambda s: 1 + 0 * s, lambda s: 0 * s),
        "quadratic": (lambda s: 1 + s + s * s, lambda s: 1 + 2 * s, lambda s: 2 + 0 * s),
    }[F]
    sine = F == "sine" and dim > 1
    linear_y = F != "sine" and dim > 1

    def right_layer(x):
        return np.asarray(x)[0] > 0.5

    def layer(x, left: float, right: float):
        return np.where(right_layer(x), right, left)

    def xi(x):
        return np.where(right_layer(x), 0.5 / k1 + (x[0] - 0.5) / k2, x[0] / k1)

    def G(x):  # and G'' = -G for the cosine, 0 otherwise
        return np.cos(x[1]) if sine else np.ones(np.shape(x)[1])

    def H(x):
        return x[1] / 2 if linear_y else np.zeros(np.shape(x)[1])

    def exact(x, t):
        x = np.asarray(x, dtype=float)
        return (1 + t) * (F0(xi(x)) * G(x) + H(x))

    def source(x, t):
        ki, ci = layer(x, k1, k2), layer(x, c1, c2)
        G_yy = -G(x) if sine else 0.0
        return ci * (F0(xi(x)) * G(x) + H(x)) - (1 + t) * (F2(xi(x)) * G(x) / ki + ki * F0(xi(x)) * G_yy)

    def ambient(x, t):  # T + (k T_x)/h on x = 1: k dT/dn = -h (T - ambient)
        return exact(x, t) + (1 + t) * F1(xi(x)) * G(x) / h

    box = unit_box(dim)
    boundary: dict = {"left": Dirichlet(exact), "right": Convection(h, ambient)}
    if dim > 1:
        boundary["top"] = Dirichlet(exact)
        if linear_y:  # k dT/dn = -k (1 + t) H'(0) at y = 0
            boundary["bottom"] = Neumann(lambda x, t: -layer(x, k1, k2) * (1 + t) / 2)
    return Problem("two-layers", box, Material(k1, c1), boundary, initial=lambda x, t: exact(x, 0.0),
                   output_times=(0.1,), source=source, exact=exact,
                   regions={"right": (right_layer, Material(k2, c2))})


def test_two_layers_builder_matches_temperature_and_flux_at_the_interface():
    p = two_layers(2)
    assert p.features == {"regions", "convection"}
    y = np.linspace(0, 1, 5)
    left, right = np.stack([0.5 - 1e-7 + 0 * y, y]), np.stack([0.5 + 1e-7 + 0 * y, y])
    # continuity of T and of k T_x (one-sided differences of 1e-7: agreement to ~1e-6)
    np.testing.assert_allclose(p.exact(left, 0.3), p.exact(right, 0.3), atol=1e-6)
    e = np.array([[1e-7], [0.0]])
    flux = [p.conductivity(0 * y, s) * (p.exact(s + e, 0.3) - p.exact(s - e, 0.3)) / 2e-7
            for s in (left - e, right + e)]
    np.testing.assert_allclose(flux[0], flux[1], atol=1e-5)


# -- convergence orders ------------------------------------------------------------------------------
SQUARE, ROD = unit_box(2), unit_box(1)


def _case(name: str, dim: int) -> Problem:
    """The smooth manufactured problems of the order tests, each linear in t."""
    box = SQUARE if dim == 2 else ROD
    sides2 = dim == 2

    def on(kinds_1d: dict, kinds_2d: dict) -> dict:
        return {**kinds_1d, **(kinds_2d if sides2 else {})}

    smooth = in_dim("(1 + t) * exp(x/2) * sin(y + 1) + cos(x - y)", dim)
    if name == "robin":  # convection on two sides
        return manufactured(smooth, box, on({"left": "dirichlet", "right": ("convection", {"h": 2.0})},
                                            {"bottom": "dirichlet", "top": ("convection", {"h": 5.0})}), output_times=(1.0,))
    if name == "radiation":  # absolute temperatures 320-400 K, radiation plus the made-up Neumann flux
        return manufactured(in_dim("350 + 30 * (1 + t) * sin(x + 0.3) * cos(y)", dim), box,
                            on({"left": "dirichlet", "right": ("radiation", {"emissivity": 0.5, "ambient": 300.0})},
                               {"bottom": "neumann", "top": ("radiation", {"emissivity": 0.3, "ambient": 320.0})}),
                            output_times=(1.0,))
    kinds = on({"left": "dirichlet", "right": "convection"}, {"bottom": "dirichlet", "top": "neumann"})
    if name == "k(x)":
        return manufactured(smooth, box, kinds, k=in_dim("1 + x/2 + y**2/4", dim), output_times=(1.0,))
    if name == "k(x,T)":
        return manufactured(smooth, box, kinds, k="1 + x/2 + T/4", output_times=(1.0,))
    if name == "rho_c(x)":
        return manufactured(smooth, box, kinds, heat_capacity=in_dim("2 + x + y", dim), output_times=(1.0,))
    if name == "two layers":
        return two_layers(dim).with_(output_times=(1.0,))
    raise KeyError(name)


CASES = ("robin", "radiation", "k(x)", "k(x,T)", "rho_c(x)", "two layers")
RESOLUTIONS = {1: (9, 17, 33), 2: (5, 9, 17)}  # halved meshes; the interface x = 0.5 on a vertex line


def spatial_orders(problem: Problem, cell: str, degree: int, **params) -> tuple[tuple[float, ...], list[float]]:
    ns = RESOLUTIONS[degree]
    # backward Euler is exact in time for a T linear in t: two steps of 0.5 to t = 1
    errors = [l2_error(run(problem, n, degree=degree, cell=cell, theta=1.0, dt=0.5, **params), problem.exact, 1.0)
              for n in ns]
    return observed_order([problem.domain.spacing(n) for n in ns], errors).pairwise, errors


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("cell", ["interval", "triangle", "quadrilateral"])
@pytest.mark.parametrize("case", CASES)
def test_l2_order_on_smooth_manufactured_problems(case, cell, degree):
    problem = _case(case, DIM_OF[cell])
    orders, errors = spatial_orders(problem, cell, degree)
    # asymptotic rate on halved meshes; 0.1 allows the pre-asymptotic drift (measured within 0.03)
    assert abs(orders[-1] - RATE_L2[degree]) < 0.1, (errors, orders)


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("case", ["robin", "radiation", "k(x)"])
def test_l2_order_with_interpolated_data(case, degree):
    problem = _case(case, 2)
    orders, errors = spatial_orders(problem, "quadrilateral", degree, data="interpolation")
    # the interpolation error of the data is O(h^(p+1)) too (measured within 0.03 of the rate)
    assert abs(orders[-1] - RATE_L2[degree]) < 0.1, (errors, orders)


# -- nonlinear solvers -------------------------------------------------------------------------------
def test_radiation_newton_and_picard_reach_the_same_solution():
    problem = _case("radiation", 2)
    newton = run(problem, 9, degree=2, dt=0.25).solution
    picard = run(problem, 9, degree=2, dt=0.25, nonlinear_solver="picard").solution
    # both iterate the same discrete equations to updates below 1e-10 * 400
    assert np.abs(newton.values - picard.values).max() < 1e-7
    assert newton.counters["nonlinear_solver"] == "newton" and picard.counters["nonlinear_solver"] == "picard"
    # with a constant k the Picard iteration linearises the boundary flux as Newton does: the same count
    assert picard.counters["nonlinear_iterations"] == newton.counters["nonlinear_iterations"]
    kT = _case("k(x,T)", 2)
    n, p = (run(kT, 9, degree=2, dt=0.25, nonlinear_solver=s).solution for s in ("newton", "picard"))
    # k(x, T): Picard lags the conductivity, so it needs more iterations than Newton
    assert np.abs(n.values - p.values).max() < 1e-8 and p.counters["nonlinear_iterations"] > n.counters["nonlinear_iterations"]


# -- data treatment and quadrature -------------------------------------------------------------------
def test_data_quadrature_and_interpolation_are_the_documented_loads():
    import skfem
    from skfem.models.poisson import mass

    problem = _case("robin", 2)
    t = 0.4
    for cell in ("triangle", "quadrilateral"):
        q = FemSkfem(degree=2, cell=cell)
        q.setup(problem, 5)
        i = FemSkfem(degree=2, cell=cell, data="interpolation")
        i.setup(problem, 5)
        # "quadrature": int s v with s at the rule's points (scikit-fem's own LinearForm)
        quad_source = skfem.asm(skfem.LinearForm(lambda v, w: problem.source_values(w.x.reshape(2, -1), t)
                                                 .reshape(w.x.shape[1:]) * v), q.basis)
        np.testing.assert_allclose(q.ops.load(q.source(t)), quad_source, rtol=0, atol=1e-13)
        # "interpolation": int s_h v = M s(x_j), M the mass matrix of the same rule
        interp_source = skfem.asm(mass, i.basis) @ problem.source_values(i.doflocs, t)
        np.testing.assert_allclose(i.ops.load(i.source(t)), interp_source, rtol=0, atol=1e-13)
        # a convection side: -h (T_h - ambient_h) with the ambient interpolated on the side's DOFs
        part = next(p for p in i.parts if p.name == "top")
        side = np.flatnonzero(problem.domain.side_mask("top", i.doflocs))
        nodal = np.zeros(i.basis.N)
        nodal[side] = problem.condition("top").ambient(i.doflocs[:, side], t)
        T = np.linspace(0.0, 1.0, i.basis.N)
        expected = -5.0 * (np.asarray(part.basis.interpolate(T)) - np.asarray(part.basis.interpolate(nodal))).ravel()
        np.testing.assert_allclose(part.flux(t, T), expected, rtol=0, atol=1e-13)
        # and the two differ on data outside V_h (the size of the interpolation error)
        assert 1e-8 < np.abs(q.load(t) - i.load(t)).max() < 1e-2


@pytest.mark.parametrize("cell, degree, q, points", [
    ("interval", 1, 2, 2), ("interval", 2, 4, 3), ("triangle", 1, 2, 3), ("triangle", 2, 4, 6),
    ("quadrilateral", 1, 4, 9), ("quadrilateral", 2, 8, 25), ("tetrahedron", 2, 4, 11), ("hexahedron", 1, 6, 64),
])
def test_default_quadrature_degree_and_its_rule(cell, degree, q, points):
    # twice the total degree of the basis (2p; 2 d p on tensor cells): scikit-fem's own default rule
    assert default_quadrature_degree(cell, degree) == q
    s = FemSkfem(degree=degree, cell=cell)
    s.setup(polynomial_problem(DIM_OF[cell], degree), 3)
    assert s.quadrature_degree == q and s.basis.X.shape[1] == points
    ref = skfem.Basis(s.mesh, s.basis.elem)
    assert np.array_equal(ref.X, s.basis.X) and np.array_equal(ref.W, s.basis.W)


def test_quadrature_degree_parameter():
    problem = _case("robin", 2)
    r4 = run(problem, 5, degree=1, cell="triangle", dt=0.5).solution
    r6 = run(problem, 5, degree=1, cell="triangle", dt=0.5, quadrature_degree=6).solution
    # a finer rule changes the integrals of the non-polynomial data, by far less than the error (~1e-3)
    assert 1e-9 < np.abs(r4.values - r6.values).max() < 1e-4
    with pytest.raises(ParameterError, match="quadrature_degree=1.* at least 2"):
        FemSkfem(quadrature_degree=1)
    with pytest.raises(ParameterError, match="data='nodal'"):
        FemSkfem(data="nodal")
    assert FemSkfem(quadrature_degree="5").params["quadrature_degree"] == 5  # from the command line


def test_radiation_alone_on_a_side_with_fields_as_data():
    # emissivity and ambient as fields f(x, t); a constant-in-time steady state T = T_amb is kept
    amb = lambda x, t: np.full(np.shape(x)[1], 300.0)  # noqa: E731
    problem = Problem("rad", ROD, Material(2.0, 3.0), {"right": Radiation(lambda x, t: 0.5 + 0 * x[0], amb)},
                      initial=300.0, output_times=(0.5,))
    assert problem.features == {"radiation"}
    for data in ("quadrature", "interpolation"):
        sol = run(problem, 5, degree=2, dt=0.1, data=data).solution
        # the ambient is the initial temperature: nothing moves but round-off
        assert np.abs(sol.at(0.5) - 300.0).max() < 1e-9
