"""Element-free Galerkin solver ``efg`` (methods/efg/): MLS consistency, patch tests,
convergence, the paper's plate, mixed conditions and k(T)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
import pytest
import scipy.sparse as sp
from support import Run, build, convergence, sine_problem
from support import run as run_solver

from comparison import Box, Dirichlet, Disk, Material, Neumann, ParameterError, Problem, get_problem, get_solver
from methods.efg import CellPattern, EFGSolver, basis_exponents, cell_blocks, gauss_grid, monomials, shape_matrix, weight_function

run = partial(run_solver, EFGSolver)  # run(problem, resolution, **params): construct, set up, solve
built = partial(build, EFGSolver)  # built(problem, resolution, **params): an EFGSolver set up, not solved


def patch_problem(dim: int, field, boundary, times=(0.1,), source=0.0, initial=0.0) -> Problem:
    """The unit box with k = rho c = 1, the given sides' conditions and exact ``field``: patch tests."""
    box = Box((0.0,) * dim, (1.0,) * dim)
    return Problem("patch", box, Material(1.0, 1.0), boundary, initial, times, source=source, exact=field)


def linear_field(x, t):
    x = np.asarray(x, dtype=float)
    return 1.0 + 2.0 * x[0] + (3.0 * x[1] if x.shape[0] > 1 else 0.0)


# -- weight functions and MLS consistency ----------------------------------------------------
@pytest.mark.parametrize("kind", ["cubic", "quartic", "gaussian"])
def test_weight_function_values_and_derivative(kind):
    r = np.linspace(0.01, 0.99, 97)
    w, dw = weight_function(r, kind)
    eps = 1e-6
    fd = (weight_function(r + eps, kind)[0] - weight_function(r - eps, kind)[0]) / (2 * eps)
    assert np.max(np.abs(dw - fd)) < 1e-7  # central difference error ~ eps^2 w''' ~ 1e-11, round-off 1e-10
    assert abs(weight_function(np.array([1.0]), kind)[0][0]) < 1e-14  # w vanishes on the support's edge
    assert weight_function(np.array([1.2]), kind)[0][0] == 0.0  # and outside it
    assert np.all(np.diff(w) < 0)  # decreasing in r


def test_cubic_spline_is_the_spec_formula():
    w, _ = weight_function(np.array([0.0, 0.25, 0.5, 0.75]), "cubic")
    expected = [2 / 3, 2 / 3 - 4 / 16 + 4 / 64, 1 / 6, 4 / 3 - 3 + 4 * 0.5625 - 4 / 3 * 0.421875]
    assert np.allclose(w, expected, rtol=0, atol=1e-15)  # both branches, and continuity at r = 1/2 (1/6)


def consistency_errors(solver: EFGSolver) -> tuple[float, float]:
    """max |sum_I phi_I p(x_I) - p(x)| and the same for the gradients, at the Gauss points."""
    exps = basis_exponents(solver.dim, solver.params["basis"])
    xq, _, idx, valid, phi, dphi = solver.quadrature()
    P = monomials(solver.nodes.T, exps)[idx] * valid[..., None]  # (n, K, m)
    x = xq.T
    err = np.abs(np.einsum("nk,nkm->nm", phi, P) - monomials(x, exps)).max()
    gerr = 0.0
    for k in range(solver.dim):
        lowered = exps.copy()
        lowered[:, k] = np.maximum(exps[:, k] - 1, 0)
        dp = exps[:, k] * monomials(x, lowered)
        gerr = max(gerr, np.abs(np.einsum("nk,nkm->nm", dphi[k], P) - dp).max())
    return err, gerr


@pytest.mark.parametrize("distribution", ["regular", "irregular"])
@pytest.mark.parametrize("basis", ["linear", "quadratic"])
@pytest.mark.parametrize("dim", [1, 2])
def test_partition_of_unity_and_reproduction(dim, basis, distribution):
    s = built(sine_problem(dim), 11, basis=basis, distribution=distribution)  # the problem gives the box only
    _, _, _, _, phi, dphi = s.quadrature()
    pou = np.abs(phi.sum(axis=1) - 1).max()
    gpou = np.abs(dphi.sum(axis=2)).max()
    err, gerr = consistency_errors(s)
    assert pou < 1e-12 and gpou < 1e-12  # MLS partition of unity: exact up to round-off
    assert err < 1e-12 and gerr < 1e-12  # reproduces its basis (and its gradients) exactly


@pytest.mark.parametrize("support", ["rectangular", "circular"])
@pytest.mark.parametrize("weight", ["cubic", "quartic", "gaussian"])
def test_gradients_match_finite_differences(weight, support):
    s = built(sine_problem(2), 6, weight=weight, support=support, distribution="irregular")
    x = np.random.default_rng(3).uniform(0.02, 0.98, (2, 40))
    idx, valid, _, dphi = s.shape(x)
    eps = 1e-6
    for k in range(2):
        e = np.zeros((2, 1))
        e[k] = eps
        plus = shape_matrix(*s.shape(x + e, gradient=False)[:3], s.n).toarray()
        minus = shape_matrix(*s.shape(x - e, gradient=False)[:3], s.n).toarray()
        exact = shape_matrix(idx, valid, dphi[k], s.n).toarray()
        assert np.abs((plus - minus) / (2 * eps) - exact).max() < 1e-5  # O(eps^2 phi''') and round-off/eps
    err, gerr = consistency_errors(s)
    assert err < 1e-12 and gerr < 1e-12  # every weight and support shape keeps linear consistency


# -- patch tests ----------------------------------------------------------------------------
PATCH_BOUNDARIES = {
    "dirichlet": {s: Dirichlet(linear_field) for s in ("left", "right", "bottom", "top")},
    "mixed": {"left": Dirichlet(linear_field), "right": Dirichlet(linear_field), "bottom": Neumann(-3.0), "top": Neumann(3.0)},
}


@pytest.mark.parametrize("support", ["rectangular", "circular"])
@pytest.mark.parametrize("case", ["dirichlet", "mixed"])
def test_patch_test_steady_linear_field(case, support):
    s = built(patch_problem(2, linear_field, PATCH_BOUNDARIES[case]), 11, support=support, distribution="irregular")
    a = s.steady()
    x = np.random.default_rng(0).uniform(0, 1, (2, 300))
    assert np.abs(s.Phi_nodes @ a - linear_field(s.nodes, 0)).max() < 1e-10  # linear fields are in the space
    assert np.abs(s.interpolate(x, a) - linear_field(x, 0)).max() < 1e-10  # and VCI makes the test exact


def test_patch_test_1d():
    s = built(patch_problem(1, linear_field, {"left": Dirichlet(linear_field), "right": Neumann(2.0)}), 9)
    a = s.steady()
    assert np.abs(s.Phi_nodes @ a - linear_field(s.nodes, 0)).max() < 1e-10  # exact, as in 2D


@pytest.mark.parametrize("theta", [1.0, 0.5])
def test_transient_patch_test_time_dependent_dirichlet(theta):
    # T = 1 + 2x + 3y + t solves T_t = lap T + 1; linear in t, so the theta-scheme is exact too
    def field(x, t):
        return linear_field(x, t) + t

    prob = patch_problem(2, field, {s: Dirichlet(field) for s in ("left", "right", "bottom", "top")},
                         times=(0.05, 0.125), source=1.0, initial=field)
    sol = run(prob, 9, dt=0.02, theta=theta).solution
    for t in prob.output_times:
        assert np.abs(sol.at(t) - field(sol.points, t)).max() < 1e-10  # exact in space and in time
    assert sol.steps == 3 + 4  # 0.05 = 2 x 0.02 + 0.01, then 0.075 = 3 x 0.02 + 0.015: shortened last steps


def test_plain_gauss_patch_error_is_quadrature_error():
    """Without VCI the patch test fails at the quadrature error, which falls with quad_order."""
    prob = patch_problem(2, linear_field, PATCH_BOUNDARIES["dirichlet"])
    errors = []
    for order in (4, 8):
        s = built(prob, 11, integration="gauss", quad_order=order)
        errors.append(np.abs(s.Phi_nodes @ s.steady() - linear_field(s.nodes, 0)).max())
    assert errors[1] < errors[0] / 100  # Gauss error of rational MLS integrands: ~3e-5 -> ~5e-9


def test_penalty_error_falls_with_the_penalty():
    prob = patch_problem(2, linear_field, PATCH_BOUNDARIES["dirichlet"])
    errors = []
    for penalty in (1e4, 1e7):
        s = built(prob, 11, bc="penalty", penalty=penalty)
        errors.append(np.abs(s.Phi_nodes @ s.steady() - linear_field(s.nodes, 0)).max())
    assert errors[1] < errors[0] / 100  # penalty is consistent only to O(1/beta)
    assert errors[1] < 1e-5  # beta = 1e7 max|K_ij|


def test_node_collocated_multipliers_satisfy_the_nodal_values():
    prob = patch_problem(2, linear_field, PATCH_BOUNDARIES["dirichlet"])
    s = built(prob, 11, multipliers="nodes")
    a = s.steady()
    mask, g = prob.dirichlet(s.nodes, 0.0)
    assert np.abs((s.Phi_nodes @ a)[mask] - g[mask]).max() < 1e-12  # u^h(x_b) = g(x_b) is imposed exactly


# -- convergence ------------------------------------------------------------------------------
def l2_error(problem: Problem) -> Callable[[Run], float]:
    """The L2 norm of the error at the last output time by 6-point Gauss on 40^dim cells of the unit
    box (an ``error`` for ``support.convergence``)."""
    xe, we = gauss_grid([np.linspace(0, 1, 41)] * problem.dim, 6)
    t = problem.output_times[-1]
    return lambda r: float(np.sqrt(np.sum(we * (r.solution.evaluate(xe, t) - problem.exact(xe, t)) ** 2)))


def l2_order(dim: int, resolutions: list[int], **params) -> tuple[float, list[float]]:
    """The least-squares L2 order (``observed_order``, by ``convergence``) of Crank-Nicolson EFG on the sine mode at
    t = 0.05, and the errors."""
    problem = sine_problem(dim, t_end=0.05)
    fit, errors = convergence(EFGSolver, problem, resolutions, error=l2_error(problem), theta=0.5, **params)
    return fit.alpha, errors


@pytest.mark.parametrize("distribution", ["regular", "irregular"])
def test_l2_order_linear_basis_1d(distribution):
    order, _ = l2_order(1, [21, 41, 81], dt=1e-5, distribution=distribution)
    assert order >= 1.8  # linear MLS: O(h^2) in L2 (regular nodes superconverge, ~3.5)


def test_l2_order_quadratic_basis_1d():
    order, _ = l2_order(1, [11, 21, 41], dt=1e-5, basis="quadratic")
    assert order >= 2.8  # quadratic MLS: O(h^3) in L2


def test_l2_order_linear_basis_2d():
    order, errors = l2_order(2, [9, 17], dt=1e-3)
    assert order >= 1.8  # linear MLS: O(h^2) in L2; CN time error at dt=1e-3 (~1e-6) is below both errors
    assert errors[-1] < 1e-4


# -- the paper's cases ------------------------------------------------------------------------
def test_plate_centre_quick_form():
    """Quick form of the 81 x 81, dt = 1e-5 check (benchmarks/bench_efg.py runs the full one)."""
    centre = np.array([[0.5], [0.5]])
    prob = get_problem("plate")
    sol = run(prob.with_(output_times=(0.05,)), 41, dt=1e-5).solution
    assert abs(sol.evaluate(centre, 0.05)[0] - 80.70696) < 0.1  # issue 5: within 0.1 C of the exact centre
    sol = run(prob.with_(output_times=(0.5,)), 41, dt=1e-3).solution
    assert abs(sol.evaluate(centre, 0.5)[0] - 199.98323) < 0.1  # near steady: BE's error has decayed


# regular nodes: 8e-4 C measured at 21 x 21; irregular (gamma = 0.5): 2e-3 to 1.6e-2 C at 41 x 41, seeds 0-2
@pytest.mark.parametrize("distribution, resolution, tol", [("regular", 21, 0.01), ("irregular", 41, 0.05)])
def test_plate_steady_state_and_well_posed_constraints(distribution, resolution, tol):
    s = built(get_problem("plate"), resolution, distribution=distribution)
    a = s.steady(10.0)
    assert abs(s.interpolate(np.array([[0.5], [0.5]]), a)[0] - 200.0) < tol  # eq (25): 200 C at the centre
    smallest = np.linalg.svd(s.C.toarray(), compute_uv=False).min()
    assert smallest > 0.05  # corner hats merged: ~0.1 (two hats per corner gave 2e-4 and max|a| ~ 1e5)
    assert np.abs(a).max() < 1000  # parameters stay of the size of the data (overshoot near the hot corners)


def test_values_are_the_mls_field_at_the_nodes():
    sol = run(sine_problem(2, t_end=0.02), 11, dt=1e-3).solution
    assert np.abs(sol.values[0] - sol.evaluate(sol.points, 0.02)).max() < 1e-12  # values = u^h(x_I)
    assert np.abs(sol.values[0] - sol.coefficients[0]).max() > 1e-3  # MLS does not interpolate: a_I != u^h(x_I)


@pytest.mark.parametrize("bc", ["lagrange", "penalty"])
def test_mixed_dirichlet_and_insulated_side(bc):
    prob = get_problem("mixed-2d-neumann")
    sol = run(prob, 21, dt=1e-4, bc=bc).solution
    for t in prob.output_times:
        # BE at dt = 1e-4 dominates: ~4e-3 at t = 0.01 (steep start), ~7e-4 later
        assert np.abs(sol.at(t) - prob.exact(sol.points, t)).max() < (1e-2 if t < 0.05 else 2e-3)


def test_time_dependent_neumann_flux_1d():
    prob = get_problem("neumann-1d")  # T = exp(-mu^2 t) sin(mu x), outward flux k mu cos(mu) exp(-mu^2 t) at x = 1
    def worst(r: Run) -> float:  # the max error at the nodes over every output time
        return max(np.abs(r.solution.at(t) - prob.exact(r.solution.points, t)).max() for t in prob.output_times)

    fit, errors = convergence(EFGSolver, prob, (21, 41), error=worst, dt=1e-3, theta=0.5)
    assert errors[0] < 3e-5  # measured 1.1e-5: O(h^2) with h = 0.05
    # second order: ratio ~3.8 on the halved h (CN error at dt = 1e-3 is ~1e-8); ratio > 3 is order > log2(3)
    assert fit.alpha > np.log2(3.0), (errors, fit)


@pytest.mark.parametrize("case", ["a", "b", "c"])
def test_nonlinear_conductivity_newton_and_picard(case):
    prob = get_problem(f"nonlinear-1d-{case}").with_(output_times=(0.05, 5.0))
    x = np.array([[0.25, 0.5, 0.75]])
    sols = {}
    for method in ("newton", "picard"):
        sols[method] = run(prob, 41, dt=2e-2, nonlinear_solver=method).solution
    newton, picard = sols["newton"], sols["picard"]
    assert np.abs(newton.evaluate(x, 5.0) - prob.info["steady"](x)).max() < 1e-6  # steady closed form, N = 41
    assert np.abs(newton.values - picard.values).max() < 1e-8  # same discrete problem, tolerance 1e-10
    assert (newton.nonlinear_solver, picard.nonlinear_solver) == ("newton", "picard")
    assert newton.nonlinear_iterations < picard.nonlinear_iterations  # Newton converges faster


def test_assembly_map_equals_the_cell_blocks():
    """``P @ [v_1, v_2]`` of :meth:`CellPattern.assembly_map` is the cell-by-cell assembly of both terms."""
    rng = np.random.default_rng(7)
    n, K, nq, batches = 12, 4, 3, (5, 7)
    # K distinct nodes per cell, about one in five not meeting it
    cells = [(np.argsort(rng.random((nc, n)), axis=1)[:, :K], rng.random((nc, K)) < 0.8) for nc in batches]
    pattern = CellPattern(cells, n)
    # two terms, (left, right) of 2 and of 1 components, each one array per batch
    terms = [tuple([rng.standard_normal((c, nc, nq, K)) for nc in batches] for _ in "LR") for c in (2, 1)]
    values = [[rng.uniform(0.5, 2.0, (nc, nq)) for nc in batches] for _ in terms]
    direct = sum(pattern.assemble([cell_blocks(L, R, v) for L, R, v in zip(left, right, vs)])
                 for (left, right), vs in zip(terms, values))
    mapped = pattern.assembly_map(terms) @ np.concatenate([v.ravel() for vs in values for v in vs])
    assert np.abs(mapped - direct).max() < 1e-13 * np.abs(direct).max()  # the same sums, in another order


@pytest.mark.parametrize("bc", ["lagrange", "penalty"])
@pytest.mark.parametrize("case", ["1d", "disk"])
def test_precomputed_k_of_T_assembly_equals_the_direct_one(case, bc):
    """At random parameters (so random u, grad u at the Gauss points) the maps and the cached system
    pattern give the matrices and the system of the cell-by-cell assembly and of the COO system."""
    if case == "1d":
        prob = get_problem("nonlinear-1d-b")
    else:  # k(x, T) with its exact dk/dT (a central difference would amplify the round-off of u by 1e6)
        material = Material(lambda x, T: 1 + 0.5 * x[0] ** 2 + 0.2 * T**2, 1.0, lambda x, T: 0.4 * T)
        prob = Problem("k(x, T)", Disk(), material, {"boundary": Dirichlet(0.0)}, 1.0, (0.1,))
    s = built(prob, 9, bc=bc)
    assert s._maps is not None  # the maps' path (the disk's saddle point, 111 unknowns, is sparse, the others dense)
    a = np.random.default_rng(1).uniform(0.5, 1.5, s.n)
    s._kmax = 3.0  # the penalty's max|K_ij| (solve() takes it from K(a_0))
    fast = s._conductivity_data(a), *s._tangent(a)
    s._maps, s._batches = None, list(s._cell_batches())  # the blocks of the cells, summed per iteration
    direct = s._conductivity_data(a), *s._tangent(a)
    for f, d in zip(fast, direct):
        assert np.abs(f - d).max() < 1e-12 * np.abs(d).max()  # sums over the cells' Gauss points in another order
    S, factor = s._patterned_system(direct[1])
    S_direct, factor_direct = s._system(s._pattern.matrix(direct[1]))
    S = S if isinstance(S, np.ndarray) else S.toarray()
    assert factor == factor_direct and np.array_equal(S, S_direct.toarray())  # the same entries, summed alike


def test_nonconvergence_is_a_clear_error():
    s = built(get_problem("nonlinear-1d-c").with_(output_times=(0.1,)), 21, dt=0.05, max_iterations=1)
    with pytest.raises(RuntimeError, match="did not converge"):
        s.solve()


# -- interface ---------------------------------------------------------------------------------
def test_registry_parameters_and_support():
    assert get_solver("efg") is EFGSolver
    s = EFGSolver()
    assert s.expected_order(get_problem("plate"), {}) == 2.0
    assert s.expected_order(get_problem("plate"), {"basis": "quadratic"}) == 3.0
    assert s.supports(sine_problem(3))[0] is False
    with pytest.raises(ParameterError, match="weight"):
        built(sine_problem(1), 11, weight="spline")  # a choice: refused at construction
    with pytest.raises(ParameterError, match="d_max"):
        built(sine_problem(1), 11, d_max=0.5)  # a range: refused by setup


# -- the LU ordering ---------------------------------------------------------------------------
def test_nested_dissection_is_a_permutation_with_each_separator_after_its_halves():
    from scipy.spatial import cKDTree

    from methods.efg.ordering import nested_dissection

    xy = np.random.default_rng(3).random((2, 3000))
    pairs = cKDTree(xy.T).query_pairs(0.04, output_type="ndarray")
    G = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(3000, 3000)).tocsr()
    G = G + G.T
    p = nested_dissection(G, xy, leaf=64)
    assert np.array_equal(np.sort(p), np.arange(3000))  # a permutation
    # the last vertices are the top separator: removing them splits the graph into two parts
    position = np.empty(3000, dtype=int)
    position[p] = np.arange(3000)
    low = xy[0] < np.median(xy[0]) if np.ptp(xy[0]) >= np.ptp(xy[1]) else xy[1] < np.median(xy[1])
    rows, cols = G.nonzero()
    top = position >= 3000 - np.count_nonzero(low & np.isin(np.arange(3000), rows[~low[cols]]))
    crossing = (low[rows] != low[cols]) & ~top[rows] & ~top[cols]
    assert not crossing.any()  # no edge joins the two halves past the separator


def test_nested_dissection_fills_less_than_minimum_degree_on_the_plate():
    from methods.efg.ordering import factorize, system_order

    s = built(get_problem("plate"), 81, dt=1e-4)
    s._kmax = float(abs(s.K).max())
    S, _ = s._system(s.M / 1e-4 + s.K)  # the backward-Euler saddle point of bench_efg.py
    nd, mmd = factorize(S, "nested-dissection", system_order(S, s.nodes)), factorize(S, "mmd_ata")
    b = np.random.default_rng(0).random(S.shape[0])
    for lu in (nd, mmd):
        assert np.abs(S @ lu.solve(b) - b).max() < 1e-12 * np.abs(b).max()  # measured 4e-15: stable pivots
    # measured 2.50e6 against 3.16e6 entries (0.79); minimum degree has no 2D fill bound, ND's is n log n
    assert nd.nnz < 0.9 * (mmd.L.nnz + mmd.U.nnz)


@pytest.mark.parametrize("bc", ["lagrange", "penalty"])
def test_orderings_give_the_same_solution(bc):
    prob = get_problem("mixed-2d-neumann").with_(output_times=(0.01, 0.05))
    ref = run(prob, 21, dt=1e-3, bc=bc, ordering="mmd_ata").solution.values
    for ordering in ("nested-dissection", "colamd"):
        values = run(prob, 21, dt=1e-3, bc=bc, ordering=ordering).solution.values
        # the same systems solved, round-off apart: measured 3e-12 (lagrange), 1.5e-10 with the penalty's 1e6
        # (its conditioning times the unit round-off)
        assert np.abs(values - ref).max() < (1e-10 if bc == "lagrange" else 1e-8) * np.abs(ref).max()


def test_the_saddle_point_of_an_operator_without_weights_keeps_its_constraints() -> None:
    """``max |A_ij|`` scales the multipliers' rows; on a matrix without weights (not a valid problem's, whose
    conductivity and capacity are positive) the scale is 1, where the maximum raised on the empty array and an
    all-zero one scaled the constraints to zero."""
    s = built(get_problem("plate"), 11)
    n = s.n
    C = s.C.tocsr()
    for A in (sp.csr_matrix((n, n)), sp.csr_matrix((np.zeros(3), (np.arange(3), np.arange(3))), shape=(n, n))):
        S, scale = s._system(A)
        assert scale == 1.0
        # the constraint block [C, 0] as it was given: the multipliers' rows at scale 1
        assert abs(S.tocsr()[n:, :n] - C).max() == 0.0
    S, scale = s._system(s.K)
    assert scale == abs(s.K).max()  # the largest weight in modulus, as before
