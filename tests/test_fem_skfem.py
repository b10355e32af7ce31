"""Tests of the scikit-fem solver: polynomial exactness, convergence orders, Neumann data,
the nonlinear iterations, and parameter checks. Problems are built inline with exact solutions."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from support import Run, observed_order, sine_problem
from support import run as run_solver

from comparison import Box, Dirichlet, Material, Neumann, ParameterError, Problem
from methods.fem_skfem import ConvergenceError, FemSkfem
from methods.schedule import time_steps

pytest.importorskip("skfem")

RNG = np.random.default_rng(0)
DIM_OF = {"interval": 1, "triangle": 2, "quadrilateral": 2, "tetrahedron": 3, "hexahedron": 3}


run = partial(run_solver, FemSkfem)  # every run here is fem-skfem's: run(problem, resolution, **params)


def l2_error(r: Run, exact, t: float) -> float:
    """Exact-by-quadrature L2 norm of u_h - u on the run's mesh (8th-order rule)."""
    import skfem

    basis = skfem.Basis(r.solver.mesh, r.solver.basis.elem, intorder=8)  # same DOF numbering
    uh = basis.interpolate(r.solution.at(t))
    x = np.asarray(basis.global_coordinates())
    u = exact(x.reshape(x.shape[0], -1), t).reshape(x.shape[1:])
    return float(np.sqrt(np.sum((np.asarray(uh) - u) ** 2 * basis.dx)))


def polynomial_problem(
    dim: int, q, r, lap_q: float, lap_r: float, grad_q, grad_r, k: float = 2.0, rho_c: float = 3.0, times=(1.0,)
) -> Problem:
    """T = t q(x) + r(x): Dirichlet (time-dependent) on "left", the exact outward flux k dT/dn
    on every other side, and the source s = rho c q - k (t lap q + lap r)."""

    def exact(x, t):
        return t * q(x) + r(x)

    def flux(axis: int, sign: float):
        return lambda x, t: sign * k * (t * grad_q(x)[axis] + grad_r(x)[axis])

    box = Box((0.0,) * dim, (1.0,) * dim)
    boundary = {"left": Dirichlet(exact)}
    for side in box.sides[1:]:
        axis, upper = box.side_axis(side)
        boundary[side] = Neumann(flux(axis, 1.0 if upper else -1.0))
    return Problem(
        "poly",
        box,
        Material(k, rho_c),
        boundary,
        initial=lambda x, t: exact(x, 0.0),
        output_times=times,
        source=lambda x, t: rho_c * q(x) - k * (t * lap_q + lap_r),
        exact=exact,
    )


def linear_field(dim: int):
    a = np.array([0.7, -1.3, 0.4][:dim])
    return (lambda x: 1.0 + a @ x[:dim]), 0.0, (lambda x: np.broadcast_to(a[:, None], (dim, x.shape[1])))


def quadratic_field(dim: int):
    """1 + a.x + sum b_d x_d^2 + c x_0 x_last."""
    a, b, c = np.array([0.7, -1.3, 0.4][:dim]), np.array([1.1, -0.6, 0.8][:dim]), 0.9 if dim > 1 else 0.0

    def f(x):
        return 1.0 + a @ x + b @ x**2 + c * x[0] * x[-1]

    def grad(x):
        g = a[:, None] + 2 * b[:, None] * x
        g[0] += c * x[-1]
        g[-1] += c * x[0]
        return g

    return f, float(2 * b.sum()), grad


# -- exactness ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cell, degree, resolution",
    [
        ("interval", 1, 6),
        ("interval", 2, 4),
        ("triangle", 1, 5),
        ("triangle", 2, 4),
        ("quadrilateral", 1, 5),
        ("quadrilateral", 2, 4),
        ("tetrahedron", 1, 3),
        ("tetrahedron", 2, 3),
        ("hexahedron", 1, 3),
        ("hexahedron", 2, 3),
    ],
)
def test_steady_polynomial_reproduced(cell, degree, resolution):
    # P1 contains the linear, P2 the quadratic steady solution; Neumann sides carry its exact flux.
    dim = DIM_OF[cell]
    f, lap, grad = (linear_field if degree == 1 else quadratic_field)(dim)
    zero = lambda x: np.zeros(x.shape[1])  # noqa: E731
    problem = polynomial_problem(
        dim, zero, f, 0.0, lap, lambda x: np.zeros((dim, x.shape[1])), grad, times=(1e6, 2e6)
    ).with_(initial=0.0)
    sol = run(problem, resolution, degree=degree, cell=cell, dt=1e6).solution
    # backward Euler with dt = 1e6 damps the start-up transient by ~1e-6 per step: round-off remains
    assert np.abs(sol.at(2e6) - f(sol.points)).max() < 1e-10
    x = RNG.random((dim, 50))
    # the FE interpolator reproduces the polynomial between the nodes too
    assert np.abs(sol.evaluate(x, 2e6) - f(x)).max() < 1e-10
    assert sol.counters["steps"] == 2 and sol.counters["dofs"] == sol.points.shape[1]


@pytest.mark.parametrize("cell", ["interval", "triangle", "quadrilateral"])
@pytest.mark.parametrize("theta", [1.0, 0.5])
def test_transient_polynomial_with_time_dependent_data(cell, theta):
    # T = t q(x) + r(x) is linear in t and quadratic in x: P2 with any theta scheme is exact,
    # so this checks time-dependent Dirichlet values, theta-weighted flux and source, and the
    # shortened steps that land on the output times.
    dim = DIM_OF[cell]
    q, lap_q, grad_q = quadratic_field(dim)
    r, lap_r, grad_r = linear_field(dim)
    problem = polynomial_problem(dim, q, r, lap_q, lap_r, grad_q, grad_r, times=(0.013, 0.05))
    sol = run(problem, 4, degree=2, cell=cell, theta=theta, dt=0.01).solution
    for t in (0.013, 0.05):
        # exact up to round-off of the solves
        assert np.abs(sol.at(t) - problem.exact(sol.points, t)).max() < 1e-10
    # 0.013 = 0.01 + 0.003, 0.037 = 3 x 0.01 + 0.007: six steps, three step sizes factorised
    assert sol.counters["steps"] == 6
    assert sol.counters["factorizations"] == 3


def test_neumann_flux_case_of_the_issue():
    # T = x^2/2 + t, rho c = k = 1: T_t = 1 = T_xx, T(0) = t, outward flux at x = 1 is 1; P2 is exact.
    exact = lambda x, t: x[0] ** 2 / 2 + t  # noqa: E731
    problem = Problem(
        "neumann",
        Box((0.0,), (1.0,)),
        Material(1.0, 1.0),
        {"left": Dirichlet(lambda x, t: np.full(x.shape[1], t)), "right": Neumann(1.0)},
        initial=lambda x, t: exact(x, 0.0),
        output_times=(0.1, 0.25),
        exact=exact,
    )
    sol = run(problem, 5, degree=2, dt=0.03).solution
    # exact up to round-off
    assert np.abs(sol.at(0.25) - exact(sol.points, 0.25)).max() < 1e-12
    # P1 cannot hold x^2/2, so the same run with P1 must show a visible error (the test can fail)
    sol1 = run(problem, 5, degree=1, dt=0.03).solution
    assert np.abs(sol1.evaluate(np.array([[0.375]]), 0.25) - exact(np.array([[0.375]]), 0.25)).max() > 1e-4


# -- convergence orders --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cell, degree, resolutions, dt",
    [
        ("interval", 1, (9, 17, 33), 1e-4),
        ("interval", 2, (5, 9, 17), 1e-4),
        ("triangle", 1, (5, 9, 17), 2.5e-4),
        ("triangle", 2, (5, 9, 17), 2.5e-4),
        ("quadrilateral", 1, (5, 9, 17), 2.5e-4),
        ("quadrilateral", 2, (5, 9, 17), 2.5e-4),
    ],
)
def test_spatial_order_in_l2(cell, degree, resolutions, dt):
    # Crank-Nicolson with a small dt makes the time error negligible: the L2 error is the
    # spatial error and must fall as h^(degree + 1).
    dim, t = DIM_OF[cell], 0.05
    problem = sine_problem(dim, t)
    errors = [l2_error(run(problem, n, degree=degree, cell=cell, theta=0.5, dt=dt), problem.exact, t) for n in resolutions]
    orders = observed_order([problem.domain.spacing(n) for n in resolutions], errors).pairwise
    # asymptotic rates on halved meshes; 0.15 allows the pre-asymptotic drift of coarse meshes
    assert abs(orders[-1] - (degree + 1)) < 0.15, (errors, orders)
    assert FemSkfem().expected_order(problem, {"degree": degree}) == degree + 1


@pytest.mark.parametrize("theta, order", [(1.0, 1.0), (0.5, 2.0)])
def test_time_order(theta, order):
    # P2 on 201 nodes: the spatial L2 error (~1e-10) is far below the time error of these steps.
    problem = sine_problem(1, 0.1)
    dts = (0.02, 0.01, 0.005)
    errors = [l2_error(run(problem, 101, degree=2, theta=theta, dt=dt), problem.exact, 0.1) for dt in dts]
    orders = observed_order(dts, errors).pairwise
    # first-order BE / second-order CN; 0.1 covers the O(dt) correction to the leading term
    assert abs(orders[-1] - order) < 0.1, (errors, orders)


# -- nonlinear conductivity -------------------------------------------------------------------------
def nonlinear_problem(times=(20.0,)) -> Problem:
    # k = 1 + T, T(0) = 0, T(1) = 1: steady T + T^2/2 = 1.5 x, T = sqrt(1 + 3x) - 1
    return Problem(
        "nl",
        Box((0.0,), (1.0,)),
        Material(lambda T: 1.0 + T, 1.0, lambda T: np.ones_like(T)),
        {"left": Dirichlet(0.0), "right": Dirichlet(1.0)},
        initial=0.0,
        output_times=times,
    )


def steady_nonlinear(x):
    return np.sqrt(1.0 + 3.0 * x[0]) - 1.0


def test_nonlinear_steady_newton_and_picard():
    problem = nonlinear_problem()
    x = np.linspace(0, 1, 401)[None]
    newton = run(problem, 41, degree=2, dt=2.0).solution
    # P2 on h = 1/40 resolves sqrt(1 + 3x) to ~1e-6; the steady state is reached after 10 BE steps of dt = 2
    assert np.abs(newton.evaluate(x, 20.0) - steady_nonlinear(x)).max() < 1e-5
    picard = run(problem, 41, degree=2, dt=2.0, nonlinear_solver="picard").solution
    # both iterate the same discrete equations to 1e-10
    assert np.abs(picard.at(20.0) - newton.at(20.0)).max() < 1e-8
    # Newton converges quadratically, Picard linearly: Newton needs fewer iterations
    assert newton.counters["nonlinear_iterations"] < picard.counters["nonlinear_iterations"]


def test_newton_converges_in_few_iterations():
    # small steps from a good initial guess: quadratic convergence reaches 1e-10 in a few iterations
    sol = run(nonlinear_problem(times=(0.02, 0.05)), 21, degree=2, dt=1e-3, theta=0.5).solution
    per_step = sol.counters["nonlinear_iterations"] / sol.counters["steps"]
    assert sol.counters["steps"] == 50
    assert 1.0 <= per_step <= 4.0


def test_nonlinear_path_matches_linear_path():
    # a callable but constant k goes through the nonlinear assembly (quadrature operators);
    # it must give the linear solver's answer (asm matrices), source and fluxes included.
    dim = 2
    q, lap_q, grad_q = quadratic_field(dim)
    r, lap_r, grad_r = linear_field(dim)
    linear = polynomial_problem(dim, q, r, lap_q, lap_r, grad_q, grad_r, k=2.0, times=(0.05,))
    as_callable = linear.with_(material=Material(lambda T: 2.0 + 0.0 * T, 3.0))
    a = run(linear, 5, degree=1, cell="triangle", theta=0.5, dt=0.01).solution
    b = run(as_callable, 5, degree=1, cell="triangle", theta=0.5, dt=0.01).solution
    # same discrete equations; the Newton tolerance is 1e-10
    assert np.abs(a.at(0.05) - b.at(0.05)).max() < 1e-9
    # and P1 is not exact here, so the comparison is not trivially between two exact fields
    assert np.abs(a.at(0.05) - linear.exact(a.points, 0.05)).max() > 1e-5


@pytest.mark.parametrize("cell, degree", [("interval", 1), ("triangle", 2), ("quadrilateral", 2)])
def test_element_assembly_on_the_pattern_matches_the_triple_products(cell, degree):
    # K(T), C(T) and the Jacobian's free block from ElementForms (element matrices summed onto the
    # fixed pattern) against the sparse products G^T W G of the quadrature operators, at random k_q
    import scipy.sparse as sp
    import skfem

    from methods.fem_skfem import Block, Pattern, lagrange_element, quadrature_operators, structured_mesh

    box = Box((0.0,) * DIM_OF[cell], (1.0,) * DIM_OF[cell])
    basis = skfem.Basis(structured_mesh(box, 5, cell), lagrange_element(cell, degree), intorder=2 * degree)
    pattern = Pattern.of(basis.element_dofs, basis.N)
    ops = quadrature_operators(basis, pattern=pattern)
    elements = ops.elements
    kq, dkq, T = RNG.uniform(0.5, 2.0, ops.weights.size), RNG.normal(size=ops.weights.size), RNG.normal(size=basis.N)
    W = sp.diags(ops.weights * kq)
    K = sum(G.T @ W @ G for G in ops.grad)
    C = sum(G.T @ sp.diags(ops.weights * dkq * (G @ T)) @ ops.value for G in ops.grad)
    M = ops.value.T @ sp.diags(ops.weights) @ ops.value
    J = M / 0.1 + 0.5 * (K + C)
    free = np.arange(1, basis.N - 1)
    block = Block.of(pattern, free)
    J_entries = elements.weighted_mass(np.ones_like(kq)) / 0.1 + 0.5 * (
        elements.conduction(kq) + ops.conduction_derivative_entries(dkq, T))
    block.matrix.data = block.values(J_entries)
    # the same sums of products of O(1) numbers in another order: round-off, a few ulps of the largest entry
    tol = 1e-13 * abs(J).max()
    assert abs(pattern.matrix(elements.conduction(kq)) - K).max() < tol
    assert abs(ops.conduction_derivative(dkq, T) - C).max() < tol
    assert abs(block.matrix - J.tocsr()[free][:, free]).max() < tol
    # the pattern holds every pair of DOFs of an element, so each product's entries lie on it
    assert pattern.nnz >= K.nnz and np.array_equal(pattern.matrix(pattern.entries(K)).toarray(), K.toarray())


def test_nonconvergence_is_a_clear_error():
    with pytest.raises(ConvergenceError, match="did not converge in 2 iterations"):
        run(nonlinear_problem(), 11, degree=1, dt=1.0, nonlinear_solver="picard", max_iterations=2)


# -- steps, supports, parameters ----------------------------------------------------------------------
def test_time_steps_land_on_output_times():
    steps = list(time_steps((0.1, 0.25), 0.03))
    t = [s[0] for s in steps]
    # 0.1 = 3 x 0.03 + 0.01, 0.15 = 5 x 0.03 (a rounding-level remainder must not add a step)
    assert len(steps) == 4 + 5
    assert t[3] == 0.1 and t[-1] == 0.25
    assert steps[3][1] == pytest.approx(0.01) and steps[-1][1] == 0.03
    assert [s[2] for s in steps if s[2] is not None] == [0, 1]


def test_supports_and_parameters():
    one_d = sine_problem(1, 0.1)
    solver = FemSkfem()
    assert solver.supports(one_d) == (True, None)
    solver.bind({"cell": "triangle"})
    ok, reason = solver.supports(one_d)
    assert not ok and "triangle" in reason and "1D" in reason
    with pytest.raises(ParameterError, match="triangle"):
        FemSkfem().setup(one_d, 5, cell="triangle")
    with pytest.raises(ParameterError, match="degree=3"):
        FemSkfem().setup(one_d, 5, degree=3)
    with pytest.raises(ParameterError, match="theta=2"):
        FemSkfem().setup(one_d, 5, theta=2)
    with pytest.raises(ParameterError, match="dt=-1"):
        FemSkfem.resolve({"dt": -1})
    with pytest.raises(ParameterError, match="nonlinear_solver='bfgs'"):
        FemSkfem.resolve({"nonlinear_solver": "bfgs"})
    assert FemSkfem.resolve({"cell": None})["cell"] == "auto"


def test_registered():
    from comparison import get_solver

    assert get_solver("fem-skfem") is FemSkfem


def test_initial_jump_against_series():
    # T0 = 0 but T(0) = 1: the initial state is the initial field, each step imposes the
    # boundary value. Backward Euler then converges at first order to the Fourier series.
    def exact(x, t):
        n = np.arange(1, 400)[:, None]
        return 1 - x[0] - np.sum(2 / (n * np.pi) * np.sin(n * np.pi * x[0]) * np.exp(-((n * np.pi) ** 2) * t), axis=0)

    problem = Problem(
        "jump",
        Box((0.0,), (1.0,)),
        Material(),
        {"left": Dirichlet(1.0), "right": Dirichlet(0.0)},
        initial=0.0,
        output_times=(0.1,),
        exact=exact,
    )
    dts = (0.002, 0.001)
    errors = [l2_error(run(problem, 41, degree=2, dt=dt), exact, 0.1) for dt in dts]
    # measured 8.8e-4 at dt = 1e-3 (the BE time error; P2 space error is ~1e-7 here)
    assert errors[-1] < 1e-3
    # first order in time: halving dt halves the error
    assert abs(observed_order(dts, errors).alpha - 1.0) < 0.05


def test_interpolator_and_default_cell():
    problem = sine_problem(2, 0.05)
    r = run(problem, 9, degree=2, dt=5e-3, theta=0.5)
    solver, sol = r.solver, r.solution
    # cell="auto" is quadrilateral in 2D
    assert solver.cell == "quadrilateral" and sol.counters["cells"] == 64
    # the corners carry the Dirichlet zero; a point 1e-13 outside (round-off) is moved onto the boundary
    assert np.abs(sol.evaluate(np.array([[1.0, 1.0 + 1e-13], [0.0, 0.5]]), 0.05)).max() < 1e-14
    x = RNG.random((2, 20))
    # measured 3.4e-4: the P2 space error plus the CN time error of dt = 5e-3, not more
    assert np.abs(sol.evaluate(x, 0.05) - problem.exact(x, 0.05)).max() < 1e-3
    with pytest.raises(ValueError, match="outside the mesh"):
        sol.evaluate(np.array([[1.1], [0.5]]), 0.05)


def test_rannacher_start_up_keeps_crank_nicolson_second_order_after_rough_data():
    # initial -1 against T = 1 on the sides (mixed-2d-dirichlet): without start-up the stiff
    # modes of the jump ring at amplification near -1 and halving dt only halves the error;
    # with it, halving dt divides the error (against an 8x finer dt) by about 4
    from comparison import get_problem

    problem = get_problem("mixed-2d-dirichlet").with_(output_times=(0.02,))

    def centre(dt, startup):
        s = FemSkfem()
        s.setup(problem, 11, theta=0.5, dt=dt, rannacher_steps=startup)
        return float(s.solve().evaluate(np.array([[0.5], [0.5]]), 0.02)[0])

    fine = centre(0.02 / 160, 4)
    e = [abs(centre(0.02 / n, 4) - fine) for n in (10, 20)]
    assert 3.0 < e[0] / e[1] < 5.0  # order 2 in dt, within its pre-asymptotic spread
    rough = [abs(centre(0.02 / n, 0) - fine) for n in (10, 20)]
    assert rough[1] > 3 * e[1]  # no start-up: far less accurate at the same dt
