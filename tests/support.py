"""Helpers the tests share: build or run one solver, the decaying sine problem, observed orders.

``from support import run, sine_problem, convergence`` (``conftest.py`` puts this folder
on ``sys.path``). Orders are always fitted by :func:`comparison.metrics.observed_order`,
the harness's own yardstick, so a test and the report judge a method the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from comparison import Problem, Solution, Solver, get_solver, metrics

__all__ = ["Run", "build", "convergence", "fit_order", "make_solver", "observed_order", "run", "sine_problem"]

observed_order = metrics.observed_order  # the one order fit (least squares in log-log, and pairwise)


@dataclass(frozen=True)
class Run:
    """One solver run: the solver (for its mesh, cell, ...), its solution, and the errors at the
    final output time measured as the harness measures them (NaN where the problem has no exact)."""

    solver: Solver
    solution: Solution
    dx: float
    max_error: float
    l2_error: float


def make_solver(solver: str | type[Solver] | Solver, problem: Problem | None = None, **params: Any) -> Solver:
    """A solver built from a registered name, a class or an instance, its parameters bound once:
    ``problem.defaults`` that the solver has (as the harness applies them), then ``params``."""
    if isinstance(solver, Solver):
        solver.bind(params)
        return solver
    cls = get_solver(solver) if isinstance(solver, str) else solver
    defaults = {k: v for k, v in (problem.defaults if problem is not None else {}).items() if k in cls.parameters}
    return cls(**{**defaults, **params})


def build(solver: str | type[Solver] | Solver, problem: Problem, resolution: int, **params: Any) -> Solver:
    """:func:`make_solver`, then ``setup(problem, resolution)``: the solver ready to solve, for a
    test that looks at what setup built (operators, nodes, a steady solve) or solves itself."""
    s = make_solver(solver, problem, **params)
    s.setup(problem, resolution)
    return s


def run(solver: str | type[Solver] | Solver, problem: Problem, resolution: int, **params: Any) -> Run:
    """Construct ``solver`` with ``params`` (see :func:`make_solver`), ``setup`` and ``solve``.

    ``max_error`` is ``max |u - T|`` over the solver's own points and the problem's probes at
    the final output time, ``l2_error`` the RMS error over the points (``metrics.max_error``,
    ``metrics.l2_error``): the harness's ``max_error`` and ``l2_error`` columns.
    """
    s = build(solver, problem, resolution, **params)
    sol = s.solve()
    max_err = l2_err = math.nan
    if problem.exact is not None:
        t = float(sol.times[-1])
        u, ex = sol.values[-1], problem.exact_values(sol.points, t)
        max_err, l2_err = metrics.max_error(u, ex), metrics.l2_error(u, ex)
        if problem.probes:
            x = np.array(list(problem.probes.values()), dtype=float).T.reshape(problem.dim, -1)
            max_err = max(max_err, metrics.max_error(sol.evaluate(x, t), problem.exact_values(x, t)))
    return Run(s, sol, problem.domain.spacing(resolution), max_err, l2_err)


def sine_problem(dim: int, t_end: float = 0.1) -> Problem:
    """``T = exp(-dim pi^2 t) prod_d sin(pi x_d)`` on the unit box, T = 0 on every side, k = rho c = 1.

    The decaying first eigenmode (:func:`cases.slab.decay`, the registered ``decay-2d`` in 2D):
    smooth, with an exact solution, for convergence orders. One output time ``t_end``; a
    probe at the centre.
    """
    from cases.slab import decay

    return decay(dim, output_times=(float(t_end),))


def fit_order(runs: Sequence[Run], error: str | Callable[[Run], float] = "max_error") -> metrics.OrderFit:
    """The observed order of ``error`` over ``runs`` against their spacing: ``"max_error"``,
    ``"l2_error"`` or a function of a :class:`Run` (a norm of the test's own)."""
    measure = error if callable(error) else (lambda r: getattr(r, error))
    return observed_order([r.dx for r in runs], [float(measure(r)) for r in runs])


def convergence(
    solver: str | type[Solver] | Solver,
    problem: Problem,
    resolutions: Sequence[int],
    error: str | Callable[[Run], float] = "max_error",
    seeds: Sequence[int] | None = None,
    **params: Any,
) -> tuple[metrics.OrderFit, list[float]]:
    """Run at each resolution and fit the observed order of ``error`` (see :func:`fit_order`).

    With ``seeds`` (irregular points), each resolution runs once per seed and the fit is to
    the median error over the seeds, as the report's convergence table fits it. Returns the
    fit and the errors, coarse to fine.
    """
    measure = error if callable(error) else (lambda r: getattr(r, error))
    h = [problem.domain.spacing(n) for n in resolutions]
    if seeds is None:
        errors = [float(measure(run(solver, problem, n, **params))) for n in resolutions]
    else:
        errors = [float(np.median([measure(run(solver, problem, n, seed=s, **params)) for s in seeds]))
                  for n in resolutions]
    return observed_order(h, errors), errors


# -- a gmsh model with two regions: the FEM back ends' check on physical groups --------------------
TWO_REGIONS_GEO = """
Point(1) = {0, 0, 0}; Point(2) = {1, 0, 0}; Point(3) = {2, 0, 0};
Point(4) = {2, 1, 0}; Point(5) = {1, 1, 0}; Point(6) = {0, 1, 0};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 5}; Line(5) = {5, 6}; Line(6) = {6, 1};
Line(7) = {2, 5};
Curve Loop(1) = {1, 7, 5, 6}; Plane Surface(1) = {1};
Curve Loop(2) = {2, 3, 4, -7}; Plane Surface(2) = {2};
Physical Surface("left") = {1};
Physical Surface("right") = {2};
Physical Curve("west") = {6};
Physical Curve("east") = {3};
Physical Curve("walls") = {1, 2, 4, 5};
"""
#: Conductivities and heat capacities of the left and right regions.
K1, K2, C1, C2 = 1.0, 4.0, 1.0, 2.5


def piecewise_T(x: np.ndarray, t: float) -> np.ndarray:  # noqa: N802
    """Slopes 4 and 1, so that K1 * 4 = K2 * 1: temperature and flux continuous at x = 1; plus t."""
    x0 = np.asarray(x)[0]
    return np.where(x0 <= 1.0, 4.0 * x0, 4.0 + (x0 - 1.0)) + t


def two_regions_problem(folder: Any) -> Problem:
    """The model of :data:`TWO_REGIONS_GEO` (written into ``folder``) with :func:`piecewise_T` exact:
    T_t = 1 takes the source rho c (piecewise, the interface on element edges), k T'' = 0 in each region."""
    from comparison import Dirichlet, Material
    from comparison.geometry import GmshDomain

    geo = folder / "two.geo"
    geo.write_text(TWO_REGIONS_GEO)
    source = lambda x, t: np.where(np.asarray(x)[0] < 1.0, C1, C2)  # noqa: E731
    return Problem("two-regions", GmshDomain(geo), Material(K1, C1),
                   {"west": Dirichlet(piecewise_T), "east": Dirichlet(piecewise_T)}, piecewise_T, (0.05, 0.1),
                   source=source, exact=piecewise_T, probes={"interface": (1.0, 0.5)},
                   regions={"right": Material(K2, C2)})
