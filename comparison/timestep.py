"""Time steps that fit the problem's scale: what ``dt = "auto"`` means for an implicit integrator.

An explicit method's default is a fixed fraction of its measured stability limit (the
method's own business). An implicit one (theta scheme, BDF) is stable at any step, so its
default follows the physics and the outputs (:func:`implicit_step`):

.. math::  \\Delta t = \\min\\Big(\\frac{t_1}{10},\\ \\frac{t_\\mathrm{end}}{100},\\ \\frac{\\Delta x^2}{\\alpha_\\max}\\Big)

with ``t_1`` the first output time, ``Delta x`` the spacing and ``alpha_max`` the largest
diffusivity ``k / (rho c)`` over the domain at the data's temperatures. The last term is the
diffusion time of one cell: with it, backward Euler's time error (first order) stays of the
size of a second-order spatial error, and the first output is reached in at least ten steps.
In any units: a steel plate in SI units (alpha ~ 1e-5 m^2/s, dx = 5 mm, outputs at 60 and
600 s) takes 2 s steps; the unit square with alpha = 1 at dx = 1/80 takes 1.6e-4.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: The fractions of the first output time and of the last that bound the default step.
FIRST_OUTPUT_STEPS = 10
TOTAL_STEPS = 100


def max_diffusivity(problem: Any) -> float:
    """The largest ``k / (rho c)`` over a lattice of the domain, at the initial temperatures and
    at the Dirichlet values at t = 0 (a k(T) is evaluated at both)."""
    x = problem._samples(9)
    temperatures = [problem.initial_values(x)]
    mask, values = problem.dirichlet(x, 0.0)
    if mask.any():
        temperatures += [np.full(x.shape[1], v) for v in (values[mask].min(), values[mask].max())]
    rho_c = problem.heat_capacity(x)
    alpha = max(float(np.max(problem.conductivity(T, x) / rho_c)) for T in temperatures)
    if not (math.isfinite(alpha) and alpha > 0):
        raise ValueError(f"{problem.name}: the diffusivity is {alpha!r}; cannot choose a time step")
    return alpha


def implicit_step(problem: Any, dx: float) -> float:
    """The default step of an implicit integrator on ``problem`` at spacing ``dx`` (see the module)."""
    times = problem.output_times
    return float(min(times[0] / FIRST_OUTPUT_STEPS, times[-1] / TOTAL_STEPS, dx**2 / max_diffusivity(problem)))
