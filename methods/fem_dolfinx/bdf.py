"""Variable-step BDF on geometrically graded steps: the time stepping of the nonlinear reference.

After the jump of the data at ``t = 0`` a fine reference needs tiny first steps and then steps
that grow with the solution's time scale. :func:`graded_times` places the step ends,
:func:`bdf_coefficients` gives the variable-step BDF weights on them, :func:`extrapolate`
the Newton predictor, and :class:`GradedBdf` marches ``fem-dolfinx``'s discretisation with
them (a separate code path: the solver ``fem-dolfinx`` is unchanged).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from comparison.problem import Problem

from . import forms
from .solver import ConvergenceError, FemDolfinx

FloatArray = npt.NDArray[np.float64]


def graded_times(output_times: tuple[float, ...], ratio: float, first_step: float) -> FloatArray:
    """Step ends graded geometrically from ``t = 0``: the step size follows :math:`h(t) = h_0 + r t`.

    With the step density :math:`1/h(t)` the step counter is
    :math:`\\sigma(t) = \\int_0^t ds/h(s) = \\ln(1 + r t/h_0)/r`; each output interval
    :math:`[t_a, t_b]` gets an even number :math:`n \\ge \\sigma(t_b) - \\sigma(t_a)` of steps, uniform
    in :math:`\\sigma`, :math:`t_j = \\sigma^{-1}(\\sigma_a + j(\\sigma_b - \\sigma_a)/n)` with
    :math:`\\sigma^{-1}(s) = h_0(e^{rs} - 1)/r`. So the steps start at about ``first_step`` after the
    jump at ``t = 0``, grow by the factor :math:`e^{r\\,\\Delta\\sigma} \\le e^r \\approx 1 + r` per step
    (:math:`\\Delta\\sigma \\le 1`: the counts are rounded up), land on every output time, and
    every other step end (``times[1::2]``) is the same grading with twice the steps: the check run.
    Returns the step ends, ``t = 0`` excluded.
    """
    r, h0 = float(ratio), float(first_step)
    if not r > 0 or not h0 > 0:
        raise ValueError(f"graded steps need ratio > 0 and first_step > 0, got ratio={ratio!r}, first_step={first_step!r}")
    sigma = lambda t: np.log1p(r * np.asarray(t, dtype=float) / h0) / r  # noqa: E731
    ends, t_a = [], 0.0
    for t_b in output_times:
        s_a, s_b = float(sigma(t_a)), float(sigma(t_b))
        n = 2 * max(1, math.ceil((s_b - s_a) / 2 - 1e-9))
        s = s_a + (s_b - s_a) * np.arange(1, n + 1) / n
        t = h0 * np.expm1(r * s) / r
        t[-1] = t_b
        ends.append(t)
        t_a = t_b
    return np.concatenate(ends)


def bdf_coefficients(times: FloatArray) -> FloatArray:
    """Variable-step BDF weights: :math:`\\dot T(t_0) \\approx \\sum_j \\alpha_j T(t_j)` for ``times`` ``t_0 > t_1 > ...``.

    :math:`\\alpha_j = \\ell_j'(t_0)`, the derivatives of the Lagrange basis on the ``q + 1`` points
    (Hairer, Norsett & Wanner, *Solving ODEs I*, III.5): :math:`\\alpha_0 = \\sum_{m>0} 1/(t_0 - t_m)`
    and, for :math:`j > 0`, :math:`\\alpha_j = \\prod_{m \\ne 0, j}(t_0 - t_m) / \\prod_{m \\ne j}(t_j - t_m)`.
    Exact for polynomials of degree ``q``: the BDF of order ``q``.
    """
    t = np.asarray(times, dtype=float)
    q = t.size - 1
    alpha = np.empty(q + 1)
    alpha[0] = np.sum(1.0 / (t[0] - t[1:]))
    for j in range(1, q + 1):
        others = np.delete(np.arange(q + 1), [0, j])
        alpha[j] = np.prod(t[0] - t[others]) / np.prod(t[j] - np.delete(t, j))
    return alpha


def extrapolate(times: FloatArray, states: list[FloatArray], t: float) -> FloatArray:
    """The polynomial through ``(times[i], states[i])`` at ``t``: the Newton predictor."""
    w = np.array([np.prod([(t - times[m]) / (times[j] - times[m]) for m in range(len(times)) if m != j])
                  for j in range(len(times))])
    return np.tensordot(w, np.asarray(states), axes=1)


class GradedBdf(FemDolfinx):
    """``fem-dolfinx``'s mesh, space, data and Newton solver with variable-step BDF on given step ends.

    Only for :func:`~methods.fem_dolfinx.reference.dolfinx_reference`; not registered. The residual
    of a step to :math:`t_{n+1}` is

    .. math:: R(T; v) = \\int c\\,\\Big(\\sum_{j=0}^{q}\\alpha_j T^{n+1-j}\\Big) v
              + \\int k(T)\\nabla T\\cdot\\nabla v - L^{n+1}(v), \\qquad T^{n+1} = T,

    with :func:`bdf_coefficients` on the last ``q + 1`` step ends; the order rises from 1 (backward
    Euler: L-stable right after the jump at ``t = 0``) by one per step up to ``order``. Every
    step, linear problems included, is a Newton solve (PETSc SNES) started from the extrapolated
    history. The solver ``fem-dolfinx`` itself is unchanged.
    """

    MAX_ORDER = 5

    def setup(self, problem: Problem, resolution: int, order: int = 3, **params: Any) -> None:
        if not 1 <= int(order) <= self.MAX_ORDER:
            raise ValueError(f"BDF order={order!r} must be 1..{self.MAX_ORDER}")
        self.order = int(order)
        super().setup(problem, resolution, **params)

    def _compile_linear(self) -> Any:  # every problem takes the Newton path here
        return self._compile_nonlinear()

    def _compile_nonlinear(self) -> tuple[Any, Any]:
        import ufl
        from dolfinx import fem
        from petsc4py import PETSc

        msh, V, dx = self.msh, self.V, self.dx
        v = ufl.TestFunction(V)
        self.alpha = [fem.Constant(msh, PETSc.ScalarType(0.0)) for _ in range(self.order + 1)]
        self.history = [fem.Function(V, name=f"T_{j}") for j in range(1, self.order + 1)]
        u = self.u
        rate = self.alpha[0] * u + sum(a * w for a, w in zip(self.alpha[1:], self.history))
        R = forms.mass(self.c, rate, v, dx) + forms.conduction(self.conductivity(u), u, v, dx)
        if self.has_load:
            R = R - self._load(u, "new", v)
        J = self._jacobian(R, 1.0)
        self._form(R)
        self._form(J)
        return R, J

    def solve_at(self, ends: FloatArray) -> tuple[FloatArray, dict[str, int]]:
        """March through the step ends ``ends``; the owned DOF values at the output times and counters."""
        problem = self.problem
        out_index = {float(t): i for i, t in enumerate(problem.output_times)}
        self.u.x.array[:] = problem.initial_values(self.x_local)
        times, states = [0.0], [self.u.x.array.copy()]
        values = np.empty((len(problem.output_times), self.n_dofs))
        iterations = 0
        for n, t in enumerate(np.asarray(ends, dtype=float)):
            q = min(self.order, n + 1)
            past = np.array(times[-q:][::-1])
            alpha = bdf_coefficients(np.concatenate(([t], past)))
            for j, a in enumerate(self.alpha):
                a.value = alpha[j] if j <= q else 0.0
            for j, w in enumerate(self.history):
                w.x.array[:] = states[-1 - j] if j < q else 0.0
            self._update_data(float(t))
            self.u.x.array[:] = extrapolate(past, states[-q:][::-1], t) if n > 0 else states[-1]
            if self.bcs:
                self._set_dirichlet(float(t))
                self.u.x.array[self.dirichlet_dofs] = self.g.x.array[self.dirichlet_dofs]
            self.newton.solve()
            snes = self.newton.solver
            reason, its = snes.getConvergedReason(), snes.getIterationNumber()
            if reason <= 0:
                raise ConvergenceError(f"dolfinx reference: Newton did not converge in the BDF{q} step to t={t:g} "
                                       f"(step {t - past[0]:g}) after {its} iterations (SNES reason {reason})")
            iterations += its
            times.append(float(t))
            states.append(self.u.x.array.copy())
            del times[: -self.order], states[: -self.order]
            i = out_index.get(float(t))
            if i is not None:
                values[i] = self._gather(self.u.x.array[: self.n_owned])
        counters = {"steps": len(ends), "dofs": int(self.n_dofs), "nonlinear_iterations": iterations}
        return values, counters

