"""Kernels, particle sets, neighbour pairs and sparse operators of methods/particles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import sparse
from scipy.integrate import quad
from scipy.spatial.distance import cdist

from comparison import Box
from methods.particles import operators as ops
from methods.particles.kernels import KERNELS, get_kernel
from methods.particles.neighbours import find_pairs
from methods.particles.particleset import particle_set

BOXES = {1: Box((0.0,), (1.0,)), 2: Box((0.0, 0.0), (1.0, 1.0)), 3: Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))}
SURFACE = {1: 2.0, 2: 2.0 * math.pi, 3: 4.0 * math.pi}


# -- kernels ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_kernel_normalised_radially(name: str, dim: int) -> None:
    k = get_kernel(name, dim)
    h = 0.37
    mass = quad(lambda r: SURFACE[dim] * k.value(r, h, dim) * r ** (dim - 1), 0, k.support * h, limit=200, points=[h, 2 * h])[0]
    assert mass == pytest.approx(1.0, abs=1e-9)  # adaptive quadrature of a piecewise polynomial: ~1e-12


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_kernel_moments_on_a_lattice(name: str, dim: int) -> None:
    """Zeroth, first and second moments by a midpoint sum over a fine shifted lattice."""
    k = get_kernel(name, dim)
    h = 1.0
    n_per_h = 10 if dim < 3 else 6
    dx = h / n_per_h
    R = k.support * h
    axis = np.arange(-R - 0.13 * dx, R + dx, dx)  # shifted: the sum is not symmetric by construction
    grids = np.meshgrid(*([axis] * dim), indexing="ij")
    x = np.stack([g.ravel() for g in grids])
    r = np.sqrt((x**2).sum(0))
    W = k.value(r, h, dim) * dx**dim
    m0 = W.sum()
    m1 = (x * W).sum(1)
    m2 = (r**2 * W).sum()
    m2_exact = quad(lambda s: SURFACE[dim] * k.value(s, h, dim) * s ** (dim + 1), 0, R, limit=200, points=[1.0, 2.0])[0]
    # a lattice sum of a C2 (or smoother) compact function at h/dx = 6..10 is accurate to ~1e-4
    assert m0 == pytest.approx(1.0, abs=2e-3)
    assert np.abs(m1).max() < 2e-3 * h  # first moment vanishes by symmetry; lattice error only
    assert 0.0 < m2_exact < 10.0 * h**2  # finite second moment
    assert m2 == pytest.approx(m2_exact, rel=5e-3)


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_kernel_derivatives_match_finite_differences(name: str, dim: int) -> None:
    k = get_kernel(name, dim)
    h = 0.8
    r = np.linspace(0.03, k.support * h - 0.03, 37)
    r = r[np.all(np.abs(r[:, None] - np.array([h, 2 * h])) > 0.01, axis=1)]  # away from spline knots
    e = 1e-5
    fd1 = (k.value(r + e, h, dim) - k.value(r - e, h, dim)) / (2 * e)
    fd2 = (k.dr(r + e, h, dim) - k.dr(r - e, h, dim)) / (2 * e)
    scale = np.abs(k.value(0.0, h, dim)) / h
    # central differences: truncation ~e^2 W''' and round-off ~1e-16 W / e, both below 1e-8 here
    assert np.abs(fd1 - k.dr(r, h, dim)).max() < 1e-8 * scale
    assert np.abs(fd2 - k.dr2(r, h, dim)).max() < 1e-8 * scale / h
    assert np.all(k.value(np.array([k.support * h, 1.5 * k.support * h]), h, dim) == 0.0)  # compact support
    assert np.all(k.dr(r, h, dim) <= 1e-15 * scale)  # monotone: W' <= 0


def test_unknown_kernel_is_named() -> None:
    with pytest.raises(ValueError, match="'spline7'"):
        get_kernel("spline7", 2)


# -- particle sets -------------------------------------------------------------------------
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_regular_set(dim: int) -> None:
    box = BOXES[dim] if dim != 2 else Box((0.0, 0.0), (2.0, 1.0))
    ps = particle_set(box, 9)
    assert ps.shape == box.grid_shape(9)
    assert ps.n == int(np.prod(box.grid_shape(9)))
    assert np.allclose(ps.spacing, 0.125, rtol=0, atol=1e-15)  # exact lattice spacing
    assert np.allclose(ps.volume, 0.125**dim, rtol=1e-14)  # V = dx^d (spec 2.1 [A])
    assert np.all(box.contains(ps.x))


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_irregular_set_recipe(dim: int) -> None:
    box = BOXES[dim]
    N = 11
    reg = particle_set(box, N)
    irr = particle_set(box, N, "irregular", gamma=0.5, seed=3)
    shift = irr.x - reg.x
    dx = reg.dx
    assert np.abs(shift).max() <= 0.25 * dx + 1e-15  # gamma/2 dx at most
    assert np.abs(shift).max() > 0.2 * dx  # and it is really perturbed (many draws near the maximum)
    for side in box.sides:
        on = box.side_mask(side, reg.x)
        axis, _ = box.side_axis(side)
        assert np.array_equal(irr.x[axis, on], reg.x[axis, on])  # normal coordinate on the side is kept
    corners = np.all([box.side_mask(s, reg.x) for s in box.sides[::2]], axis=0)
    assert np.array_equal(irr.x[:, corners], reg.x[:, corners])  # corners do not move
    again = particle_set(box, N, "irregular", gamma=0.5, seed=3)
    other = particle_set(box, N, "irregular", gamma=0.5, seed=4)
    assert np.array_equal(again.x, irr.x) and not np.array_equal(other.x, irr.x)  # seeded


def test_irregular_1d_middle_fixed_and_local_spacing() -> None:
    ps = particle_set(BOXES[1], 21, "irregular", gamma=0.5, seed=0, volume="local")
    x = ps.x[0]
    assert x[10] == 0.5  # kept exactly, so the error at x = 0.5 needs no interpolation
    assert np.all(np.diff(x) > 0.4 * ps.dx)  # gamma = 0.5: neighbours at least dx/2 apart
    d = np.concatenate([[x[1] - x[0]], (x[2:] - x[:-2]) / 2, [x[-1] - x[-2]]])
    assert np.allclose(ps.spacing, d, rtol=1e-14)  # spec 2.1 [A] local spacing
    assert np.allclose(ps.volume, d, rtol=1e-14)


# -- neighbours ----------------------------------------------------------------------------
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_pairs_match_brute_force(dim: int) -> None:
    ps = particle_set(BOXES[dim], 7, "irregular", gamma=0.5, seed=1)
    h_factor, support = 1.2, 2.0
    pairs = find_pairs(ps.x, ps.spacing, h_factor, support)
    D = cdist(ps.x.T, ps.x.T)
    H = h_factor * 0.5 * (ps.spacing[:, None] + ps.spacing[None, :])
    want = (D < support * H) & ~np.eye(ps.n, dtype=bool)
    got = np.zeros_like(want)
    got[pairs.i, pairs.j] = True
    assert np.array_equal(got, want)
    assert pairs.i.size == want.sum()  # each directed pair once
    assert np.allclose(pairs.r, D[pairs.i, pairs.j], rtol=1e-14)
    assert np.allclose(pairs.xij, ps.x[:, pairs.i] - ps.x[:, pairs.j], atol=1e-15)
    assert np.allclose(pairs.h, H[pairs.i, pairs.j], rtol=1e-14)


# -- operators -----------------------------------------------------------------------------
def _linear(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([0.3, -1.2, 0.7])[: x.shape[0]]
    return 1.5 + a @ x, a


@pytest.mark.parametrize("weights", ["kgc", "ssph"])
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_corrected_gradient_is_exact_for_linear_fields(dim: int, weights: str) -> None:
    ps = particle_set(BOXES[dim], 21 if dim < 3 else 9, "irregular", gamma=0.5, seed=2)
    k = get_kernel("cubic", dim)
    pairs = find_pairs(ps.x, ps.spacing, 1.1, k.support)
    f, a = _linear(ps.x)
    G, fallbacks = ops.corrected_gradient(pairs, k, ps.volume, weights)
    assert fallbacks == 0
    err = max(np.abs(G[b] @ f - a[b]).max() for b in range(dim))
    assert err < 1e-11  # round-off only, boundary particles included (all particles checked)
    # the uncorrected gradient is visibly wrong at the truncated boundary support
    S = ops.sph_gradient(pairs, k, ps.volume)
    assert max(np.abs(S[b] @ f - a[b]).max() for b in range(dim)) > 0.1


def test_corrected_gradient_guard_counts_singular_particles() -> None:
    x = np.stack([np.linspace(0, 1, 11), np.zeros(11)])  # collinear: A_yy = 0 everywhere
    k = get_kernel("cubic", 2)
    pairs = find_pairs(x, np.full(11, 0.1), 1.0, k.support)
    G, fallbacks = ops.corrected_gradient(pairs, k, np.full(11, 0.01))
    assert fallbacks == 11
    assert np.all(np.isfinite(G[0].data)) and np.all(np.isfinite(G[1].data))


_COMPILED_CASES = {  # (dim, N, distribution, gamma, h_factor, self pairs, unequal volumes, expected fallbacks)
    "1d-lattice": (1, 21, "regular", 0.0, 1.1, False, False, 0),
    "2d-lattice": (2, 21, "regular", 0.0, 1.1, False, False, 0),
    "2d-jittered-fallback": (2, 21, "irregular", 0.5, 0.6, False, False, 3),  # a short support: singular moments
    "2d-jittered-fallback-volumes": (2, 21, "irregular", 0.5, 0.6, False, True, 3),
    "2d-jittered-self-pairs": (2, 15, "irregular", 0.5, 1.1, True, False, 0),
    "3d-lattice": (3, 9, "regular", 0.0, 1.1, False, False, 0),
    "3d-jittered": (3, 9, "irregular", 0.5, 1.1, False, True, 0),
}


@pytest.mark.parametrize("weights", ["kgc", "ssph"])
@pytest.mark.parametrize("case", list(_COMPILED_CASES))
def test_corrected_gradient_compiled_matches_numpy(case: str, weights: str) -> None:
    """The numba path of corrected_gradient against the numpy one (the reference)."""
    if ops._compiled_gradient() is None:
        pytest.skip("numba is not installed")
    dim, N, dist, gamma, h_factor, self_pairs, unequal, expected = _COMPILED_CASES[case]
    ps = particle_set(BOXES[dim], N, dist, gamma=gamma, seed=2)
    volume = ps.volume * (1.0 + 0.3 * np.random.default_rng(1).random(ps.n)) if unequal else ps.volume
    k = get_kernel("cubic", dim)
    pairs = find_pairs(ps.x, ps.spacing, h_factor, k.support, include_self=self_pairs)
    G, fallbacks = ops.corrected_gradient(pairs, k, volume, weights)
    R, ref_fallbacks = ops._corrected_gradient_numpy(pairs, k, volume, weights, 1e-8)
    assert fallbacks == ref_fallbacks == expected
    for Gb, Rb in zip(G, R, strict=True):
        assert np.array_equal(Gb.indptr, Rb.indptr) and np.array_equal(Gb.indices, Rb.indices)
        row_max = np.repeat(np.maximum.reduceat(np.abs(Rb.data), Rb.indptr[:-1]), np.diff(Rb.indptr))
        # the same sums in the same order; only the inverse differs (cofactors against LAPACK's LU):
        # round-off times the moment matrix's condition number, below 1e-13 on these sets
        assert np.all(np.abs(Gb.data - Rb.data) <= 1e-12 * row_max)


def test_corrected_gradient_compiled_guard_on_collinear_particles() -> None:
    """Every particle falls back; with 'ssph' weights the rows are the SPH ones, as in numpy."""
    x = np.stack([np.linspace(0, 1, 11), np.zeros(11)])
    k = get_kernel("cubic", 2)
    for self_pairs in (False, True):
        pairs = find_pairs(x, np.full(11, 0.1), 1.0, k.support, include_self=self_pairs)
        for weights in ("kgc", "ssph"):
            G, fallbacks = ops.corrected_gradient(pairs, k, np.full(11, 0.01), weights)
            R, ref_fallbacks = ops._corrected_gradient_numpy(pairs, k, np.full(11, 0.01), weights, 1e-8)
            assert fallbacks == ref_fallbacks == 11
            for Gb, Rb in zip(G, R, strict=True):
                assert np.array_equal(Gb.indices, Rb.indices)
                assert np.allclose(Gb.data, Rb.data, rtol=1e-14, atol=0.0)  # the same products and sums


def test_split_laplacian_1d_regular_is_the_wide_difference() -> None:
    """Spec 2.1 [V]: with h = dx only j = i +- 1 are neighbours and FO-SSPH is
    (T_{i+2} - 2 T_i + T_{i-2}) / (4 dx^2) in the interior."""
    ps = particle_set(BOXES[1], 21)
    k = get_kernel("cubic", 1)
    pairs = find_pairs(ps.x, ps.spacing, 1.0, k.support)
    G, _ = ops.corrected_gradient(pairs, k, ps.volume)
    L = ops.split_laplacian(G).toarray()
    T = np.sin(3.0 * ps.x[0]) + ps.x[0] ** 3
    i = np.arange(2, 19)
    wide = (T[i + 2] - 2 * T[i] + T[i - 2]) / (4 * ps.dx**2)
    assert np.abs((L @ T)[i] - wide).max() < 1e-9 * np.abs(wide).max()  # identical up to round-off


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_msph_laplacian_is_exact_for_quadratics(dim: int) -> None:
    ps = particle_set(BOXES[dim], 15 if dim < 3 else 8, "irregular", gamma=0.5, seed=5)
    k = get_kernel("cubic", dim)
    pairs = find_pairs(ps.x, ps.spacing, 1.3, k.support, include_self=True)
    x = ps.x
    c = np.array([0.8, -0.4, 1.1])[:dim]
    f = 0.7 + x[0] - 2 * x[-1] + 0.5 * (c[:, None] * x**2).sum(0) + (x[0] * x[-1] if dim > 1 else 0.0)
    lap_exact = c.sum()
    grad_exact = [1.0 + c[0] * x[0] + (x[-1] if dim > 1 else 0.0)]
    grad_exact += [c[b] * x[b] for b in range(1, dim)]
    if dim > 1:
        grad_exact[-1] = grad_exact[-1] - 2.0 + x[0]
    else:
        grad_exact[0] = grad_exact[0] - 2.0
    none = [np.zeros(ps.n, dtype=bool)] * dim
    F = ops.msph_operators(pairs, k, ps.volume, none)
    assert np.abs(F.lap @ f - lap_exact).max() < 1e-8  # round-off of the 3x3..10x10 moment solves
    for b in range(dim):
        assert np.abs(F.grad[b] @ f - grad_exact[b]).max() < 1e-8
    # with the normal derivative prescribed on the upper x side the rows stay exact
    rows = [BOXES[dim].side_mask("right", x)] + [np.zeros(ps.n, dtype=bool)] * (dim - 1)
    Fn = ops.msph_operators(pairs, k, ps.volume, rows)
    g = np.where(rows[0], grad_exact[0], 0.0)
    assert np.abs(Fn.lap @ f + Fn.lap_g[0] * g - lap_exact).max() < 1e-8


def test_cspm_1d_second_derivative_is_consistent() -> None:
    ps = particle_set(BOXES[1], 21, "irregular", gamma=0.5, seed=1)
    k = get_kernel("cubic", 1)
    pairs = find_pairs(ps.x, ps.spacing, 1.3, k.support)
    F = ops.cspm_operators(pairs, k, ps.volume, [np.zeros(ps.n, dtype=bool)])
    f, a = _linear(ps.x)
    assert np.abs(F.lap @ f).max() < 1e-9  # a linear field has zero second derivative, to round-off
    assert np.abs(F.grad[0] @ f - a[0]).max() < 1e-12  # CSPM gradient is exact for linear fields
    x = ps.x[0]
    inner = (x > 0.2) & (x < 0.8)
    q = np.cos(2.0 * x)
    err = np.abs((F.lap @ q) - (-4.0 * q))[inner].max()
    assert err < 0.05 * 4.0  # O(dx) consistent on irregular particles (dx = 0.05)


def test_brookshaw_rows_sum_to_zero_and_are_diffusive() -> None:
    ps = particle_set(BOXES[2], 11, "irregular", gamma=0.5, seed=0)
    k = get_kernel("cubic", 2)
    pairs = find_pairs(ps.x, ps.spacing, 1.1, k.support)
    L = ops.brookshaw_laplacian(pairs, k, ps.volume)
    assert np.abs(np.asarray(L.sum(axis=1))).max() < 1e-9 * abs(L.diagonal()).max()  # constants are steady
    off = L - sparse.diags(L.diagonal())
    assert off.min() >= 0.0 and L.diagonal().max() < 0.0  # an M-matrix: a maximum principle holds
    # symmetric with uniform volumes: conservative (sum_i V_i dT_i/dt = 0)
    assert abs(L - L.T).max() < 1e-12 * abs(L).max()


# -- the consistent one-pass Laplacian (a stabilisation of FO-SSPH) and the adjoint split -------------
def _quadratic_field(x: np.ndarray) -> tuple[np.ndarray, float]:
    c = np.array([0.8, -0.4, 1.1])[: x.shape[0]]
    cross = x[0] * x[-1] if x.shape[0] > 1 else 0.0
    return 0.7 + x[0] - 2 * x[-1] + 0.5 * (c[:, None] * x**2).sum(0) + cross, float(c.sum())


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_consistent_laplacian_exactness(dim: int) -> None:
    """Zero on linear fields with any gradient exact for them (FO-SSPH's); exact for quadratics
    with the second-order SSPH gradient; the Neumann rows stay exact with g prescribed."""
    ps = particle_set(BOXES[dim], 13 if dim < 3 else 7, "irregular", gamma=0.5, seed=3)
    k = get_kernel("cubic", dim)
    pairs = find_pairs(ps.x, ps.spacing, 1.3, k.support)  # h = dx leaves a 1D end one neighbour: no quadratic fit
    none = [np.zeros(ps.n, dtype=bool)] * dim
    G, _ = ops.corrected_gradient(pairs, k, ps.volume)
    f, _ = _linear(ps.x)
    F1 = ops.consistent_laplacian(pairs, k, ps.volume, G, none)
    assert F1.fallbacks == 0
    assert np.abs(F1.lap @ f).max() < 1e-9 * np.abs(F1.lap).max()  # round-off of entries ~ 1/dx^2
    second = ops.ssph_operators(pairs, k, ps.volume, none, "difference")
    q, lap = _quadratic_field(ps.x)
    F2 = ops.consistent_laplacian(pairs, k, ps.volume, second.grad, none)
    assert np.abs(F2.lap @ q - lap).max() < 1e-8  # the B_i normalisation makes the quadratic part exact
    # with FO-SSPH's first-order gradient the quadratic is not exact on jittered particles: the O(1) term
    # c_i . (grad f - <grad f>_i) that keeps that version from converging (measured max 0.5 here)
    assert np.abs(F1.lap @ q - lap).max() > 0.05
    rows = [BOXES[dim].side_mask("right", ps.x)] + [np.zeros(ps.n, dtype=bool)] * (dim - 1)
    Sn = ops.ssph_operators(pairs, k, ps.volume, rows, "difference")
    Fn = ops.consistent_laplacian(pairs, k, ps.volume, Sn.grad, rows, Sn.grad_g)
    dq = 1.0 + 0.8 * ps.x[0] + (ps.x[-1] if dim > 1 else -2.0)  # d q / d x (in 1D x[-1] is x: the -2 x term)
    assert np.abs(Fn.lap @ q + Fn.lap_g[0] * np.where(rows[0], dq, 0.0) - lap).max() < 1e-8
    # FO-SSPH's gradient (no G_g): g replaces its normal component, linear fields stay at zero
    f, a = _linear(ps.x)
    F1n = ops.consistent_laplacian(pairs, k, ps.volume, G, rows)
    assert np.abs(F1n.lap @ f + F1n.lap_g[0] * np.where(rows[0], a[0], 0.0)).max() < 1e-9 * np.abs(F1n.lap).max()


def _decay_error(L: sparse.csr_matrix, s, t: float = 0.1) -> float:
    """max |u - T| at t on the free particles of the decay problem, u = expm(t L) u0 (exact in time)."""
    from scipy.sparse.linalg import expm_multiply

    x, free = s.ps.x, s.free
    Lff = sparse.csr_matrix(L)[free][:, free]
    u = expm_multiply(t * Lff, s.problem.initial_values(x)[free])
    return float(np.abs(u - s.problem.exact_values(x, t)[free]).max())


@pytest.mark.parametrize(("dim", "resolutions"), [(1, (21, 41, 81)), (2, (11, 21, 41))])
def test_consistent_laplacian_orders_on_jittered_particles(dim: int, resolutions) -> None:
    """The stabilised FO-SSPH (stabilisation='consistent', the patch proposed for solvers.py) on the
    decaying sine mode, jitter 0.25, median over 3 seeds: second order with the SSPH fit's gradient
    (measured 1.99 in 1D, 2.02 in 2D), and the reason FO-SSPH's own gradient is not used there."""
    from support import build, observed_order, sine_problem

    errs_so, errs_fo = [], []
    for n in resolutions:
        so, fo = [], []
        for seed in (0, 1, 2):
            s = build("sph-brookshaw", sine_problem(dim), n, distribution="irregular", gamma=0.25, seed=seed,
                      backend="scipy")  # the particles, pairs and Dirichlet set that fo-ssph would use
            none = s.neumann_rows
            G, _ = ops.corrected_gradient(s.pairs, s.kernel, s.ps.volume)
            second = ops.ssph_operators(s.pairs, s.kernel, s.ps.volume, none, "difference")
            so.append(_decay_error(ops.consistent_laplacian(s.pairs, s.kernel, s.ps.volume, second.grad, none).lap, s))
            fo.append(_decay_error(ops.consistent_laplacian(s.pairs, s.kernel, s.ps.volume, G, none).lap, s))
        errs_so.append(np.median(so))
        errs_fo.append(np.median(fo))
    h = [1.0 / (n - 1) for n in resolutions]
    assert observed_order(h, errs_so).alpha >= 1.8, errs_so  # the bar for a second-order method
    # FO-SSPH's gradient in the correction: measured 0.2 (1D, errors 7.9e-4 .. 7.0e-4) and 1.0 (2D, its
    # pairwise orders falling, 0.4 from N = 41 to 81): an O(gamma^2) truncation error, no convergence order
    assert observed_order(h, errs_fo).alpha < 1.5, errs_fo
