"""The exact solutions of the convection, layered and curved problems satisfy their equations and conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cases.robin import biot_roots
from comparison import get_problem

H = 1e-5  # finite-difference step: central differences err ~H^2 * derivatives ~ 1e-10


def T(p, x, t):
    return p.exact(np.atleast_2d(np.asarray(x, float)), t)


def residual_1d(p, x, t):
    """rho c T_t - (k T_x)_x by central differences, inside one material."""
    Tt = (T(p, x, t + H) - T(p, x, t - H)) / (2 * H)
    Txx = (T(p, x + H, t) - 2 * T(p, x, t) + T(p, x - H, t)) / H**2
    xx = np.atleast_2d(x)
    return p.heat_capacity(xx) * Tt - p.conductivity(T(p, x, t), xx) * Txx


def test_biot_roots_solve_their_equation():
    lam = biot_roots(2.0)
    np.testing.assert_allclose(lam * np.tan(lam), 2.0, rtol=1e-9)  # brentq to machine precision on lambda
    assert lam[0] == pytest.approx(1.0769, abs=1e-4)  # the tabulated first root for Bi = 2 (Incropera, Table 5.1)


def test_convection_slab_satisfies_its_equation_and_conditions():
    p = get_problem("convection-slab-1d")
    x = np.linspace(0.1, 0.9, 9)
    for t in p.output_times:
        np.testing.assert_allclose(residual_1d(p, x, t), 0.0, atol=2e-4)  # H^2-accurate second difference of O(1) data
        Tx0 = (T(p, [H], t) - T(p, [-H], t)) / (2 * H)
        TL = T(p, [1.0], t)
        TxL = (T(p, [1 + H], t) - T(p, [1 - H], t)) / (2 * H)
        assert abs(Tx0[0]) < 1e-8  # insulated at x = 0 (cosines)
        assert -1.0 * TxL[0] == pytest.approx(2.0 * (TL[0] - 0.0), rel=1e-7)  # -k T_x = h (T - T_inf)
    assert T(p, [0.5], 1e-4)[0] == pytest.approx(1.0, abs=1e-6)  # starts at T0 away from the cooled end


def test_composite_slab_is_continuous_in_temperature_and_flux():
    p = get_problem("composite-slab-1d")
    a, k1, k2 = 0.5, 1.0, 4.0
    for t in p.output_times:
        left, right = T(p, [a - 1e-9], t)[0], T(p, [a + 1e-9], t)[0]
        assert left == pytest.approx(right, abs=1e-8)
        q1 = k1 * (T(p, [a - H], t) - T(p, [a - 2 * H], t))[0] / H  # one-sided, first order in H
        q2 = k2 * (T(p, [a + 2 * H], t) - T(p, [a + H], t))[0] / H
        assert q1 == pytest.approx(q2, rel=1e-3, abs=1e-4)
        for xs in (np.linspace(0.05, 0.45, 5), np.linspace(0.55, 0.95, 5)):
            np.testing.assert_allclose(residual_1d(p, xs, t), 0.0, atol=5e-4)
        assert T(p, [0.0], t)[0] == pytest.approx(0.0, abs=1e-9) and T(p, [1.0], t)[0] == pytest.approx(1.0, abs=1e-9)
    assert abs(T(p, [0.2], 1e-3)[0]) < 1e-4  # starts at T_left where heat has not yet arrived
    steady = T(p, [0.25, 0.75], 50.0)
    q = 1.0 / (0.5 / 1.0 + 0.5 / 4.0)
    np.testing.assert_allclose(steady, [q * 0.25 / 1.0, 1 - q * 0.25 / 4.0], atol=1e-10)  # two slopes in ratio k2 : k1


def test_disk_mode_and_annulus_profile():
    disk = get_problem("disk-2d")
    theta = np.linspace(0, 2 * np.pi, 7)
    assert np.abs(T(disk, np.stack([np.cos(theta), np.sin(theta)]), 0.05)).max() < 1e-12  # J0(j01) = 0 on the rim
    x = np.array([[0.3, -0.2], [0.1, 0.4]])
    t = disk.output_times[0]
    lap = sum((T(disk, x + e, t) - 2 * T(disk, x, t) + T(disk, x - e, t)) / 1e-8
              for e in (np.array([[1e-4], [0.0]]), np.array([[0.0], [1e-4]])))
    Tt = (T(disk, x, t + H) - T(disk, x, t - H)) / (2 * H)
    np.testing.assert_allclose(Tt, lap, rtol=1e-4)  # T_t = alpha Laplacian T

    ann = get_problem("annulus-2d")
    r = np.array([[1.0 + H, 1.0 - H], [0.0, 0.0]])
    T_out = T(ann, [[1.0], [0.0]], 0.1)[0]
    Tr = (T(ann, r[:, :1], 0.1) - T(ann, r[:, 1:], 0.1))[0] / (2 * H)
    assert -1.0 * Tr == pytest.approx(2.0 * T_out, rel=1e-7)  # -k T_r = h (T - T_inf) at the outer wall
    assert T(ann, [[0.5], [0.0]], 0.1)[0] == pytest.approx(1.0, abs=1e-12)
    assert ann.features == {"convection", "domain:annulus"} and disk.features == {"domain:disk"}


def test_manufactured_3d_has_its_features():
    p = get_problem("manufactured-3d")
    assert p.features == {"convection", "k(x)"} and p.dim == 3
    assert p.exact(np.array([[0.5], [0.5], [0.5]]), 0.0)[0] == pytest.approx(math.sin(math.pi / 4) * math.cos(0.5) * 1.5)


def test_a_singular_problem_caps_the_expected_order_and_has_a_fine_reference():
    from comparison import get_reference, run_study

    lshape = get_problem("lshape-2d")
    assert lshape.info["max_order"] == pytest.approx(2 / 3) and lshape.reference == "skfem"
    ref = get_reference("skfem")(lshape.with_(output_times=(0.05,)), resolution=17, cache=False)
    T = ref(np.array([[0.0, 0.25], [0.5, 0.25]]), 0.05)
    assert T[0] == pytest.approx(1.0, abs=1e-12) and 0.0 < T[1] < 1.0  # the heated edge; heat arriving inside
    decay = get_problem("decay-2d")
    runs = run_study(decay.with_(info={**decay.info, "max_order": 0.5}), ["fem-skfem"], [5]).runs
    assert runs["expected_order"].tolist() == [0.5]  # min(P1's 2, the problem's 0.5)


def test_a_problem_in_si_units_runs_with_the_defaults_to_the_methods_accuracy():
    from cases.robin import convection_slab
    from comparison import run_study

    # a 5 cm steel slab at 300 degC cooling into 20 degC air (h = 500 W/m^2/K), outputs at 4-100 s
    steel = convection_slab(L=0.05, k=45.0, rho_c=7850 * 460, h=500.0, T0=573.15, T_inf=293.15)
    runs = run_study(steel, ["fem-skfem", "fem-dolfinx"], [21, 41]).runs.set_index(["solver", "resolution"])
    assert (runs["status"] == "ok").all() and runs["steps"].max() <= 800  # dt = "auto": hundreds of steps, not millions
    for solver in ("fem-skfem", "fem-dolfinx"):
        e21, e41 = runs.loc[(solver, 21), "max_error"], runs.loc[(solver, 41), "max_error"]
        assert e21 < 0.1  # kelvin, of a 280 K drop: dt ~ dx^2/alpha keeps backward Euler's error at P1's size
        assert e21 / e41 > 3.0  # second order in dx, the step shrinking with dx^2
