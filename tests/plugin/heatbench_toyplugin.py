"""A tiny heatbench plugin: a finite-difference solver and a problem, found by entry points.

Installed (``pip install tests/plugin``) it adds ``toy-fd`` to ``heatbench list``; the
plugin test puts its ``.dist-info`` on the path instead, which is what an install does.
"""

from __future__ import annotations

import numpy as np

from comparison import Box, Dirichlet, Material, Problem, Solution, Solver


class ToyFD(Solver):
    """Second-order central differences in 1D, explicit Euler at half the stability limit."""

    name = "toy-fd"
    parameters = {"cfl": 0.4}
    family = "finite-difference"
    description = "1D central differences, explicit Euler (a plugin)"

    def supports(self, problem):
        if problem.dim != 1:
            return False, "toy-fd is 1D only"
        if not problem.is_linear:
            return False, "toy-fd needs a constant conductivity"
        return True, None

    def setup(self, problem, resolution, **params):
        p = self.bind(params)  # the parameters bound at construction, updated by any given here
        self.problem = problem
        self.x = np.linspace(problem.domain.lower[0], problem.domain.upper[0], resolution)
        self.dx = self.x[1] - self.x[0]
        self.alpha = problem.material.diffusivity()
        self.dt = p["cfl"] * self.dx**2 / self.alpha

    def solve(self):
        pr, x = self.problem, self.x[None, :]
        T = pr.initial_values(x)
        t, out, steps = 0.0, [], 0
        for t_out in pr.output_times:
            while t < t_out - 1e-14:
                dt = min(self.dt, t_out - t)
                lap = np.zeros_like(T)
                lap[1:-1] = (T[2:] - 2 * T[1:-1] + T[:-2]) / self.dx**2
                T = T + dt * self.alpha * lap
                t += dt
                steps += 1
                mask, values = pr.dirichlet(x, t)
                T[mask] = values[mask]
            out.append(T.copy())
        return Solution(x, np.array(pr.output_times), np.array(out), {"steps": steps})

    def expected_order(self, problem, params=None):
        return 2.0


def toy_decay() -> Problem:
    """``T = exp(-pi^2 t) sin(pi x)`` on [0, 1] with T = 0 at both ends."""
    return Problem(
        name="toy-decay",
        domain=Box((0.0,), (1.0,)),
        material=Material(1.0, 1.0),
        boundary={"left": Dirichlet(0.0), "right": Dirichlet(0.0)},
        initial=lambda x, t: np.sin(np.pi * x[0]),
        output_times=(0.05, 0.1),
        exact=lambda x, t: np.exp(-np.pi**2 * t) * np.sin(np.pi * x[0]),
        probes={"mid": (0.5,)},
        lines={"x": ((0.0,), (1.0,))},
    )
