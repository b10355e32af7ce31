"""The registered particle solvers on the paper's cases (quick forms where the full run is slow)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse
from support import observed_order, run

from comparison import Box, Dirichlet, Material, Neumann, ParameterError, Problem, get_problem, get_solver

PARTICLE_SOLVERS = ("fo-ssph", "sph", "sph-brookshaw", "cspm", "msph")

# Table 1 of [J11] (spec 4.1): FO-SSPH, irregular gamma = 0.5, |error| at x = 0.5
TABLE1_T = (0.02, 0.05, 0.1, 0.5)
TABLE1 = {
    21: (0.00488063, 0.00141239, 0.00087740, 0.00017878),
    41: (0.00139862, 0.00022943, 0.00032239, 0.00003967),
    81: (0.00044263, 0.00002418, 0.00014297, 0.00001415),
    121: (0.00026292, 0.00000732, 0.00007688, 0.00001022),
}
# Table 2 of [J11]: FO-SSPH plate centre
TABLE2 = {0.05: 80.69, 0.1: 154.93, 0.5: 199.96}


def cube_problem() -> Problem:
    import cases.cube  # noqa: F401  (registers cube-3d; not yet in cases.MODULES)

    return get_problem("cube-3d")


def error_at(sol, problem: Problem, point: tuple[float, ...], t: float) -> float:
    x = np.asarray(point, dtype=float)[:, None]
    return float(abs(sol.evaluate(x, t)[0] - problem.exact(x, t)[0]))


#: The paper's explicit step (spec 2.4 [A]); the solvers' default is "auto" (a stable step).
PAPER_DT = 1e-5


def test_registered_with_parameters() -> None:
    for name in PARTICLE_SOLVERS:
        cls = get_solver(name)
        assert cls.family == "particle"
        p = cls.resolve({})
        assert p["kernel"] == "cubic" and p["dt"] == "auto" and p["time_integrator"] == "euler"
    assert get_solver("fo-ssph").resolve({})["gradient"] == "kgc"


def test_bad_parameters_are_named() -> None:
    slab = get_problem("slab-1d")
    with pytest.raises(ParameterError, match="'cubic7'"):
        get_solver("fo-ssph")().setup(slab, 21, kernel="cubic7")
    with pytest.raises(ParameterError, match="h_factor"):
        get_solver("fo-ssph")().setup(slab, 21, h_factor=-1.0)
    with pytest.raises(ParameterError, match="exponential"):
        get_solver("fo-ssph")().setup(get_problem("nonlinear-1d-a"), 21, time_integrator="exponential")
    s = get_solver("fo-ssph")()
    s.setup(slab, 21, dt=0.01)  # limit 5e-3 at N = 21 (spec 2.4)
    with pytest.raises(ParameterError, match="stability limit"):
        s.solve()


def test_slab_regular_fo_ssph_second_order() -> None:
    slab = get_problem("slab-1d").with_(output_times=(0.02,))
    Ns = (21, 41, 81, 121)
    errs = [error_at(run("fo-ssph", slab, N).solution, slab, (0.5,), 0.02) for N in Ns]
    orders = observed_order([slab.domain.spacing(N) for N in Ns], errs).pairwise
    assert min(orders) >= 1.8  # the bar; the wide central difference is second order
    assert errs[-1] < 2e-4  # and the error is small in absolute terms (measured 6e-5)


def test_slab_irregular_fo_ssph_in_the_range_of_table1_and_sph_worse() -> None:
    slab = get_problem("slab-1d").with_(output_times=(0.02, 0.1))
    for N in (21, 41, 81, 121):
        fo, sph = [], []
        for seed in range(6):
            for name, out in (("fo-ssph", fo), ("sph", sph)):
                sol = run(name, slab, N, distribution="irregular", gamma=0.5, seed=seed, dt=PAPER_DT).solution
                i = int(np.argmin(np.abs(sol.points[0] - 0.5)))
                assert sol.points[0, i] == 0.5  # the middle particle is kept fixed
                out.append([abs(sol.at(t)[i] - slab.exact(np.array([[0.5]]), t)[0]) for t in (0.02, 0.1)])
        fo_med, sph_med = np.median(fo, axis=0), np.median(sph, axis=0)
        # the paper's single draw is unknown (spec 7.3); our seed-to-seed scatter at t = 0.02 spans a
        # factor ~3-10, so the median of six seeds must lie within a factor 2.5 of Table 1
        assert 1 / 2.5 < fo_med[0] / TABLE1[N][0] < 2.5, (N, fo_med, TABLE1[N])
        assert 1 / 6 < fo_med[1] / TABLE1[N][2] < 6, (N, fo_med, TABLE1[N])  # t = 0.1: within the seed range
        assert sph_med[1] > 3.0 * fo_med[1], (N, sph_med, fo_med)  # plain SPH visibly worse (measured 6-50x)


def test_plate_centre_matches_table2() -> None:
    """81 x 81, h = 1.1 dx (problem default), explicit Euler, dt = 1e-5: 50 000 steps."""
    plate = get_problem("plate").with_(output_times=(0.05, 0.1, 0.5))
    assert plate.defaults["h_factor"] == 1.1
    sol = run("fo-ssph", plate, 81, dt=PAPER_DT).solution
    assert sol.counters["steps"] == 50_000
    for t, paper in TABLE2.items():
        centre = sol.evaluate(np.array([[0.5], [0.5]]), t)[0]
        assert abs(centre - paper) < 0.15, (t, centre, paper)  # the bar (measured 0.05 / 0.01 / 0.005)


@pytest.mark.parametrize("case", ["mixed-2d-dirichlet", "mixed-2d-neumann"])
def test_mixed_2d_converges(case: str) -> None:
    problem = get_problem(case).with_(output_times=(0.05,))
    Ns = (11, 21, 41)
    errs = [run("fo-ssph", problem, N).max_error for N in Ns]  # at t = 0.05, on the particles and the probes
    orders = observed_order([problem.domain.spacing(N) for N in Ns], errs).pairwise
    assert min(orders) > 1.8, errs  # regular particles: second order (measured 2.0)
    assert errs[-1] < 1e-2


def test_mixed_2d_neumann_top_is_insulated() -> None:
    problem = get_problem("mixed-2d-neumann").with_(output_times=(0.05,))
    sol = run("fo-ssph", problem, 41).solution
    x = np.linspace(0.1, 0.9, 9)
    top = sol.evaluate(np.stack([x, np.ones(9)]), 0.05)
    exact = problem.exact(np.stack([x, np.ones(9)]), 0.05)
    assert np.abs(top - exact).max() < 1e-2  # the Neumann side itself, where the flux was overwritten


@pytest.mark.parametrize("case", ["nonlinear-1d-a", "nonlinear-1d-b", "nonlinear-1d-c"])
def test_nonlinear_steady_state(case: str) -> None:
    problem = get_problem(case).with_(output_times=(2.0,))
    sol = run("fo-ssph", problem, 41, dt=None).solution  # quick form: the stable explicit step, the steady state is the same
    err = np.abs(sol.at(2.0) - problem.info["steady"](sol.points)).max()
    assert err < 2e-3  # the bar (measured 0.6e-3 - 1.5e-3 with dt = 1e-5)


def test_cube_3d_converges_and_every_solver_runs() -> None:
    cube = cube_problem().with_(output_times=(0.02,))
    Ns = (6, 11, 16)
    errs = [run("fo-ssph", cube, N, time_integrator="exponential").max_error for N in Ns]  # exact in time: space only
    orders = observed_order([cube.domain.spacing(N) for N in Ns], errs).pairwise
    assert min(orders) > 1.6, (errs, orders)  # second order, pre-asymptotic at N = 6 (measured 1.9)
    for name in PARTICLE_SOLVERS[1:]:
        err = run(name, cube, 8, dt=None).max_error
        assert np.isfinite(err) and err < 0.6  # runs and stays bounded (solution max 0.55)


@pytest.mark.parametrize("integrator", ["rk4", "theta", "exponential"])
def test_integrators_agree_on_the_slab(integrator: str) -> None:
    slab = get_problem("slab-1d").with_(output_times=(0.05,))
    ref = run("fo-ssph", slab, 41, time_integrator="exponential").solution.at(0.05)
    dt = 1e-4 if integrator != "theta" else 1e-5
    got = run("fo-ssph", slab, 41, time_integrator=integrator, dt=dt, theta=0.5).solution.at(0.05)
    assert np.abs(got - ref).max() < 1e-6  # time error only; the spatial error is 1e-3


def _flux_problem_2d() -> Problem:
    """T = x + 2y: Dirichlet left and bottom, outward fluxes k dT/dn = 1 (right), 2 (top)."""
    k = 2.0
    return Problem(
        name="linear-flux-2d",
        domain=Box((0.0, 0.0), (1.0, 1.0)),
        material=Material(conductivity=k, heat_capacity=1.0),
        boundary={
            "left": Dirichlet(lambda x, t: 2 * x[1]),
            "bottom": Dirichlet(lambda x, t: x[0]),
            "right": Neumann(k * 1.0),
            "top": Neumann(k * 2.0),
        },
        initial=0.0,
        output_times=(60.0,),
        exact=lambda x, t: x[0] + 2 * x[1],
    )


@pytest.mark.parametrize(("name", "params"), [("fo-ssph", {"stabilisation": "consistent"}), ("msph", {})])
def test_neumann_flux_steady_linear_field_is_exact(name: str, params: dict) -> None:
    """The corrected methods reproduce linear fields, so the discrete steady state with the
    fluxes of T = x + 2y (a corner with two Neumann sides included) is that field exactly:
    on irregular particles by solving L u = -c of the assembled system, on regular ones
    by backward Euler to t = 60 (its fixed point is the steady state)."""
    from scipy.sparse.linalg import spsolve

    problem = _flux_problem_2d()
    solver = get_solver(name)(**params)  # fo-ssph's two passes are refused on irregular 2D particles
    solver.setup(problem, 11, distribution="irregular", gamma=0.5, seed=1)
    u = spsolve(solver.system.L.tocsc(), -solver.system.c(0.0))
    exact = problem.exact(solver.ps.x[:, solver.free], 0.0)
    assert np.abs(u - exact).max() < 1e-9  # round-off only (the assembled operators are exact for linears)
    sol = run(name, problem, 11, time_integrator="theta", dt=1.0).solution
    assert np.abs(sol.at(60.0) - problem.exact(sol.points, 60.0)).max() < 1e-9


def test_time_dependent_dirichlet_and_source() -> None:
    """T = x^2 + t solves rho c T_t = k T_xx + s with rho c = 3, k = 1, s = 1, and ramping
    Dirichlet ends: MSPH is exact for quadratics in space and Euler for linear-in-t fields."""
    problem = Problem(
        name="ramp-1d",
        domain=Box((0.0,), (1.0,)),
        material=Material(conductivity=1.0, heat_capacity=3.0),
        boundary={"left": Dirichlet(lambda x, t: t + 0.0 * x[0]), "right": Dirichlet(lambda x, t: 1.0 + t + 0.0 * x[0])},
        initial=lambda x, t: x[0] ** 2,
        source=1.0,
        output_times=(0.01, 0.025),
        exact=lambda x, t: x[0] ** 2 + t,
    )
    sol = run("msph", problem, 15, distribution="irregular", seed=2, dt=1e-4).solution
    for t in problem.output_times:
        assert np.abs(sol.at(t) - problem.exact(sol.points, t)).max() < 1e-10  # round-off only


def test_plate_ssph_weights_variant_is_almost_identical() -> None:
    """Spec 2.2: the SSPH-weight reading of the gradient changes the centre by a few hundredths."""
    plate = get_problem("plate").with_(output_times=(0.05,))
    centre = np.array([[0.5], [0.5]])
    kgc = run("fo-ssph", plate, 81, dt=PAPER_DT).solution.evaluate(centre, 0.05)[0]
    ssph = run("fo-ssph", plate, 81, gradient="ssph", dt=PAPER_DT).solution.evaluate(centre, 0.05)[0]
    assert 1e-4 < abs(ssph - kgc) < 0.05  # different operators, the same answer to a few hundredths (measured 0.013)
    assert abs(ssph - TABLE2[0.05]) < 0.15


@pytest.mark.parametrize("kernel", ["cubic", "quintic", "wendland", "gaussian"])
def test_every_kernel_converges_at_second_order(kernel: str) -> None:
    slab = get_problem("slab-1d").with_(output_times=(0.1,))
    Ns = (21, 41, 81)
    errs = [run("fo-ssph", slab, N, kernel=kernel, h_factor=1.3).max_error for N in Ns]  # at t = 0.1
    orders = observed_order([slab.domain.spacing(N) for N in Ns], errs).pairwise
    assert min(orders) > 1.8, (errs, orders)  # corrected gradient, regular particles: second order (measured 2.06-2.13)
    assert get_solver("fo-ssph")().expected_order(slab, {"kernel": kernel}) == 2.0


@pytest.mark.parametrize("name", ["sph-brookshaw", "cspm", "msph"])
def test_laplacian_form_solvers_with_k_of_T(name: str) -> None:
    """k(T) in the Laplacian forms: k Lap T + k'(T)|grad T|^2 (CSPM, MSPH), harmonic mean (Brookshaw)."""
    problem = get_problem("nonlinear-1d-b").with_(output_times=(2.0,))
    sol = run(name, problem, 41, dt=None).solution
    err = np.abs(sol.at(2.0) - problem.info["steady"](sol.points)).max()
    assert err < 2e-3  # measured 3e-5 - 4e-5 with dt = 1e-5: all three are second order on regular particles


@pytest.mark.parametrize("in_place", [False, True])
def test_the_free_and_fixed_blocks_are_scipys_to_the_last_bit(in_place: bool) -> None:
    """The semi-discrete system's blocks (one compiled pass, optionally over the operator's own
    arrays) hold the entries of scipy's L[free][:, free] and L[free][:, fixed] in the same order:
    the same sums in every product."""
    from methods.particles.solvers import _split_columns

    for name, problem, N in (("fo-ssph", "cube-3d", 7), ("sph-brookshaw", "mixed-2d-neumann", 11)):
        s = get_solver(name)()
        s.setup(get_problem(problem), N)
        L = s.L_unit
        want = (sparse.csr_matrix(L[s.free][:, s.free]), sparse.csr_matrix(L[s.free][:, s.fixed]))
        got = _split_columns(L.copy(), s.free, s.fixed, in_place=in_place)
        for a, b in zip(want, got):
            assert a.shape == b.shape and np.array_equal(a.indptr, b.indptr)
            assert np.array_equal(a.indices, b.indices) and np.array_equal(a.data, b.data)
        assert s.fixed.size and got[1].nnz  # the test has Dirichlet particles to split off


def test_a_linear_split_run_lets_go_of_its_unit_operator_and_builds_it_again_on_demand() -> None:
    s = get_solver("fo-ssph")()
    s.setup(get_problem("plate"), 11)
    assert s._L_unit is None  # the system's operator took its memory
    again = s.L_unit
    assert np.array_equal(s.system.L.toarray(), again[s.free][:, s.free].toarray())
