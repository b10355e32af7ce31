"""fem-dolfinx and fem-skfem solve the same discrete system: the same mesh, element, quadrature
rule and steps give the same nodal values, to rounding and the Newton tolerance, for every kind of
problem both support (convection, radiation, sums of fluxes, k(x), k(x, T), rho c(x), regions, an
x-dependent source) and for both treatments of the data.

The measure is the largest difference at the nodes (matched by their coordinates) over every
output time, relative to the largest temperature: 1e-10 (two LU factorisations of systems of
condition ~1e3 agree to ~1e-13; Newton stops at an update of 1e-10 max(1, |T|)).
"""

from __future__ import annotations

import numpy as np
import pytest
from support import run

pytest.importorskip("dolfinx_solver")
pytest.importorskip("skfem")

from comparison import Box, Dirichlet, Material, Neumann, Problem, Solution, get_solver  # noqa: E402
from comparison.mms import manufactured  # noqa: E402
from comparison.problem import Convection, Radiation  # noqa: E402

RECT = Box((0.0, 0.0), (1.0, 0.5))
T_SMOOTH = "(1 + x + x*y/2 + sin(2*x)*cos(3*y)) * (1 + t)"
TIMES = (0.05, 0.1)
#: the agreement asked of the two back ends, relative to the solution's scale (see the module docstring)
TOLERANCE = 1e-10


def problems() -> dict[str, Problem]:
    """The kinds of problem, on a 1 x 0.5 rectangle (none of them is reproduced exactly by P1/P2)."""
    walls = {"left": "dirichlet", "bottom": "neumann", "right": "neumann", "top": "dirichlet"}
    return {
        "convection": manufactured(T_SMOOTH, RECT, {"left": "dirichlet", "bottom": "dirichlet",
                                                    "right": ("convection", {"h": 2.0}),
                                                    "top": ("convection", {"h": 0.5})}, output_times=TIMES),
        "radiation": manufactured("300 + 50*sin(x + 0.5)*cos(y)*(1 + t)", RECT,
                                  {"left": "dirichlet", "bottom": "neumann", "top": "convection",
                                   "right": ("radiation", {"emissivity": 0.1, "ambient": 280.0})}, output_times=TIMES),
        "k(x), rho_c(x)": manufactured(T_SMOOTH, RECT, walls, k="1 + x + y**2/2", heat_capacity="2 + x*y",
                                       output_times=TIMES),
        "k(x, T)": manufactured(T_SMOOTH, RECT, {**walls, "right": "convection"}, k="1 + x/2 + T/10",
                                output_times=TIMES),
        "region": Problem("region", RECT, Material(1.0, 1.0),
                          {"left": Dirichlet(1.0), "right": Convection(3.0, lambda x, t: 0.5 + x[1]),
                           "top": [Convection(1.0, 0.2), Radiation(0.5, 1.5), Neumann(lambda x, t: np.cos(4 * x[0]))]},
                          initial=0.0, output_times=TIMES, regions={"hot": (lambda x: x[0] > 0.5, Material(4.0, 2.0))}),
        "source(x)": Problem("source(x)", RECT, Material(1.3, 0.8), {"left": Dirichlet(0.0), "top": Dirichlet(0.0)},
                             initial=0.0, output_times=TIMES,
                             source=lambda x, t: np.sin(3 * x[0]) * np.exp(2 * x[1]) * (1 + 10 * t)),
    }


PROBLEMS = problems()


def skfem_or_xfail(problem: Problem, params: dict) -> type:
    """fem-skfem, or an xfail naming what it does not have yet (it is written alongside)."""
    try:
        cls = get_solver("fem-skfem")
    except Exception as exc:  # not importable while it is being written
        pytest.xfail(f"fem-skfem not available: {exc}")
    missing = sorted(problem.features - cls.features) + sorted(set(params) - set(cls.parameters))
    if missing:
        pytest.xfail(f"fem-skfem does not have {', '.join(missing)} yet")
    return cls


def difference(a: Solution, b: Solution) -> float:
    """max |a - b| over the nodes (matched by coordinates) and the output times, relative to max |a|."""
    key = lambda p: np.lexsort(np.round(p, 12)[::-1])  # noqa: E731
    ia, ib = key(a.points), key(b.points)
    assert a.points.shape == b.points.shape and np.allclose(a.points[:, ia], b.points[:, ib], atol=1e-12)  # same nodes
    return float(np.max(np.abs(a.values[:, ia] - b.values[:, ib])) / np.max(np.abs(a.values)))


def both(problem: Problem, resolution: int, **params) -> tuple[Solution, Solution]:
    skfem = skfem_or_xfail(problem, params)
    return run("fem-dolfinx", problem, resolution, **params).solution, run(skfem, problem, resolution, **params).solution


@pytest.mark.parametrize("data", ["quadrature", "interpolation"])
@pytest.mark.parametrize("cell, degree", [("quadrilateral", 1), ("quadrilateral", 2), ("triangle", 1), ("triangle", 2)])
@pytest.mark.parametrize("name", list(PROBLEMS))
def test_the_two_back_ends_agree(name, cell, degree, data):
    a, b = both(PROBLEMS[name], 9, degree=degree, cell=cell, theta=0.5, dt=0.01, data=data)
    assert difference(a, b) < TOLERANCE  # see the module docstring
    if a.counters.get("nonlinear_iterations"):
        # the same Newton iterates (both differentiate k by problem.d_conductivity): one iteration at most apart
        assert abs(a.counters["nonlinear_iterations"] - b.counters["nonlinear_iterations"]) <= a.counters["steps"]


@pytest.mark.parametrize("cell, quadrature_degree", [("triangle", 3), ("triangle", 5), ("quadrilateral", 3)])
def test_an_explicit_quadrature_degree_is_the_same_rule_in_both(cell, quadrature_degree):
    """Degrees where basix's own triangle rule differs from scikit-fem's (3: 6 points against 4): fem-dolfinx
    takes scikit-fem's, for every integral, as scikit-fem does."""
    a, b = both(PROBLEMS["k(x), rho_c(x)"], 7, degree=2, cell=cell, theta=0.5, dt=0.01, quadrature_degree=quadrature_degree)
    assert difference(a, b) < TOLERANCE


@pytest.mark.parametrize("degree", [1, 2])
def test_they_agree_in_1d_and_3d(degree):
    rod = manufactured("300 + 40*sin(2*x)*(1 + t)", Box((0.0,), (1.0,)),
                       {"left": ("convection", {"h": 5.0}), "right": ("radiation", {"emissivity": 0.3, "ambient": 250.0})},
                       k="2 + x + T/100", heat_capacity="1 + x", output_times=TIMES)
    assert difference(*both(rod, 11, degree=degree, theta=0.5, dt=0.01)) < TOLERANCE
    brick = manufactured("(1 + x*y + sin(x)*z) * (1 + t)", Box((0.0, 0.0, 0.0), (1.0, 0.5, 0.5)),
                         {"left": "dirichlet", "right": "convection", "bottom": "neumann", "top": "dirichlet",
                          "back": "convection", "front": "neumann"}, k="1 + x*z", output_times=TIMES)
    assert difference(*both(brick, 5 if degree == 1 else 3, degree=degree, cell="hexahedron", theta=0.5, dt=0.01)) < TOLERANCE


def test_the_data_treatment_has_the_same_name_choices_and_default():
    dolfinx, skfem = get_solver("fem-dolfinx"), get_solver("fem-skfem")
    for cls in (dolfinx, skfem):
        if "data" not in cls.parameters:
            pytest.xfail(f"{cls.name} has no parameter 'data' yet")
    assert dolfinx.parameters["data"] == skfem.parameters["data"] == "quadrature"
    assert set(dolfinx.choices["data"]) == set(skfem.choices["data"]) == {"quadrature", "interpolation"}
    assert dolfinx.parameters["quadrature_degree"] is skfem.parameters["quadrature_degree"] is None


def test_different_data_treatments_differ_by_far_more():
    """The 2-4x discrepancy of an x-dependent source that issue 11 found, when one back end interpolated the
    data and the other integrated them: the agreement above is the data treatment made the same."""
    problem = PROBLEMS["source(x)"]
    params = dict(degree=1, cell="triangle", theta=0.5, dt=0.01)
    a = run("fem-dolfinx", problem, 9, data="interpolation", **params).solution
    b = run(skfem_or_xfail(problem, {"data": 0}), problem, 9, data="quadrature", **params).solution
    assert difference(a, b) > 1e-3  # the interpolation error of the source, O(h^2) at 9 x 5 nodes
