"""The shared time integrators of methods/particles."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import sparse
from scipy.linalg import expm

from comparison import ParameterError
from methods.particles.integrators import (
    METHODS,
    RK4,
    ExplicitEuler,
    Exponential,
    FusedEuler,
    NumbaEuler,
    SemiDiscrete,
    Stepper,
    Theta,
    affine_rows,
    compiled_euler,
    dominant_eigenvalue,
    gershgorin_bounds,
    integrate,
    make_stepper,
    stability_estimate,
    stable_step,
)
from methods.particles.kernels_scipy import FusedStep


def _system(L: sparse.spmatrix, c: np.ndarray) -> SemiDiscrete:
    L = sparse.csr_matrix(L)
    return SemiDiscrete(n=L.shape[0], rhs=lambda t, u: L @ u + c, L=L, affine=c, stability_operator=L)


def _laplacian_1d(n: int) -> sparse.csr_matrix:
    dx = 1.0 / (n + 1)
    return sparse.diags([1.0, -2.0, 1.0], [-1, 0, 1], shape=(n, n), format="csr") / dx**2


def test_euler_lands_exactly_on_output_times() -> None:
    """du/dt = -u, dt = 0.1, outputs 0.15 and 0.3: steps 0.1, 0.05, 0.1, 0.05."""
    s = _system(sparse.csr_matrix([[-1.0]]), np.zeros(1))
    values, rep = integrate(s, np.ones(1), np.array([0.15, 0.3]), "euler", dt=0.1)
    assert values[0, 0] == pytest.approx(0.9 * 0.95, rel=1e-14)  # exact product of the step factors
    assert values[1, 0] == pytest.approx((0.9 * 0.95) ** 2, rel=1e-14)
    assert rep.steps == 4


def test_euler_fused_path_matches_plain_euler_with_affine() -> None:
    L = _laplacian_1d(30)
    c = np.linspace(0.0, 1.0, 30)
    u0 = np.sin(np.linspace(0, 3, 30))
    dt = 1e-4
    values, rep = integrate(_system(L, c), u0, np.array([0.01]), "euler", dt=dt)
    u = u0.copy()
    for _ in range(100):
        u = u + dt * (L @ u + c)
    assert np.abs(values[0] - u).max() < 1e-12 * np.abs(u).max()  # same arithmetic, other order
    assert rep.steps == 100


@pytest.mark.parametrize("dia", [True, False])
def test_fused_step_formats(dia: bool) -> None:
    L = _laplacian_1d(50) if dia else sparse.random(50, 50, density=0.2, random_state=1, format="csr")
    F = FusedStep(L, 1e-3)
    assert F.format == ("dia" if dia else "csr")
    u, b = np.random.default_rng(0).random(50), np.random.default_rng(1).random(50)
    out = np.empty(50)
    F(u, b, out)
    assert np.abs(out - (u + 1e-3 * (L @ u) + b)).max() < 1e-13 * np.abs(out).max()


def test_dominant_eigenvalue_and_stability_limit() -> None:
    L = _laplacian_1d(200)
    lam, how, products = dominant_eigenvalue(L)
    exact = -4.0 * 201**2 * np.sin(200 * np.pi / (2 * 201)) ** 2
    assert how == "lanczos" and 8 <= products <= 40
    # a bound in modulus: the Ritz value widened by its residual, stopped at 3 % of the spread
    assert 1.0 <= lam.real / exact <= 1.05
    assert stable_step("euler", lam) <= -2.0 / exact
    assert stable_step("euler", lam) == pytest.approx(-2.0 / exact, rel=0.05)
    assert stable_step("rk4", lam) == pytest.approx(2.785293563405282 / -exact, rel=0.05)  # RK4 real-axis limit


def _particle_operator(name: str, problem: str, N: int, **params) -> sparse.csr_matrix:
    from comparison import get_problem, get_solver

    solver = get_solver(name)()
    solver.setup(get_problem(problem), N, backend="scipy", **params)
    return solver.system.L


#: (solver, problem, N, parameters): 2D lattice, 2D jitter 0.25 (symmetric and not), 3D lattice
OPERATORS = {
    "brookshaw-2d": ("sph-brookshaw", "plate", 25, {}),
    "brookshaw-2d-jitter": ("sph-brookshaw", "plate", 25, {"distribution": "irregular", "gamma": 0.25}),
    "msph-2d-jitter": ("msph", "plate", 25, {"distribution": "irregular", "gamma": 0.25}),
    "brookshaw-2d-local-volume": ("sph-brookshaw", "plate", 25, {"distribution": "irregular", "gamma": 0.25,
                                                                 "volume": "local"}),
    "fo-ssph-3d": ("fo-ssph", "cube-3d", 9, {}),
}


@pytest.mark.parametrize("case", list(OPERATORS))
def test_stability_estimate_bounds_the_dominant_eigenvalue(case: str) -> None:
    name, problem, N, params = OPERATORS[case]
    L = _particle_operator(name, problem, N, **params)
    ev = np.linalg.eigvals(L.toarray())
    true = ev[np.argmax(np.abs(ev))]
    lam, how, _ = dominant_eigenvalue(L)
    symmetric = abs(L - L.T).max() <= 1e-12 * abs(L).max()
    assert how == ("lanczos" if symmetric else "lanczos-symmetric-part")
    # safe (at least the true modulus) and close: the 3 % margin, the Ritz residual up to 3 % of the spread,
    # a non-symmetric operator's symmetric part up to 1.6 % beyond (measured on 41 x 41 sets): 1.03 * 1.03 * 1.016
    assert 1.0 <= abs(lam) / abs(true) <= 1.078
    assert abs(true.imag) <= 0.05 * abs(true)  # a real estimate fits these (nearly real) spectra


@pytest.mark.parametrize("case", ["brookshaw-2d", "brookshaw-2d-jitter", "msph-2d-jitter", "fo-ssph-3d"])
def test_the_chosen_step_is_stable(case: str) -> None:
    """Explicit Euler at the stability limit itself (not 0.8 of it) does not grow over 3000 steps;
    at 1.15 times the true limit it does within 300 (the test can fail)."""
    name, problem, N, params = OPERATORS[case]
    L = _particle_operator(name, problem, N, **params)
    s = _system(L, np.zeros(L.shape[0]))
    u0 = np.random.default_rng(3).standard_normal(L.shape[0])
    steps = 3000
    _, rep = integrate(s, u0, np.array([1.0]), "euler", dt=1.0, allow_unstable=True)  # only to read dt_stable
    dt = rep.dt_stable
    assert rep.counters["stability_s"] >= 0.0 and rep.counters["eigenvalue_estimate"].startswith("lanczos")
    grown = np.linalg.norm(_plain_euler(L, np.zeros(L.shape[0]), u0, dt, steps)) / np.linalg.norm(u0)
    assert grown <= 1.0 + 1e-9  # every |1 + dt lambda| <= 1 (non-normal transients stay below 1 here)
    ev = np.linalg.eigvals(L.toarray())
    true_limit = float(np.min(-2.0 * ev.real / np.abs(ev) ** 2))
    assert dt <= true_limit  # and within the 5 % of the estimate
    unstable = np.linalg.norm(_plain_euler(L, np.zeros(L.shape[0]), u0, 1.15 * true_limit, 300))
    assert unstable / np.linalg.norm(u0) > 1e3  # |1 + dt lambda| = 1.3 on the dominant mode


@pytest.mark.parametrize("case", list(OPERATORS))
def test_gershgorin_bounds_hold_every_eigenvalue_real_part(case: str) -> None:
    name, problem, N, params = OPERATORS[case]
    L = _particle_operator(name, problem, N, **params)
    ev = np.linalg.eigvals(L.toarray())
    low, high = gershgorin_bounds(L)
    # a theorem, not an estimate: every real part inside, round-off aside
    assert low <= ev.real.min() * (1 + 1e-12) and ev.real.max() <= high + 1e-9 * abs(low)
    assert abs(low) <= 2.5 * np.abs(ev).max()  # and useful: 1.2 to 2.2 times on the plate's operators


@pytest.mark.parametrize("case", ["brookshaw-2d", "brookshaw-2d-jitter", "msph-2d-jitter", "fo-ssph-3d"])
def test_gershgorin_bounds_from_the_kernel_layout_match_the_matrix(case: str) -> None:
    pytest.importorskip("numba")
    name, problem, N, params = OPERATORS[case]
    L = _particle_operator(name, problem, N, **params)
    from methods.particles.kernels_numba import CompiledEuler

    layouts = [CompiledEuler(L), CompiledEuler(L, stencil=False), CompiledEuler(L, dia_fill=0.0)]
    assert layouts[-1].format == "csr"
    for kernel in layouts:  # row segments with shared runs or not (lattice or jittered), CSR
        # the same sums in another order: round-off of the largest entry
        assert np.allclose(kernel.gershgorin(), gershgorin_bounds(L), rtol=1e-12, atol=1e-12 * abs(L).max())


def test_a_given_step_is_checked_by_the_gershgorin_bound_where_it_suffices() -> None:
    L = _particle_operator("sph-brookshaw", "plate", 25)
    low, _ = gershgorin_bounds(L)
    g_limit = stable_step("euler", complex(low))
    s = _system(L, np.zeros(L.shape[0]))
    est = stability_estimate(s, 0.9 * g_limit, "euler")
    assert est.how == "gershgorin" and est.iterations == 0 and est.eigenvalue.real == low
    assert stability_estimate(s, 0.5 * g_limit, "euler") is est  # a smaller step: the same bound suffices
    # a step beyond the bound's limit (and within the true one, 1.23 times as long here): Lanczos decides
    est2 = stability_estimate(s, 1.1 * g_limit, "euler")
    assert est2.how == "lanczos" and est2.seconds >= est.seconds  # the bound's time is counted too
    assert stable_step("euler", est2.eigenvalue) >= 1.1 * g_limit
    assert stability_estimate(s) is est2  # the step unset: the close estimate, already found
    s2 = _system(L, np.zeros(L.shape[0]))
    stability_estimate(s2, 0.9 * g_limit, "euler")
    assert stability_estimate(s2).how == "lanczos"  # the step unset after a bound: found closely now


def test_stability_estimate_is_found_once_per_system_and_timed() -> None:
    s = _system(_laplacian_1d(300), np.zeros(300))
    est = stability_estimate(s)
    assert s.stability is est and est.seconds > 0.0 and est.iterations >= 8
    _, rep = integrate(s, np.ones(300), np.array([1e-3]), "euler")
    assert rep.counters["stability_s"] == est.seconds  # reused, not found again
    assert rep.eigenvalue == est.eigenvalue


@pytest.mark.parametrize("name,N,params,layout", [
    ("sph-brookshaw", 41, {}, "stencil"), ("fo-ssph", 41, {"h_factor": 1.1}, "stencil"),
    ("msph", 41, {"distribution": "irregular", "gamma": 0.25}, "csr"),  # (h = 1.2 dx: too many offsets)
    ("msph", 41, {"distribution": "irregular", "gamma": 0.25, "h_factor": 1.1}, "dia")])
def test_stability_estimate_with_the_compiled_kernel_gives_the_scipy_estimate(name: str, N: int, params: dict,
                                                                             layout: str) -> None:
    """The compiled estimate on the kernel's layout (a non-symmetric operator's symmetric part laid out in
    float32 on row segments, its Lanczos vectors float32 too; in CSR scattered in float64) against scipy's
    float64 products, on lattices and jittered sets."""
    pytest.importorskip("numba")
    L = _particle_operator(name, "plate", N, **params)
    s = _system(L, np.zeros(L.shape[0]))
    assert compiled_euler(s).format == layout
    compiled_euler(s).warm()
    est = stability_estimate(s)
    lam_scipy, how, _ = dominant_eigenvalue(L)
    assert est.how == how == ("lanczos" if name == "sph-brookshaw" else "lanczos-symmetric-part")
    # the same Krylov space, of I + h L instead of L: the Ritz values agree to round-off over h (float64); the
    # symmetric part's weights and vectors rounded to 24 bits (6e-8 each), grown over its 10-15 steps
    rtol = 1e-6 if name != "sph-brookshaw" and layout != "csr" else 1e-8
    assert abs(est.eigenvalue - lam_scipy) <= rtol * abs(lam_scipy)


@pytest.mark.parametrize("case", ["brookshaw-2d", "brookshaw-2d-jitter", "msph-2d-jitter", "fo-ssph-3d"])
def test_lanczos_steps_on_the_kernel_layout_match_the_plain_recurrence(case: str) -> None:
    """The compiled Lanczos steps (unnormalised vectors, two passes a step) on every layout give the
    alpha and beta of the textbook recurrence on the same matrix, I + h L or its symmetric part."""
    pytest.importorskip("numba")
    from methods.particles.integrators import _ProductLanczos, start_weights
    from methods.particles.kernels_numba import CompiledEuler, KernelLanczos

    name, problem, N, params = OPERATORS[case]
    L = _particle_operator(name, problem, N, **params)
    n = L.shape[0]
    h = 1.0 / abs(L).max()
    symmetric = abs(L - L.T).max() <= 1e-12 * abs(L).max()
    M = sparse.identity(n) + h * (L if symmetric else 0.5 * (L + L.T))
    plain = _ProductLanczos(lambda v: M @ v, n, weights=start_weights(L.diagonal(), abs(L).max()))  # the kernel's
    reference = [plain.step() for _ in range(8)]
    layouts = [CompiledEuler(L), CompiledEuler(L, stencil=False, dia_fill=100.0), CompiledEuler(L, dia_fill=0.0)]
    assert {k.format for k in layouts} >= {"dia", "csr"}  # (and "stencil" on the lattices)
    for kernel in layouts:
        steps = KernelLanczos(kernel, h, symmetric_part=not symmetric)
        got = [steps.step() for _ in range(8)]
        # the same recurrence in another order of sums: round-off, grown over 8 steps to ~1e-12; a symmetric
        # part laid out in row segments has float32 weights, h H's rounded by 2^-24 of its row sums (6e-8)
        rtol, atol = (1e-7, 1e-7) if not symmetric and kernel.format != "csr" else (1e-9, 1e-12)
        assert np.allclose([g[:2] for g in got], [r[:2] for r in reference], rtol=rtol, atol=atol)
        # a symmetric M: v_0 . g = 0, to round-off; float32 vectors (on a symmetric part's float32 weights) hold
        # each entry to 2^-24, so the two that make it differ by up to 2^-24 of |v_0| |g| each
        tol = 1e-12 if steps.dtype == np.float64 else 2.0**-23
        assert (steps.dtype == np.float32) == (not symmetric and kernel.format != "csr")
        assert abs(got[1][2]) <= tol * (abs(got[0][0]) + got[0][1])
    if not symmetric:  # on L itself the second step sees the asymmetry (the symmetry test)
        for kernel in layouts:
            steps = KernelLanczos(kernel, h)
            (a0, b0, _), (_, _, orth) = steps.step(), steps.step()
            assert abs(orth) > 1e-6 * (abs(a0) + b0)


@pytest.mark.parametrize("case", ["brookshaw-2d", "brookshaw-2d-jitter", "msph-2d-jitter", "fo-ssph-3d"])
def test_a_sample_of_mirror_weights_tells_a_non_symmetric_layout_apart(case: str) -> None:
    """``CompiledEuler.asymmetric`` on every layout: True for the non-symmetric particle operators
    (the estimate then skips the symmetry test's products), False for the symmetric ones, and True
    when one weight of a symmetric operator, in a row of its own, is moved off its mirror."""
    pytest.importorskip("numba")
    from methods.particles.kernels_numba import CompiledEuler

    name, problem, N, params = OPERATORS[case]
    L = sparse.csr_matrix(_particle_operator(name, problem, N, **params))
    symmetric = abs(L - L.T).max() <= 1e-12 * abs(L).max()
    layouts = [CompiledEuler(L), CompiledEuler(L, stencil=False, dia_fill=100.0), CompiledEuler(L, dia_fill=0.0)]
    assert [k.asymmetric() for k in layouts] == [not symmetric] * 3
    if symmetric:
        i = L.shape[0] // 2
        skew = L.copy()
        skew.data[skew.indptr[i]] += 1e-6 * abs(L).max()  # beyond round-off (1e-13), far within a bound's margin
        for kernel in (CompiledEuler(skew, stencil=False, dia_fill=100.0), CompiledEuler(skew, dia_fill=0.0)):
            assert kernel.asymmetric(rows=L.shape[0])  # every row in the sample: the one changed among them
            assert not kernel.asymmetric(rows=L.shape[0], rtol=1e-5)  # within that tolerance: none found


def _banded(n: int, offsets: list[int], odd_rows: list[int], seed: int) -> sparse.csr_matrix:
    """A non-symmetric banded Toeplitz operator whose ``odd_rows`` have weights of their own."""
    rng = np.random.default_rng(seed)
    w = rng.standard_normal(len(offsets))
    L = sparse.diags([np.full(n - abs(o), x) for o, x in zip(offsets, w)], offsets, format="lil")
    for i in odd_rows:
        for o in offsets:
            if 0 <= i + o < n:
                L[i, i + o] = rng.standard_normal()
    return L.tocsr()


#: operators for the symmetric part's layout: particle lattices (rows near the boundary their own), a jittered set
#: in row segments without shared rows, and banded ones with odd rows inside and offsets reaching past a thread's rows
SYMMETRIC_PART_CASES = {
    "fo-ssph-plate-41": lambda: _particle_operator("fo-ssph", "plate", 41, h_factor=1.1),
    "msph-plate-41": lambda: _particle_operator("msph", "plate", 41, h_factor=1.1),
    "brookshaw-jitter-25": lambda: _particle_operator("sph-brookshaw", "plate", 25, distribution="irregular",
                                                      gamma=0.25),
    "fo-ssph-3d": lambda: _particle_operator("fo-ssph", "cube-3d", 9),
    "banded": lambda: _banded(400, [-7, -3, -1, 0, 1, 2, 5], [*range(10), 200, *range(390, 400)], 1),
    "banded-wide": lambda: _banded(12, [-9, -2, 0, 1, 8], [0, 5, 11], 2),
}


@pytest.mark.parametrize("case", list(SYMMETRIC_PART_CASES))
def test_the_symmetric_part_layout_applies_the_symmetric_part(case: str) -> None:
    """``CompiledEuler.symmetric_part`` (shared rows' patterns symmetrised where every neighbour has the
    pattern, the other rows their own weights) multiplies as ``(L + L^T)/2`` does, on row segments with and
    without shared rows, in float64 and in its default float32; and on a lattice most rows stay shared."""
    pytest.importorskip("numba")
    from methods.particles.kernels_numba import CompiledEuler

    L = SYMMETRIC_PART_CASES[case]()
    n = L.shape[0]
    v = np.random.default_rng(5).standard_normal(n)
    want = 0.5 * (L @ v + L.T @ v)
    row_sums = 0.5 * (abs(L) @ np.abs(v) + abs(L).T @ np.abs(v))  # each row's sum of |H_ij v_j| bounds it
    layouts = [CompiledEuler(L, dia_fill=100.0), CompiledEuler(L, stencil=False, dia_fill=100.0)]
    assert {k.format for k in layouts} <= {"dia", "stencil"}
    for kernel in layouts:
        for dtype, rtol in ((np.float64, 1e-14), (np.float32, 2.0**-24 * 1.01)):
            H = kernel.symmetric_part(dtype=dtype)
            assert H.format == kernel.format and H.coef.dtype == dtype
            got = H.run(v, np.zeros(n), 1.0, 1) - v  # one Euler step of size 1 from v, less v: H v
            # float64: each row summed in another order, round-off of the largest products (a few ulps of
            # |v|); float32: each weight rounded to 24 bits, at most 2^-24 of its row's sum of |H_ij v_j|
            assert np.all(np.abs(got - want) <= rtol * row_sums + 1e-14 * np.abs(v).max() * np.abs(L).max() * 10)
            assert H.groups[-1] == H.seg.shape[0] and np.all(np.diff(H.seg[:, 0]) > 0)  # rows in order, every one
            assert H.seg[:, 1].sum() == n
    if case == "fo-ssph-plate-41":  # the lattice's interior: its pattern symmetrised, shared
        assert layouts[0].format == "stencil" and layouts[0].symmetric_part().shared_rows >= 0.25 * n


def test_the_symmetric_part_is_laid_out_on_row_segments_within_its_memory_limit_and_scattered_in_csr() -> None:
    """Past ``max_bytes`` row segments lay out no symmetric part and their Lanczos steps refuse (the
    estimate then takes scipy's products); a CSR layout lays out none at all: its steps scatter ``L^T p``,
    two products a step, and give the rows of the row segments' steps on ``(L + L^T)/2``."""
    pytest.importorskip("numba")
    from methods.particles.kernels_numba import CompiledEuler, KernelLanczos

    L = _particle_operator("msph", "plate", 25, distribution="irregular", gamma=0.25)
    h = 1.0 / abs(L).max()
    segments, csr = CompiledEuler(L, stencil=False, dia_fill=100.0), CompiledEuler(L, dia_fill=0.0)
    assert (segments.format, csr.format) == ("dia", "csr")
    reference = KernelLanczos(segments, h, symmetric_part=True).run(8)
    assert segments.symmetric_part(max_bytes=1000) is None  # its weights: n x offsets x 4 bytes, far more
    with pytest.raises(ValueError, match="too large"):
        KernelLanczos(segments, h, symmetric_part=True, max_bytes=1000)
    with pytest.raises(ValueError, match="scatter"):
        csr.symmetric_part()
    steps = KernelLanczos(csr, h, symmetric_part=True)
    assert steps.products_per_step == 2
    # the reference's weights rounded to float32 (2^-24 of each), I + h H of norm about 1: its rows within 1e-6
    assert np.allclose(steps.run(8)[:, :2], reference[:, :2], rtol=1e-6, atol=1e-9)


def test_the_start_vector_is_the_same_compiled_or_not(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    import methods.particles.integrators as integrators

    compiled = integrators.start_vector(1000, 3)
    monkeypatch.setattr(integrators, "numba_available", lambda: False)
    plain = integrators.start_vector(1000, 3)
    assert np.array_equal(compiled, plain)  # the same integer hash, the same conversion
    magnitude = np.abs(plain)
    assert magnitude.min() >= 0.5 and magnitude.max() <= 1.0  # no entry near zero (a localised mode is not missed)
    # a balanced random sign times a magnitude uniform on [1/2, 1]: each within 3 sigma of its 1000 samples
    assert abs((plain > 0).mean() - 0.5) < 3 * 0.5 / np.sqrt(1000)
    assert abs(magnitude.mean() - 0.75) < 3 * (0.5 / np.sqrt(12)) / np.sqrt(1000)
    assert abs(magnitude.std() * np.sqrt(12) / 0.5 - 1) < 0.045  # 3 sigma: the standard deviation's own spread, 1.4 %


def test_the_estimate_is_safe_on_a_jittered_set_whose_extreme_mode_lanczos_finds_late() -> None:
    """sph-brookshaw on the plate jittered by 0.25 at 81 x 81: a looser stopping rule (5 % of the spread)
    stops 2 % inside the extreme eigenvalue; the one kept reaches beyond it."""
    from scipy.sparse.linalg import eigsh

    L = _particle_operator("sph-brookshaw", "plate", 81, distribution="irregular", gamma=0.25, h_factor=1.1)
    true = eigsh(L, k=1, which="SA", tol=1e-10, return_eigenvectors=False)[0]  # symmetric: real spectrum
    lam, how, products = dominant_eigenvalue(L)
    assert how == "lanczos" and products > 8
    assert 1.0 <= lam.real / true <= 1.061  # safe; beyond by at most the 3 % margin and a residual of 3 % of the spread


@pytest.mark.parametrize("name, problem, N", [("msph", "convection-slab-1d", 300), ("cspm", "convection-slab-1d", 300),
                                            ("so-ssph", "convection-slab-1d", 300), ("so-ssph", "disk-2d", 31)])
def test_the_step_limit_is_within_the_true_one_where_a_uniform_start_stopped_early(name: str, problem: str,
                                                                                   N: int) -> None:
    """Jittered sets whose extreme mode sits at a few rows of large diagonal (the convective end, close
    neighbours): a uniform Lanczos start stopped with the step limit up to 3.9 % beyond the true one (its
    1 % margin included); the start weighted by the diagonal and the 3 % margin keep it within, by at
    most 9 % (the margin, the stopping rule's residual and the symmetric part's extreme beyond the
    eigenvalues of these non-symmetric operators: 4.7-6.9 % short here)."""
    L = _particle_operator(name, problem, N, distribution="irregular", gamma=0.25)
    ev = np.linalg.eigvals(L.toarray())  # (a few hundred rows: every eigenvalue)
    assert ev.real.max() < 0.0  # a stable operator: a finite limit
    true = min(stable_step("euler", complex(x)) for x in ev)
    lam, _, _ = dominant_eigenvalue(L)
    assert 0.91 * true <= stable_step("euler", lam) <= true


def test_the_step_limit_is_within_the_true_one_for_every_seed_on_the_jittered_disk() -> None:
    """so-ssph on the jittered disk (31 a side, 668 rows): its extreme eigenvalue stands 6 % beyond a
    cluster, and a start small on its rows lets the rule stop before Lanczos sees it. With the start
    uniform in [-1/2, 1/2) seed 13 stopped at the 12th step with the limit 3.57 % too long, beyond the
    margin of then (2 %) and of now (3 %); with no entry of the start near zero every seed of 24 keeps the
    limit within the true one, and within 9 % of it (the margin, the rule's residual, the symmetric part)."""
    from methods.particles.integrators import LANCZOS_MARGIN, _farther, _lanczos, _ProductLanczos, start_weights
    from methods.particles.lanczos import largest_weight

    L = _particle_operator("so-ssph", "disk-2d", 31, distribution="irregular", gamma=0.25)
    ev = np.linalg.eigvals(L.toarray())
    assert ev.real.max() < 0.0
    true = min(stable_step("euler", complex(x)) for x in ev)
    H = (0.5 * (L + L.T)).tocsr()
    weights = start_weights(L.diagonal(), largest_weight(L))  # as dominant_eigenvalue weighs scipy's start
    ratios = []
    for seed in range(24):
        steps = _ProductLanczos(lambda v: H @ v, L.shape[0], seed=seed, weights=weights)
        lo, r_lo, hi, r_hi, _, _ = _lanczos(steps, symmetric_check=False)
        ratios.append(stable_step("euler", _farther(lo - r_lo, hi + r_hi) * (1.0 + LANCZOS_MARGIN)) / true)
    assert 0.91 <= min(ratios) and max(ratios) <= 1.0, ratios


def test_the_estimate_of_a_non_symmetric_operator_is_safe_with_its_margin() -> None:
    """fo-ssph on the plate at 161 x 161: the Ritz value widened by its residual alone lands 0.02 % inside
    the dominant eigenvalue (a step limit that long); the margin puts it beyond."""
    from scipy.sparse.linalg import eigs

    from methods.particles.integrators import LANCZOS_MARGIN

    L = _particle_operator("fo-ssph", "plate", 161, h_factor=1.1)
    ev = eigs(L, k=3, which="LM", tol=1e-10, return_eigenvectors=False)
    true = ev[np.argmax(np.abs(ev))]
    lam, how, _ = dominant_eigenvalue(L)
    assert how == "lanczos-symmetric-part"
    assert 1.0 <= abs(lam) / abs(true) <= 1.0 + 5 * LANCZOS_MARGIN  # safe, and 1.0098 here: close


def test_explicit_dt_above_the_limit_is_refused_unless_allowed() -> None:
    L = _laplacian_1d(50)
    s = _system(L, np.zeros(50))
    limit = 2.0 / (4.0 * 51**2)
    with pytest.raises(ParameterError, match="stability limit"):
        integrate(s, np.ones(50), np.array([0.01]), "euler", dt=1.2 * limit)
    values, _ = integrate(s, np.ones(50), np.array([0.001]), "euler", dt=1.2 * limit, allow_unstable=True)
    assert values.shape == (1, 50)
    _, rep = integrate(s, np.ones(50), np.array([0.01]), "euler", dt=None)
    assert rep.dt <= rep.dt_stable and rep.dt == pytest.approx(0.8 * rep.dt_stable)  # the safety factor


def _exact_linear(L: sparse.spmatrix, c: np.ndarray, u0: np.ndarray, t: float) -> np.ndarray:
    n = L.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = L.toarray()
    aug[:n, n] = c
    return (expm(t * aug) @ np.concatenate([u0, [1.0]]))[:n]


@pytest.mark.parametrize("dense", [True, False])
def test_exponential_is_exact_for_constant_affine(dense: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    if not dense:  # the action expm_multiply, which the cost model does not pick at this size
        monkeypatch.setattr(Exponential, "DENSE_MAX", 0)
    L = _laplacian_1d(40)
    c = np.cos(np.linspace(0, 2, 40))
    u0 = np.linspace(-1, 1, 40)
    times = np.array([0.003, 0.02])
    values, _ = integrate(_system(L, c), u0, times, "exponential")
    for k, t in enumerate(times):
        ref = _exact_linear(L, c, u0, t)
        assert np.abs(values[k] - ref).max() < 1e-9 * np.abs(ref).max()  # expm_multiply's tolerance


def test_exponential_cost_model_and_paths_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """The dense path where it is cheap (the 1D slab's size and steps), the action on a large 2D
    operator, and the two giving the same states with time-dependent data."""
    L1 = _laplacian_1d(80)
    assert Exponential(_system(L1, np.zeros(80)), 0.1).dense_is_cheaper(0.1)  # 1 ms dense against 100 ms
    big = sparse.kronsum(_laplacian_1d(60), _laplacian_1d(60), format="csr")  # 3600 unknowns: beyond DENSE_MAX
    assert not Exponential(_system(big, np.zeros(3600)), 0.1).dense_is_cheaper(0.1)
    n = 30
    L = (_laplacian_1d(n) + sparse.diags([-5.0 * (n + 1), 5.0 * (n + 1)], [-1, 0], shape=(n, n))).tocsr()  # upwind drift
    x = np.linspace(0, 1, n)
    system = SemiDiscrete(n=n, rhs=lambda t, u: L @ u + np.sin(3 * t) * x, L=L,
                          affine=lambda t: np.sin(3 * t) * x, affine_constant=False, stability_operator=L)
    u0, times = np.cos(x), np.array([0.01, 0.05])
    dense, _ = integrate(system, u0, times, "exponential", dt=0.005)
    monkeypatch.setattr(Exponential, "DENSE_MAX", 0)
    action, _ = integrate(system, u0, times, "exponential", dt=0.005)
    assert np.abs(dense - action).max() < 1e-11 * np.abs(action).max()  # two exponentials to round-off (2^-53 each)


@pytest.mark.parametrize("method, order", [("euler", 1.0), ("rk4", 4.0), ("theta", 1.0)])
def test_observed_time_orders(method: str, order: float) -> None:
    L = _laplacian_1d(9)
    c = np.ones(9)
    u0 = np.sin(np.pi * np.linspace(0.1, 0.9, 9))
    t = 0.05
    ref = _exact_linear(L, c, u0, t)
    errs = []
    for dt in (t / 40, t / 80):
        values, _ = integrate(_system(L, c), u0, np.array([t]), method, dt=dt)
        errs.append(np.abs(values[0] - ref).max())
    observed = np.log2(errs[0] / errs[1])
    assert abs(observed - order) < 0.25  # asymptotic range: dt |lambda| <= 0.4


def test_crank_nicolson_is_second_order() -> None:
    L = _laplacian_1d(9)
    c = np.zeros(9)
    u0 = np.sin(np.pi * np.linspace(0.1, 0.9, 9))
    ref = _exact_linear(L, c, u0, 0.05)
    errs = [np.abs(integrate(_system(L, c), u0, np.array([0.05]), "theta", dt=dt, theta=0.5)[0][0] - ref).max()
            for dt in (0.05 / 40, 0.05 / 80)]
    assert abs(np.log2(errs[0] / errs[1]) - 2.0) < 0.25  # second order in dt


def test_implicit_methods_need_a_linear_system() -> None:
    s = SemiDiscrete(n=1, rhs=lambda t, u: -u**3)
    with pytest.raises(ParameterError, match="linear"):
        integrate(s, np.ones(1), np.array([1.0]), "theta", dt=0.1)
    with pytest.raises(ParameterError, match="'leapfrog'"):
        integrate(s, np.ones(1), np.array([1.0]), "leapfrog", dt=0.1)


# -- the numba backend -----------------------------------------------------------------------
def _plain_euler(L: sparse.spmatrix, c: np.ndarray, u: np.ndarray, h: float, steps: int) -> np.ndarray:
    for _ in range(steps):
        u = u + h * (L @ u + c)
    return u


LAYOUTS = {"stencil": {"tile": 48}, "dia": {"stencil": False}, "csr": {"dia_fill": 0.0}}


@pytest.mark.parametrize("layout", list(LAYOUTS))
@pytest.mark.parametrize("steps", [0, 1, 6, 7])  # even and odd: the state alternates between two buffers
def test_compiled_euler_is_the_plain_euler_loop(layout: str, steps: int) -> None:
    kn = pytest.importorskip("methods.particles.kernels_numba")
    L = sparse.csr_matrix(_laplacian_1d(300) + sparse.diags([0.5, 0.25], [-40, 37], shape=(300, 300)))
    c = np.cos(np.arange(300.0))
    u0 = np.random.default_rng(2).random(300)
    E = kn.CompiledEuler(L, block=64, **LAYOUTS[layout])
    assert E.format == layout
    if layout == "stencil":  # rows 1-39, 40-262 and 263-298 are three stencils; rows 0 and 299 their own
        assert E.shared_rows == 298
    ref = _plain_euler(L, c, u0, 1e-6, steps)
    # same products added in the same order from zero (FMA rounding aside): a few ulp per step
    assert np.abs(E.run(u0, c, 1e-6, steps) - ref).max() <= 1e-14 * np.abs(ref).max()
    st = E.stepper(u0)
    st.advance(c, 1e-6, steps)
    st.advance(c, 1e-6, 3)
    ref3 = _plain_euler(L, c, ref, 1e-6, 3)
    assert np.abs(st.value() - ref3).max() <= 1e-14 * np.abs(ref3).max()


@pytest.mark.parametrize("change, merged", [(1e-14, True), (1e-6, False)])
def test_stencil_merges_only_rows_equal_to_round_off(change: float, merged: bool) -> None:
    kn = pytest.importorskip("methods.particles.kernels_numba")
    L = sparse.lil_matrix(_laplacian_1d(200))
    L[120, 121] *= 1.0 + change  # one row in the middle of the run 1-198
    L = sparse.csr_matrix(L)
    E = kn.CompiledEuler(L, min_run=16)
    # merged: one run 1-198; not merged: row 120 stands alone, rows 1-119 and 121-198 are runs
    assert E.shared_rows == (198 if merged else 197)
    c, u0 = np.ones(200), np.random.default_rng(4).random(200)
    ref = _plain_euler(L, c, u0, 1e-6, 5)
    # merged: row 120 is applied as row 119, off by `change` in one weight; else the exact loop
    tol = 1e-14 + (5 * 1e-6 * change * abs(L[120, 121]) if merged else 0.0)
    assert np.abs(E.run(u0, c, 1e-6, 5) - ref).max() <= tol * np.abs(ref).max()


def test_thread_chooser_keeps_the_faster_count_and_retries_the_other() -> None:
    kn = pytest.importorskip("methods.particles.kernels_numba")
    ch = kn.ThreadChooser(threads=2)
    speed = {2: 1e-3, 1: 1e-4}  # two threads ten times slower (a core taken by another process)
    picks = []
    for _ in range(200):
        nt = ch.pick()
        picks.append(nt)
        ch.record(nt, speed[nt])
    assert picks[:2] == [2, 1]  # each count timed once first
    assert ch.best() == 1 and ch.chunk(1) == 100  # 10 ms of steps at 1e-4 s per step
    tries = picks[2:].count(2)
    assert 1 <= tries <= 8  # retried, with the interval doubling while it loses (4, 8, ... 64)


def _solve(problem: str, N: int, backend: str, **params):
    from comparison import get_problem, get_solver

    solver = get_solver("fo-ssph")()
    solver.setup(get_problem(problem).with_(output_times=(0.002, 0.005)), N, backend=backend, **params)
    return solver, solver.solve()


@pytest.mark.parametrize("problem, N", [("plate", 41), ("slab-1d", 101), ("neumann-1d", 51)])
def test_numba_backend_gives_the_scipy_values(problem: str, N: int) -> None:
    pytest.importorskip("numba")
    s_nb, nb = _solve(problem, N, "numba")
    _, sp = _solve(problem, N, "scipy")
    # the 2D lattice: the interior rows of each line share one stencil; in 1D the operator has
    # more diagonals (-2..2) than 1.5 times its non-zeros per row (3), so CSR
    assert nb.counters["backend"] == ("numba-stencil" if problem == "plate" else "numba-csr")
    assert nb.counters["steps"] == sp.counters["steps"]
    scale = np.abs(sp.values).max()
    # scipy steps with I + dt L (other rounding); 500 steps of round-off stay far below 1e-12
    assert np.abs(nb.values - sp.values).max() <= 1e-12 * scale
    assert s_nb.jit_seconds > 0.0  # the kernel was compiled (or loaded) inside setup's jit()


def test_numba_backend_with_a_time_dependent_affine_part() -> None:
    pytest.importorskip("numba")
    L = _laplacian_1d(40)
    rhs_c = lambda t: np.sin(50.0 * t) * np.linspace(0.0, 1.0, 40)  # noqa: E731
    s = SemiDiscrete(n=40, rhs=lambda t, u: L @ u + rhs_c(t), L=L, affine=rhs_c, affine_constant=False,
                     stability_operator=L)
    u0 = np.sin(np.linspace(0, 3, 40))
    times = np.array([0.01055, 0.03])  # not multiples of dt: a short last step in each interval
    nb, rep = integrate(s, u0, times, "euler", dt=1e-4, backend="numba")
    sp, _ = integrate(s, u0, times, "euler", dt=1e-4, backend="scipy")
    assert rep.steps == 301 and rep.counters["backend"].startswith("numba")
    # c(t) at the start of each step on both paths: the same arithmetic
    assert np.abs(nb - sp).max() <= 1e-13 * np.abs(sp).max()


def test_unknown_backend_is_refused() -> None:
    s = _system(_laplacian_1d(5), np.zeros(5))
    with pytest.raises(ParameterError, match="'cuda'"):
        integrate(s, np.ones(5), np.array([0.01]), "euler", dt=1e-4, backend="cuda")


def test_compiled_euler_edge_cases() -> None:
    kn = pytest.importorskip("methods.particles.kernels_numba")
    u, c = np.arange(5.0), np.ones(5)
    # no stored entries: u + h c per step (CSR; the row segments need an offset)
    E = kn.CompiledEuler(sparse.csr_matrix((5, 5)))
    assert E.format == "csr" and np.allclose(E.run(u, c, 0.5, 2), u + 1.0)
    with pytest.raises(ValueError, match="steps=-1"):
        E.run(u, c, 0.5, -1)
    # a row of NaN is never merged with its neighbours' stencil
    L = sparse.lil_matrix(_laplacian_1d(60))
    L[30, 29:32] = np.nan
    E = kn.CompiledEuler(sparse.csr_matrix(L), min_run=4)
    out = E.run(np.ones(60), np.zeros(60), 1e-6, 1)
    assert np.isnan(out[30]) and np.isfinite(np.delete(out, 30)).all()


WARM_CHECK = """
import numba
from scipy import sparse
from methods.particles import kernels_numba as kn
L = sparse.diags([[1.0] * 39, [-2.0] * 40, [1.0] * 39], [-1, 0, 1], format="csr")
for op, kernels in ((kn.CompiledEuler(L), (kn.segment_euler, kn.segment_euler_one_thread)),
                    (kn.CompiledEuler(L, dia_fill=0.0), (kn.csr_euler, kn.csr_euler_one_thread))):
    op.warm()
    print(op.format, numba.get_num_threads(), *[len(k.overloads) for k in kernels])
"""


def test_warm_compiles_the_steps_in_both_thread_forms() -> None:
    """``CompiledEuler.warm`` readies the parallel kernel and its one-thread form, which the thread chooser
    times inside a run's solve: in a fresh interpreter (nothing else called), each has one overload after it,
    and the caller's thread count is back."""
    pytest.importorskip("numba")
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-c", WARM_CHECK], capture_output=True, text=True, env=env, check=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__)))).stdout.split("\n")
    assert out[:2] == ["stencil 2 1 1", "csr 2 1 1"]


def test_compiled_euler_with_more_threads_than_rows() -> None:
    # the thread cuts of 3 rows over 4 threads repeat; no empty segment may stop a thread's share
    code = ("import numpy as np, numba; from scipy import sparse\n"
            "from methods.particles.kernels_numba import CompiledEuler\n"
            "L = sparse.diags([[1.0, 1.0], [-2.0, -2.0, -2.0], [1.0, 1.0]], [-1, 0, 1], format='csr')\n"
            "u = np.array([1.0, 2.0, 3.0]); c = np.zeros(3)\n"
            "E = CompiledEuler(L, stencil=False)\n"
            "print(np.abs(E.run(u, c, 0.1, 1) - (u + 0.1 * (L @ u))).max(), len(E.seg))\n")
    import os
    import subprocess
    import sys
    env = dict(os.environ, NUMBA_NUM_THREADS="4")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    err, segments = r.stdout.split()
    assert float(err) <= 1e-15 and int(segments) >= 1


# -- the steppers ----------------------------------------------------------------------------
def test_rk4_tableau_meets_the_order_conditions_and_its_stability_function() -> None:
    from fractions import Fraction as F

    c = [F(x) for x in RK4.C]
    A = [[F(a) for a in row] + [F(0)] * (4 - len(row)) for row in RK4.A]
    b = [F(w, RK4.B_DENOMINATOR) for w in RK4.B]
    Ac = [sum(A[i][j] * c[j] for j in range(4)) for i in range(4)]
    AAc = [sum(A[i][j] * Ac[j] for j in range(4)) for i in range(4)]
    assert all(c[i] == sum(A[i]) for i in range(4))  # row sums: the stage times
    # the eight conditions of order 4 (Hairer, Norsett & Wanner I, Table II.2.1), exactly in rationals
    conditions = [
        (sum(b), F(1)),
        (sum(bi * ci for bi, ci in zip(b, c)), F(1, 2)),
        (sum(bi * ci**2 for bi, ci in zip(b, c)), F(1, 3)),
        (sum(bi * x for bi, x in zip(b, Ac)), F(1, 6)),
        (sum(bi * ci**3 for bi, ci in zip(b, c)), F(1, 4)),
        (sum(bi * ci * x for bi, ci, x in zip(b, c, Ac)), F(1, 8)),
        (sum(bi * sum(A[i][j] * c[j] ** 2 for j in range(4)) for i, bi in enumerate(b)), F(1, 12)),
        (sum(bi * x for bi, x in zip(b, AAc)), F(1, 24)),
    ]
    assert all(lhs == rhs for lhs, rhs in conditions)
    # R(z) = 1 + z b^T (I - z A)^-1 1 from the tableau, against the polynomial the stepper states
    Af, bf = np.array(A, dtype=float), np.array(b, dtype=float)
    for z in (-0.3, -2.0 + 1.5j, -2.785):
        R = 1.0 + z * bf @ np.linalg.solve(np.eye(4) - z * Af, np.ones(4))
        assert abs(RK4.stability_function(z) - R) <= 1e-14 * abs(R) + 1e-15  # round-off of a 4x4 solve


def _linear_systems() -> dict[str, SemiDiscrete]:
    L = _laplacian_1d(40)
    c = np.linspace(0.0, 1.0, 40)
    c_of_t = lambda t: np.sin(50.0 * t) * c  # noqa: E731
    return {
        "constant": _system(L, c),
        "time-dependent": SemiDiscrete(n=40, rhs=lambda t, u: L @ u + c_of_t(t), L=L, affine=c_of_t,
                                       affine_constant=False, stability_operator=L),
    }


@pytest.mark.parametrize("kind", ["constant", "time-dependent"])
@pytest.mark.parametrize("backend", ["numba", "scipy"])
def test_euler_back_ends_advance_as_the_plain_steps(backend: str, kind: str) -> None:
    if backend == "numba":
        pytest.importorskip("numba")
    s = _linear_systems()[kind]
    stepper = make_stepper(s, "euler", 1e-4, backend=backend)
    expected = {("numba", "constant"): NumbaEuler, ("numba", "time-dependent"): NumbaEuler,
                ("scipy", "constant"): FusedEuler, ("scipy", "time-dependent"): ExplicitEuler}
    assert type(stepper) is expected[backend, kind]
    plain = ExplicitEuler(s, 1e-4)
    u0 = np.sin(np.linspace(0, 3, 40))
    before = u0.copy()
    u = stepper.advance(u0, 0.001, 0.00205, 1e-4)  # 10 steps of dt, then one of dt / 2
    ref = u0
    for t, h in [(0.001 + k * 1e-4, 1e-4) for k in range(10)] + [(0.002, 0.00205 - 0.001 - 10 * 1e-4)]:
        ref = plain.step(t, ref, h)
    assert stepper.steps == plain.steps == 11
    # the fused and compiled steps round differently from u + h (L u + c): 11 steps of round-off
    assert np.abs(u - ref).max() <= 1e-13 * np.abs(ref).max()
    assert np.abs(stepper.step(0.001, u0, 1e-4) - plain.step(0.001, u0, 1e-4)).max() <= 1e-14 * np.abs(u0).max()
    np.testing.assert_array_equal(u0, before)  # a step leaves its argument as it was


def test_theta_counts_one_factorization_per_step_size() -> None:
    s = _system(_laplacian_1d(20), np.ones(20))
    # outputs 0.15 and 0.3 with dt 0.1: steps 0.1, 0.05, 0.1, 0.05, so two step sizes
    _, rep = integrate(s, np.zeros(20), np.array([0.15, 0.3]), "theta", dt=0.1, theta=0.5)
    assert rep.steps == 4 and rep.counters == {"factorizations": 2}
    stepper = Theta(s, 0.1, theta=0.5)
    stepper.advance(np.zeros(20), 0.0, 0.3, 0.1)
    assert stepper.counters == {"factorizations": 1} and stepper.steps == 3


def test_every_method_is_a_stepper_with_the_common_counter_names() -> None:
    from comparison.records import COUNTERS, RETIRED_COUNTERS

    s = _linear_systems()["constant"]
    for name in METHODS:
        stepper = make_stepper(s, name, 1e-5, backend="scipy")
        stepper.advance(np.ones(40), 0.0, 1e-4, 1e-5)
        assert stepper.steps >= 1
        for counter in stepper.counters:  # the common names, or the Euler back end's one descriptor
            assert counter not in RETIRED_COUNTERS and (counter in COUNTERS or counter == "backend")


# -- time-dependent affine parts given at many times at once ---------------------------------
def _time_dependent_pair(n: int = 40) -> tuple[SemiDiscrete, SemiDiscrete]:
    """The same system twice: ``c(t)`` per step, and with ``affine_at`` (rows at many times)."""
    L = _laplacian_1d(n)
    x = np.linspace(0.0, 1.0, n)
    c_of_t = lambda t: np.sin(50.0 * t) * x + np.cos(7.0 * t) * x**2  # noqa: E731
    c_at = lambda ts: np.sin(50.0 * ts)[:, None] * x + np.cos(7.0 * ts)[:, None] * x**2  # noqa: E731
    kw = dict(n=n, rhs=lambda t, u: L @ u + c_of_t(t), L=L, affine=c_of_t, affine_constant=False, stability_operator=L)
    return SemiDiscrete(**kw), SemiDiscrete(**kw, affine_at=c_at)


@pytest.mark.parametrize("backend", ["numba", "scipy"])
def test_affine_rows_give_the_per_step_values(backend: str) -> None:
    if backend == "numba":
        pytest.importorskip("numba")
    per_step, rows = _time_dependent_pair()
    u0 = np.sin(np.linspace(0, 3, 40))
    times = np.array([0.01055, 0.03, 0.0301])  # a short last step in each interval; one of a single step
    ref, rep_ref = integrate(per_step, u0, times, "euler", dt=1e-4, backend=backend)
    got, rep = integrate(rows, u0, times, "euler", dt=1e-4, backend=backend)
    assert rep.steps == rep_ref.steps == 302
    scale = np.abs(ref).max()
    if backend == "numba":  # the same kernel on the same rows
        assert np.abs(got - ref).max() <= 1e-14 * scale
        return
    # scipy: the per-step path is u + dt (L u + c(t)); the rows path the fused (I + dt L) u + dt c,
    # which rounds otherwise (a few ulp per step over 302 steps) ...
    assert type(make_stepper(rows, "euler", 1e-4, backend="scipy")) is FusedEuler
    assert np.abs(got - ref).max() <= 1e-13 * scale
    # ... and is the fused step with c(t) evaluated before each step, to 1e-14
    fused, u, t0 = FusedEuler(per_step, 1e-4), u0, 0.0
    for k, t1 in enumerate(times):
        u = Stepper.advance(fused, u, t0, t1, 1e-4)  # one step at a time, c(t) per step
        assert np.abs(got[k] - u).max() <= 1e-14 * scale
        t0 = t1


def test_affine_rows_are_chunked_and_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    import methods.particles.integrators as integrators

    _, rows = _time_dependent_pair(40)
    monkeypatch.setattr(integrators, "AFFINE_CHUNK_BYTES", 8 * 40 * 7)  # seven rows per chunk
    chunks = list(affine_rows(rows, 0.5, 1e-3, 20))
    assert [s0 for s0, _ in chunks] == [0, 7, 14] and [C.shape[0] for _, C in chunks] == [7, 7, 6]
    for s0, C in chunks:
        for j, row in enumerate(C):
            np.testing.assert_array_equal(row, rows.c(0.5 + (s0 + j) * 1e-3))  # the per-step times, bitwise
    u0 = np.ones(40)
    small, _ = integrate(rows, u0, np.array([0.0123]), "euler", dt=1e-4, backend="scipy")
    monkeypatch.setattr(integrators, "AFFINE_CHUNK_BYTES", 2**30)
    whole, _ = integrate(rows, u0, np.array([0.0123]), "euler", dt=1e-4, backend="scipy")
    np.testing.assert_array_equal(small, whole)  # chunks change nothing
    bad = SemiDiscrete(n=40, rhs=rows.rhs, L=rows.L, affine=rows.affine, affine_constant=False,
                       stability_operator=rows.L, affine_at=lambda ts: np.zeros((40, ts.size)))
    with pytest.raises(ValueError, match=r"shape \(40, 3\), expected .* \(3, 40\)"):
        list(affine_rows(bad, 0.0, 1e-3, 3))


def test_the_scipy_estimate_makes_no_copy_of_the_operators_weights() -> None:
    # a 3D operator stores ~125 weights a row, the estimate's vectors one: a copy of the weights
    # (np.abs(A.data) was 1 GiB of the set-up's peak at 10^6 particles) peaks at 8 bytes a weight
    # (1.01 of the weights' bytes measured); without it 0.04 (the vectors, the diagonal, the products)
    L = _particle_operator("fo-ssph", "cube-3d", 16)
    dominant_eigenvalue(L)  # first calls (imports, caches) outside the measurement
    peak = _peak_allocation(lambda: dominant_eigenvalue(L))
    assert peak < 0.25 * L.data.nbytes, (peak, L.data.nbytes)


def _peak_allocation(f: Callable[[], object]) -> int:
    """The peak of the memory ``f()`` allocates (tracemalloc: numpy's arrays included), in bytes."""
    import tracemalloc

    tracemalloc.start()
    try:
        f()
        return int(tracemalloc.get_traced_memory()[1])
    finally:
        tracemalloc.stop()


def test_the_gershgorin_bound_by_scipy_takes_its_operator_in_chunks_of_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    # the bound of the scipy back end (a given step) sums over chunks of rows: the same bounds to round-off
    # with chunks of 4096 entries as in one chunk, and temporaries a chunk's size (the whole operator's before:
    # a row array, a mask and a copy of the weights, 3.1 times the weights' bytes measured; 0.07 in chunks)
    import methods.particles.integrators as integrators

    L = _particle_operator("fo-ssph", "cube-3d", 16)
    whole = gershgorin_bounds(L)
    monkeypatch.setattr(integrators, "GERSHGORIN_CHUNK", 4096)
    assert np.allclose(gershgorin_bounds(L), whole, rtol=1e-12)  # the same sums, their order changed
    peak = _peak_allocation(lambda: gershgorin_bounds(L))
    assert peak < 0.25 * L.data.nbytes, (peak, L.data.nbytes)
