"""fem-dolfinx on the wider problem model: convection, radiation, sums of fluxes, k(x), k(x, T),
rho c(x) and layers, on boxes; exactness for what P1/P2 must reproduce, and the L2 orders.

Each problem is manufactured (``comparison.manufactured``, or by hand for the two layers) with
T linear in t, so the theta scheme adds no time error of its own (the only time error is the
decay of the initial projection error, made small by Crank-Nicolson and a small step); meshes
are small (at most 16 x 16 cells).
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest
from support import Run, fit_order
from support import run as run_solver

pytest.importorskip("dolfinx_solver")

from comparison import Box, Dirichlet, Material, Neumann, Problem  # noqa: E402
from comparison.mms import manufactured  # noqa: E402
from comparison.problem import Convection  # noqa: E402
from methods.fem_common import default_quadrature_degree  # noqa: E402
from methods.fem_dolfinx import FemDolfinx  # noqa: E402
from methods.fem_dolfinx.quadrature import quadrature_rule  # noqa: E402

run = partial(run_solver, FemDolfinx)
SQUARE = Box((0.0, 0.0), (1.0, 1.0))
ALL_KINDS = ("convection", "radiation", "k(x)", "k(x,T)", "heat-capacity(x)", "layers")


# -- the problems -------------------------------------------------------------------------------------------
def model_problem(kind: str, T: str = "(1 + x + x*y/2 + sin(x)*cos(y)) * (1 + t)", t_end: float = 0.1) -> Problem:
    """A manufactured problem on the unit square that needs ``kind`` (one of :data:`ALL_KINDS`)."""
    times = (t_end / 2, t_end)
    if kind == "layers":
        return layers_problem(t_end)
    if kind == "convection":  # two convective sides, two Dirichlet
        return manufactured(T, SQUARE, {"left": "dirichlet", "bottom": "dirichlet", "right": ("convection", {"h": 2.0}),
                                        "top": ("convection", {"h": 0.5})}, output_times=times, name="convection")
    if kind == "radiation":  # 300-400 K, a small emissivity; the made-up Neumann flux makes it a flux sum
        hot = "350 + 30*sin(x + y/2) * (1 + t)" if "sin(x)" in T else T
        return manufactured(hot, SQUARE, {"left": "dirichlet", "bottom": "neumann", "top": "dirichlet",
                                          "right": ("radiation", {"emissivity": 0.05, "ambient": 300.0})},
                            output_times=times, name="radiation")
    walls = {"left": "dirichlet", "bottom": "neumann", "right": "neumann", "top": "dirichlet"}
    if kind == "k(x)":
        return manufactured(T, SQUARE, walls, k="1 + x + y**2/2", output_times=times, name="k(x)")
    if kind == "k(x,T)":
        return manufactured(T, SQUARE, walls, k="1 + x/2 + T/10", output_times=times, name="k(x,T)")
    if kind == "heat-capacity(x)":
        return manufactured(T, SQUARE, walls, heat_capacity="2 + x*y", output_times=times, name="rho_c(x)")
    raise ValueError(kind)


#: the two layers: k and rho c on the left (the base material) and on the right (x > 1/2, a region)
K_LEFT, K_RIGHT, C_LEFT, C_RIGHT = 1.0, 4.0, 1.0, 2.0


def layer_profile(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """g(x) and g', g'' of T = g(x) cos(y) (1 + t): sin(2x) on the left, and on the right the
    continuation with the same value and the same flux k g' at x = 1/2 (k jumps from 1 to 4)."""
    right = x > 0.5
    s = x - 0.5
    g = np.where(right, np.sin(1.0) + 2 * np.cos(1.0) / K_RIGHT * np.sin(s), np.sin(2 * x))
    dg = np.where(right, 2 * np.cos(1.0) / K_RIGHT * np.cos(s), 2 * np.cos(2 * x))
    d2g = np.where(right, -2 * np.cos(1.0) / K_RIGHT * np.sin(s), -4 * np.sin(2 * x))
    return g, dg, d2g


def layers_problem(t_end: float = 0.1) -> Problem:
    """Two layers meeting at x = 1/2 (on element edges for an even number of cells per axis):
    T = g(x) cos(y) (1 + t) with T and k dT/dx continuous there (:func:`layer_profile`); source
    rho c T_t - k Laplace T per layer; Dirichlet left and right, the exact flux k dT/dn on the bottom
    and top."""

    def exact(x, t):
        g, _, _ = layer_profile(x[0])
        return g * np.cos(x[1]) * (1 + t)

    def k_of(x):
        return np.where(x[0] > 0.5, K_RIGHT, K_LEFT)

    def source(x, t):
        g, _, d2g = layer_profile(x[0])
        c = np.where(x[0] > 0.5, C_RIGHT, C_LEFT)
        return c * g * np.cos(x[1]) - k_of(x) * (d2g - g) * np.cos(x[1]) * (1 + t)

    def flux_top(x, t):  # k dT/dy at y = 1
        return -k_of(x) * layer_profile(x[0])[0] * np.sin(1.0) * (1 + t)

    boundary = {"left": Dirichlet(exact), "right": Dirichlet(exact), "bottom": Neumann(0.0), "top": Neumann(flux_top)}
    return Problem("layers", SQUARE, Material(K_LEFT, C_LEFT), boundary, initial=lambda x, t: exact(x, 0.0),
                   output_times=(t_end / 2, t_end), source=source, exact=exact,
                   regions={"right": (lambda x: x[0] > 0.5, Material(K_RIGHT, C_RIGHT))})


def polynomial_problem(kind: str, degree: int) -> Problem:
    """``kind``'s problem with an exact T of the element's degree in space and linear in time."""
    T = {1: "(1 + x + 2*y) * (1 + t)", 2: "(1 + x + 2*y + x*y + x**2 - y**2/2) * (1 + t)"}[degree]
    if kind == "radiation":
        T = {1: "350 + (20*x + 10*y) * (1 + t)", 2: "350 + (20*x + 10*y + 5*x*y + 8*x**2) * (1 + t)"}[degree]
    if kind == "layers":  # T = (g(x) + y)(1 + t), g piecewise of the degree with k g' continuous at x = 1/2
        b = degree - 1.0  # the x^2 coefficient on both sides

        def g(x):
            s = x - 0.5
            slope = (1 + b) * K_LEFT / K_RIGHT  # k g' continuous: K_LEFT (1 + 2 b / 2) = K_RIGHT g'(1/2+)
            return np.where(x > 0.5, 0.5 + b / 4 + slope * s + b * s**2, x + b * x**2)

        def exact(x, t):
            return (g(x[0]) + x[1]) * (1 + t)

        def k_of(x):
            return np.where(x[0] > 0.5, K_RIGHT, K_LEFT)

        def source(x, t):  # rho c T_t - k Laplace T, with g'' = 2 b on both sides
            return np.where(x[0] > 0.5, C_RIGHT, C_LEFT) * (g(x[0]) + x[1]) - k_of(x) * 2 * b * (1 + t)

        boundary = {"left": Dirichlet(exact), "right": Dirichlet(exact),
                    "bottom": Neumann(lambda x, t: -k_of(x) * (1 + t)), "top": Neumann(lambda x, t: k_of(x) * (1 + t))}
        return Problem("layers-polynomial", SQUARE, Material(K_LEFT, C_LEFT), boundary,
                       initial=lambda x, t: exact(x, 0.0), output_times=(0.05, 0.1), source=source, exact=exact,
                       regions={"right": (lambda x: x[0] > 0.5, Material(K_RIGHT, C_RIGHT))})
    return model_problem(kind, T)


# -- the rule ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cell, degree, expected", [("interval", 2, 4), ("triangle", 1, 2), ("triangle", 2, 4),
                                                    ("quadrilateral", 1, 4), ("quadrilateral", 2, 8),
                                                    ("tetrahedron", 2, 4), ("hexahedron", 1, 6)])
def test_the_default_degree_is_scikit_fems_and_the_rule_is_exact_to_it(cell, degree, expected):
    q = default_quadrature_degree(cell, degree)
    assert q == expected  # scikit-fem's Basis: intorder = 2 * elem.maxdeg (p on simplices, p dim on Q_p)
    points, weights = quadrature_rule(cell, q)
    dim = points.shape[1]
    volume = {"interval": 1.0, "triangle": 0.5, "quadrilateral": 1.0, "tetrahedron": 1 / 6, "hexahedron": 1.0}[cell]
    assert weights.sum() == pytest.approx(volume, rel=1e-13)  # the rule integrates 1 to the cell's volume
    m = q // dim  # x^m y^m ... has total degree <= q
    # int prod x_i^m: (m + 1)^-d on the unit cube, (m!)^d / (d (m + 1))! on the reference simplex
    simplex = cell in ("triangle", "tetrahedron")
    exact = math.factorial(m) ** dim / math.factorial(dim * (m + 1)) if simplex else (m + 1.0) ** -dim
    assert weights @ np.prod(points**m, axis=1) == pytest.approx(exact, rel=1e-12)  # exact to its degree


# -- exactness -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ALL_KINDS)
@pytest.mark.parametrize("cell, degree", [("triangle", 1), ("quadrilateral", 2)])
def test_a_solution_in_the_space_is_reproduced(kind, cell, degree):
    """T in V_h at every time and linear in t, every integral exact or (radiation, k(x, T)) the law
    applied at the same points as the data: the discrete equations hold for the interpolant of T."""
    problem = polynomial_problem(kind, degree)
    sol = run(problem, 5, degree=degree, cell=cell, theta=0.5, dt=0.025).solution
    for t in problem.output_times:
        err = np.max(np.abs(sol.at(t) - problem.exact(sol.points, t)))
        # rounding only; Newton (radiation, k(x, T)) stops at an update of 1e-10 max(1, |T|) (|T| ~ 400)
        assert err < 1e-9 * max(1.0, np.max(np.abs(sol.at(t)))), (t, err)


def test_a_convective_h_that_varies_in_time_refactorises_each_step_and_stays_exact():
    """h(x, t) = 1 + y + 10 t on the right: A takes R(t^{n+1}), B takes R(t^n); T = 1 + x + y + t is
    reproduced only if both do. With h constant the matrix is factorised once."""
    exact = lambda x, t: 1 + x[0] + x[1] + t  # noqa: E731
    h = lambda x, t: 1 + x[1] + 10 * t  # noqa: E731
    ambient = lambda x, t: exact(x, t) + 1.0 / h(x, t)  # k dT/dx = 1 = -h (T - T_inf)  # noqa: E731
    problem = Problem("robin(t)", SQUARE, Material(1.0, 1.0),
                      {"left": Dirichlet(exact), "right": Convection(h, ambient), "bottom": Neumann(-1.0), "top": Neumann(1.0)},
                      initial=lambda x, t: exact(x, 0.0), output_times=(0.05, 0.1), source=1.0, exact=exact)
    sol = run(problem, 5, theta=0.5, dt=0.01).solution
    # T is in V_h and linear in t: the theta step with R(t^{n+1}) in A and R(t^n) in B is exact up to rounding
    assert np.max(np.abs(sol.at(0.1) - exact(sol.points, 0.1))) < 1e-11
    assert sol.counters["factorizations"] == sol.counters["steps"]  # h changes every step: A changes every step
    steady = run(problem.with_(boundary={**problem.boundary, "right": Convection(2.0, lambda x, t: exact(x, t) + 0.5)}),
                 5, theta=0.5, dt=0.01).solution
    assert steady.counters["factorizations"] == 1  # h = 2: one A for the one step size
    assert np.max(np.abs(steady.at(0.1) - exact(steady.points, 0.1))) < 1e-11


def test_a_numpy_k_of_T_is_sampled_and_newton_gives_the_ufl_solution():
    """k = 1 + T/2 written in UFL (a k(T)) and as a numpy k(x, T) (sampled at the quadrature points,
    dk/dT by central differences in the Jacobian): the same discrete problem, the same solution."""
    base = manufactured("(1 + x + sin(2*x)*y) * (1 + t)", SQUARE,
                        {"left": "dirichlet", "bottom": "neumann", "right": "convection", "top": "dirichlet"},
                        k="1 + T/2", output_times=(0.05, 0.1))
    in_ufl = base.with_(material=Material(lambda T: 1 + T / 2))
    sampled = base.with_(material=Material(lambda x, T: 1 + T / 2, temperature_dependent=True))
    a = run(in_ufl, 9, degree=1, cell="triangle", theta=0.5, dt=0.01).solution
    b = run(sampled, 9, degree=1, cell="triangle", theta=0.5, dt=0.01).solution
    # P1 on triangles: k(T_h) grad T_h . grad v is linear, integrated exactly by both; Newton to 1e-10
    assert np.max(np.abs(a.values - b.values)) < 1e-9
    assert b.counters["nonlinear_iterations"] <= 4 * b.counters["steps"]  # Newton, not a fixed point: few iterations


def test_the_data_treatment_is_a_parameter_and_both_converge():
    problem = model_problem("convection")
    q = run(problem, 9, degree=1, cell="triangle", theta=0.5, dt=0.01, data="quadrature")
    i = run(problem, 9, degree=1, cell="triangle", theta=0.5, dt=0.01, data="interpolation")
    # x-dependent data: the two loads differ by the interpolation error, O(h^2) at the nodes here
    assert 1e-6 < np.max(np.abs(q.solution.values - i.solution.values)) < 1e-2
    assert q.max_error < 1e-2 and i.max_error < 1e-2  # both approximate the same T (P1 at 9 x 9 nodes)


# -- orders --------------------------------------------------------------------------------------------------
def sample_points(per_axis: int) -> np.ndarray:
    """A tensor grid of points off the mesh nodes (offset 0.37 of a sample cell) on the unit square."""
    s = (np.arange(per_axis) + 0.37) / per_axis
    return np.stack([g.ravel() for g in np.meshgrid(s, s, indexing="ij")])


def l2_error(problem: Problem, r: Run, per_axis: int = 96) -> float:
    """The RMS error over :func:`sample_points` at the last output time: the L2 norm of the error on
    the unit square up to the sampling (the same 96 x 96 points for every mesh: 6 or more per cell)."""
    x, t = sample_points(per_axis), problem.output_times[-1]
    return float(np.sqrt(np.mean((r.solution.evaluate(x, t) - problem.exact(x, t)) ** 2)))


#: expected L2 orders per element degree (Lagrange P_k / Q_k: k + 1), as data
RATE_L2 = {1: 2.0, 2: 3.0}
ORDER_CASES = [(kind, cell) for kind in ALL_KINDS for cell in ("triangle", "quadrilateral")]


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("kind, cell", ORDER_CASES)
def test_l2_order(kind, cell, degree):
    problem = model_problem(kind)
    resolutions = (5, 9, 17)  # 4, 8, 16 cells: the layers' interface x = 1/2 lies on element edges
    runs = [run(problem, n, degree=degree, cell=cell, theta=0.5, dt=0.005) for n in resolutions]
    fit = fit_order(runs, lambda r: l2_error(problem, r))
    rates = np.array(fit.pairwise)
    # the L2 order of P_k/Q_k is k + 1 (measured 1.98-2.00 and 2.95-3.00); 0.1 allows the coarse pair's
    # pre-asymptotic range, and CN at dt = 0.005 keeps the time error (the decay of the initial
    # projection error; T is linear in t) well below the space error of the finest mesh
    assert rates.size == 2 and np.all(np.abs(rates - RATE_L2[degree]) < 0.1), (kind, cell, degree, rates)
