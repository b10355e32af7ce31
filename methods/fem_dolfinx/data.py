"""The problem's data as UFL coefficients: numbers as constants, fields at their samples.

A field of a :class:`~comparison.Problem` (a source, a boundary datum) is a number or a numpy
callable ``f(x, t)``. :class:`Datum` makes it a UFL coefficient at the two time levels of a
step: a number is one ``fem.Constant``; a callable is evaluated at its
:class:`~methods.fem_dolfinx.quadrature.Samples` (the points of a quadrature space, or the
Lagrange nodes of the FE space) into a Function ``new`` (the step's end) and ``old`` (its
start). :class:`CellMaterial` holds :math:`\\rho c(x)` and :math:`k(x, T)` at the quadrature
points of the cells, the conductivity sampled from the current temperature whenever Newton's
method asks for a residual.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from comparison.problem import Field, Problem, evaluate_field

from .quadrature import Samples, interpolation_points

FloatArray = npt.NDArray[np.float64]


class Datum:
    """A field ``f(x, t)`` as UFL coefficients ``new`` (at :math:`t^{n+1}`) and ``old`` (at :math:`t^n`).

    A number is one ``fem.Constant``, the same at both levels, and never changes. A callable
    is evaluated at ``samples`` by :meth:`update` (into ``new``); :meth:`advance` copies ``new``
    into ``old`` at the end of a step. ``version`` counts the changes of ``new``, ``old_version``
    is the version ``old`` holds: what a cached matrix that depends on the datum is keyed by.
    """

    def __init__(self, f: Field, msh: Any, samples: Samples | None) -> None:
        from dolfinx import fem
        from petsc4py import PETSc

        self.field = f
        self.samples = samples if callable(f) else None
        self.version = self.old_version = 0
        self._values: FloatArray | None = None
        if self.samples is None:
            self.new = self.old = fem.Constant(msh, PETSc.ScalarType(float(f)))  # type: ignore[arg-type]
        else:
            self.new, self.old = fem.Function(self.samples.space), fem.Function(self.samples.space)

    @property
    def varies(self) -> bool:
        """True for a callable (evaluated at every step)."""
        return self.samples is not None

    def update(self, t: float) -> bool:
        """Evaluate the field at ``t`` into ``new``; True if its values changed."""
        if self.samples is None:
            return False
        values = evaluate_field(self.field, self.samples.x, t)
        if self._values is not None and np.array_equal(values, self._values):
            return False
        self._values = values
        self.new.x.array[self.samples.dofs] = values
        self.version += 1
        return True

    def advance(self) -> None:
        """The end of a step: ``old`` takes the values of ``new``."""
        if self.samples is not None and self.old_version != self.version:
            self.old.x.array[:] = self.new.x.array
            self.old_version = self.version


class CellMaterial:
    """:math:`\\rho c(x)` and :math:`k(x, T)` at the quadrature points of the cells.

    ``c`` holds ``problem.heat_capacity`` at the points; ``k`` (and ``dk``, :math:`\\partial k/\\partial T`)
    hold ``problem.conductivity(T, x)`` at the temperature of ``u``, and ``k_old`` at that of
    ``u_old``, each sampled by :meth:`sample` (the temperature at the points by ``fem.Expression``).
    For a conductivity that does not depend on T, ``k`` is sampled once and ``k_old`` is ``k``;
    with ``conductivity=False`` (k written in UFL) only ``c`` is held.
    """

    def __init__(self, problem: Problem, samples: Samples, u: Any, u_old: Any, conductivity: bool = True) -> None:
        from dolfinx import fem

        self.problem, self.samples = problem, samples
        x = samples.x
        #: Whether ``k`` is sampled from the temperature (at every Newton iterate).
        self.temperature_dependent = conductivity and problem.has_nonlinear_conductivity
        self.c = fem.Function(samples.space, name="rho_c")
        self.c.x.array[samples.dofs] = problem.heat_capacity(x)
        self.k = fem.Function(samples.space, name="k")
        self.dk = fem.Function(samples.space, name="dk_dT")
        self.k_old = fem.Function(samples.space, name="k_old") if self.temperature_dependent else self.k
        points = interpolation_points(samples)
        self._T = fem.Function(samples.space)
        self._at_points = {"new": fem.Expression(u, points), "old": fem.Expression(u_old, points)}
        if conductivity and not self.temperature_dependent:
            self.k.x.array[samples.dofs] = problem.conductivity(np.zeros(x.shape[1]), x)

    def sample(self, level: str = "new", derivative: bool = True) -> None:
        """``k`` (and ``dk``) at the temperature of ``u`` (``level="new"``), or ``k_old`` at that of ``u_old``."""
        if not self.temperature_dependent:
            return
        self._T.interpolate(self._at_points[level])
        T, x, dofs = self._T.x.array[self.samples.dofs], self.samples.x, self.samples.dofs
        if level == "old":
            self.k_old.x.array[dofs] = self.problem.conductivity(T, x)
            return
        self.k.x.array[dofs] = self.problem.conductivity(T, x)
        if derivative:
            self.dk.x.array[dofs] = self.problem.d_conductivity(T, x)
