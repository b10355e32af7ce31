"""The reference ``"dolfinx"``: a fine DOLFINx run of a problem that has no exact solution.

:func:`dolfinx_reference` runs Lagrange P2 on a fine structured grid, with its own error
estimate from a check run with half the points and half the steps, and keeps the result as a
:class:`ReferenceField` (nodal tables on the grid, evaluated with numpy only) in the one
reference cache of the framework, :func:`comparison.references.cached`. For k(T) it steps by
variable-step BDF4 (:class:`~methods.fem_dolfinx.bdf.GradedBdf`) on steps graded geometrically
from a tiny first step after the jump of the data at ``t = 0`` (:func:`graded_times`); for
constant k by the solver's own Crank-Nicolson with a uniform step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from comparison.problem import Problem
from comparison.references import cached
from comparison.registry import register_reference

from ..schedule import rannacher_steps, time_steps
from .bdf import GradedBdf, graded_times
from .grid import grid_difference, grid_table, q_grid_evaluate
from .solver import FemDolfinx

FloatArray = npt.NDArray[np.float64]

#: Bump when the reference computation changes, so that cached references are recomputed.
REFERENCE_VERSION = "3"
#: Default reference resolution (points along the shortest edge) per dimension, before the refinement.
REFERENCE_RESOLUTION: dict[int, int] = {1: 401, 2: 81, 3: 21}
REFERENCE_DT = 1e-4
#: Graded stepping (nonlinear problems): BDF order, growth of the step per step, first step / h^2.
REFERENCE_BDF_ORDER = 4
REFERENCE_RATIO = 0.0125
REFERENCE_FIRST_STEP_FACTOR = 1e-3
STEPPINGS = ("auto", "graded", "uniform")


@dataclass(frozen=True, eq=False)
class ReferenceField:
    """A fine DOLFINx run as a field ``(x, t) -> values`` at the problem's output times.

    The nodal values of the Lagrange ``degree`` field on the structured grid of interval,
    quadrilateral or hexahedron cells (nodes every ``h`` per axis from ``lower``, cells of size
    ``degree * h``), evaluated by :func:`q_grid_evaluate`: exactly the DOLFINx function, with
    numpy only.

    Attributes
    ----------
    resolution, degree, dt, theta
        The settings of the run that gives the values (``dt`` is the largest step; ``theta``
        is NaN for graded BDF stepping).
    stepping, bdf_order, ratio, first_step, steps
        ``"uniform"`` (theta scheme with step ``dt``) or ``"graded"`` (variable-step BDF of
        ``bdf_order`` on :func:`graded_times` with ``ratio`` and ``first_step``); ``steps`` taken.
    estimated_error
        Max-norm difference, over the output times and the nodes of this run (:func:`grid_difference`),
        between this run and the check run with ``(resolution + 1) / 2`` points and half the steps
        (twice ``dt``, or every other graded step end): a conservative estimate of the error
        of this field (it is about that of the check run).
    estimated_errors
        The same per output time.
    """

    times: FloatArray
    tables: FloatArray  # (len(times), *nodes per axis)
    lower: tuple[float, ...]
    h: tuple[float, ...]
    resolution: int
    degree: int
    dt: float
    theta: float
    estimated_error: float
    estimated_errors: FloatArray = field(default_factory=lambda: np.zeros(0))
    stepping: str = "uniform"
    bdf_order: int = 0
    ratio: float = 0.0
    first_step: float = 0.0
    steps: int = 0

    @property
    def description(self) -> str:
        nodes = "x".join(str((n - 1) // self.degree + 1) for n in self.tables.shape[1:])
        if self.stepping == "graded":
            dt = (f"graded dt (BDF{self.bdf_order}, {self.first_step:.2g} after t = 0 growing by "
                  f"{100 * self.ratio:.3g}% a step to {self.dt:.2g}, {self.steps} steps)")
        else:
            scheme = "Crank-Nicolson" if self.theta == 0.5 else f"theta={self.theta:g}"
            dt = f"dt={self.dt:g}, {scheme}"
        return (f"DOLFINx P{self.degree} reference, {nodes} nodes, {dt}, "
                f"estimated error {self.estimated_error:.2g}")

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        x = np.asarray(x, dtype=float).reshape(len(self.lower), -1)
        i = int(np.argmin(np.abs(self.times - t)))
        if abs(self.times[i] - t) > 1e-9 * max(1.0, abs(t)):
            if t == 0.0:
                raise ValueError("the DOLFINx reference is not stored at t = 0; use the problem's initial data")
            raise ValueError(f"the DOLFINx reference has no output time {t} (it has {', '.join(map(str, self.times))})")
        return q_grid_evaluate(self.tables[i], self.lower, self.h, x, self.degree)


    def arrays(self) -> dict[str, np.ndarray]:
        """The computed part as named arrays (the settings are the cache key's)."""
        return {"times": self.times, "tables": self.tables, "h": np.asarray(self.h),
                "estimated_error": np.float64(self.estimated_error), "estimated_errors": self.estimated_errors}

    @classmethod
    def from_arrays(cls, data: Mapping[str, np.ndarray], **settings: Any) -> ReferenceField:
        """The field written by :meth:`arrays`, with the run's ``settings``."""
        return cls(times=data["times"], tables=data["tables"], h=tuple(data["h"]),
                   estimated_error=float(data["estimated_error"]), estimated_errors=data["estimated_errors"], **settings)


def _reference_run(problem: Problem, resolution: int, **params: Any) -> tuple[FloatArray, tuple[float, ...]]:
    """Run :class:`FemDolfinx` (default cells) and return its values on the structured node grid."""
    solver = FemDolfinx()
    solver.setup(problem, resolution, cell="auto", **params)
    sol = solver.solve()
    return grid_table(sol.points, sol.values, problem.domain, resolution, params.get("degree", 1))


def _graded_run(
    problem: Problem, resolution: int, ends: FloatArray, order: int, degree: int
) -> tuple[FloatArray, tuple[float, ...]]:
    """Run :class:`GradedBdf` on the step ends ``ends``; its values on the structured node grid."""
    solver = GradedBdf()
    solver.setup(problem, resolution, order=order, cell="auto", degree=degree)
    values, _ = solver.solve_at(ends)
    return grid_table(solver.dof_points(), values, problem.domain, resolution, degree)


@register_reference("dolfinx")
def dolfinx_reference(
    problem: Problem,
    resolution: int | None = None,
    degree: int = 2,
    dt: float | None = None,
    theta: float = 0.5,
    startup_steps: int = 2,
    stepping: str = "auto",
    order: int = REFERENCE_BDF_ORDER,
    ratio: float = REFERENCE_RATIO,
    first_step: float | None = None,
    cache: bool = True,
) -> ReferenceField:
    """A fine DOLFINx run of ``problem`` as a reference field, with its own error estimate.

    Two runs of Lagrange ``degree`` (P2) on interval / quadrilateral / hexahedron cells: the
    field is the run with ``resolution`` points, the check run has ``(resolution + 1) / 2`` points
    and half the steps; ``estimated_error`` is their max difference at the field's nodes (the
    check run evaluated between its own nodes too, :func:`grid_difference`) over all output times:
    about the error of the check run, so conservative for the field (P2 in space, order >= 2 in
    time: 4-16 times smaller).

    ``stepping``:

    * ``"graded"`` (``"auto"`` for k(T)): variable-step BDF of ``order`` (:class:`GradedBdf`,
      backward Euler first, one order more per step) on :func:`graded_times`: the first step
      ``first_step`` (default :data:`REFERENCE_FIRST_STEP_FACTOR` * (node spacing)^2, far below
      the time scale of the finest mode, so the jump of the data at ``t = 0`` is resolved), then
      steps growing by the factor ``1 + ratio``, :math:`h \\approx h_0 + r\\,t`, so that every
      step has the same relative accuracy; the check run takes every other step end. Every step
      is a Newton solve.
    * ``"uniform"`` (``"auto"`` for constant k): the theta scheme of ``fem-dolfinx``
      (``theta`` 0.5 Crank-Nicolson, Rannacher start-up of ``startup_steps`` steps) with step
      ``dt`` (default :data:`REFERENCE_DT` / 2), the check run with ``2 dt``; one factorisation.

    Defaults: ``resolution`` = 2 * :data:`REFERENCE_RESOLUTION` - 1 (801 points in 1D, 161 in 2D,
    41 in 3D). The result goes through :func:`comparison.references.cached` as ``"dolfinx"``:
    kept in memory and as ``.npz`` (written by MPI rank 0), keyed by the problem's fingerprint
    and these settings; ``cache=False`` computes it afresh and keeps nothing.
    """
    if stepping not in STEPPINGS:
        raise ValueError(f"dolfinx reference: stepping={stepping!r} is not one of {', '.join(STEPPINGS)}")
    graded = stepping == "graded" or (stepping == "auto" and not problem.is_linear)
    fine_resolution = int(resolution) if resolution is not None else 2 * REFERENCE_RESOLUTION[problem.dim] - 1
    if fine_resolution < 3 or fine_resolution % 2 == 0:
        raise ValueError(
            f"dolfinx reference: resolution={resolution!r} must be odd and at least 3 (checked against (N + 1) / 2)"
        )
    coarse_resolution = (fine_resolution + 1) // 2
    if graded:
        plan = _graded_plan(problem, fine_resolution, coarse_resolution, int(degree), int(order), float(ratio), first_step)
    else:
        plan = _uniform_plan(problem, fine_resolution, coarse_resolution, int(degree), dt, float(theta), int(startup_steps))

    def build() -> ReferenceField:
        fine, h_fine, coarse = plan.runs()
        errors = grid_difference(fine, h_fine, coarse, tuple(problem.domain.lower), int(degree))
        return ReferenceField(times=np.asarray(problem.output_times, dtype=float), tables=fine, h=h_fine,
                              estimated_error=float(errors.max()), estimated_errors=errors, **plan.fields)

    return cached("dolfinx", REFERENCE_VERSION, problem, plan.settings, build, to_arrays=ReferenceField.arrays,
                  from_arrays=lambda data: ReferenceField.from_arrays(data, **plan.fields), use=cache,
                  write=_mpi_rank() == 0)


#: Runs the fine and the check reference: the fine table, its node spacing and the check run's table.
_Runs = Callable[[], tuple[FloatArray, tuple[float, ...], FloatArray]]


@dataclass(frozen=True)
class _Plan:
    """How one reference is computed: its settings (the cache key), the :class:`ReferenceField`
    attributes besides the computed arrays, and the fine and check runs."""

    settings: dict[str, Any]
    fields: dict[str, Any]
    runs: _Runs


def _graded_plan(
    problem: Problem, fine: int, coarse: int, degree: int, order: int, ratio: float, first_step: float | None
) -> _Plan:
    """Variable-step BDF of ``order`` on :func:`graded_times`; the check run takes every other step end."""
    spacing = min(problem.domain.lengths) / (fine - 1)
    h0 = float(first_step) if first_step is not None else REFERENCE_FIRST_STEP_FACTOR * spacing**2
    ends = graded_times(tuple(problem.output_times), ratio, h0)
    method = dict(stepping="graded", bdf_order=order, ratio=ratio, first_step=h0)

    def runs() -> tuple[FloatArray, tuple[float, ...], FloatArray]:
        table, h = _graded_run(problem, fine, ends, order, degree)
        check, _ = _graded_run(problem, coarse, ends[1::2], order, degree)
        return table, h, check

    dt = float(np.max(np.diff(np.concatenate(([0.0], ends)))))
    fields = dict(_grid_fields(problem, fine, degree, dt), theta=math.nan, steps=int(ends.size), **method)
    return _Plan(dict(resolution=fine, degree=degree, **method), fields, runs)


def _uniform_plan(
    problem: Problem, fine: int, coarse: int, degree: int, dt: float | None, theta: float, startup_steps: int
) -> _Plan:
    """``fem-dolfinx``'s theta scheme with step ``dt``; the check run with ``2 dt``."""
    dt = float(dt) if dt is not None else REFERENCE_DT / 2
    run = dict(degree=degree, theta=theta, startup_steps=startup_steps)

    def runs() -> tuple[FloatArray, tuple[float, ...], FloatArray]:
        table, h = _reference_run(problem, fine, dt=dt, **run)
        check, _ = _reference_run(problem, coarse, dt=2 * dt, **run)
        return table, h, check

    steps = sum(1 for _ in rannacher_steps(time_steps(tuple(problem.output_times), dt), startup_steps, theta))
    fields = dict(_grid_fields(problem, fine, degree, dt), theta=theta, steps=steps)
    return _Plan(dict(resolution=fine, degree=degree, stepping="uniform", dt=dt, theta=theta,
                      startup_steps=startup_steps), fields, runs)


def _grid_fields(problem: Problem, resolution: int, degree: int, dt: float) -> dict[str, Any]:
    """The :class:`ReferenceField` attributes of the grid and the largest step."""
    return dict(lower=tuple(problem.domain.lower), resolution=resolution, degree=degree, dt=dt)


def _mpi_rank() -> int:
    """This process's rank in ``COMM_WORLD``: rank 0 writes the disk cache."""
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    return MPI.COMM_WORLD.rank
