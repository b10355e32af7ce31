"""Case (a) of Jiang et al. (2011), the 1D slab of eqs (20)-(21), and manufactured decay problems.

- ``slab-1d``: :math:`T_t = \\alpha T_{xx}` on [0, 1], T(x,0) = T0, T(0) = T0, T(1) = TL.
- ``decay-2d`` (and :func:`decay` in 1, 2 or 3D): a sine eigenmode decaying under zero
  Dirichlet data; smooth, with an exact solution, for convergence tests.
- ``neumann-1d``: cold left end and a time-dependent outward flux on the right, exact
  :math:`T = e^{-\\mu^2 t}\\sin\\mu x`, to exercise Neumann data.
"""

from __future__ import annotations

import math

import numpy as np

from comparison import Box, Dirichlet, Material, Neumann, Problem, register_problem

from . import exact


@register_problem("slab-1d")
def slab(T0: float = 0.0, TL: float = 1.0, alpha: float = 1.0) -> Problem:
    """Case (a): the 1D slab, eqs (20)-(21) of the paper; exact series :func:`cases.exact.slab`."""
    T0, TL, alpha = float(T0), float(TL), float(alpha)

    def exact_T(x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if t <= 0:
            return np.full(x.shape[-1], T0)
        return exact.slab(x[0], t, T0, TL, alpha)

    return Problem(
        name="slab-1d",
        domain=Box((0.0,), (1.0,)),
        material=Material(conductivity=alpha, heat_capacity=1.0),
        boundary={"left": Dirichlet(T0), "right": Dirichlet(TL)},
        initial=T0,
        output_times=(0.02, 0.05, 0.1, 0.5),
        exact=exact_T,
        probes={"x=0.5": (0.5,)},
        lines={"x": ((0.0,), (1.0,))},
        info={
            "title": "1D transient conduction in a slab (Jiang et al. 2011, case a, eqs 20-21)",
            "equation": "T_t = alpha T_xx on [0, 1]; T(x,0) = T0, T(0,t) = T0, T(1,t) = TL",
            "steady": lambda x: T0 + (TL - T0) * np.asarray(x, dtype=float).reshape(1, -1)[0],
            "paper": "eqs (20)-(21), Table 1, Fig. 2",
        },
    )


def decay(
    dim: int = 2,
    modes: tuple[int, ...] | int = 1,
    alpha: float = 1.0,
    output_times: tuple[float, ...] = (0.02, 0.05, 0.1),
    name: str | None = None,
) -> Problem:
    """A decaying sine eigenmode of the unit box with T = 0 on every side.

    ``T = exp(-alpha pi^2 |m|^2 t) prod_i sin(m_i pi x_i)``; :func:`cases.exact.sine_mode`.
    """
    if dim not in (1, 2, 3):
        raise ValueError(f"decay needs dim 1, 2 or 3, got {dim!r}")
    modes = tuple(int(m) for m in np.broadcast_to(np.atleast_1d(modes), (dim,)))
    if any(m < 1 for m in modes):
        raise ValueError(f"decay modes must be positive integers, got {modes}")
    alpha = float(alpha)
    box = Box((0.0,) * dim, (1.0,) * dim)

    def field(x: np.ndarray, t: float) -> np.ndarray:
        return exact.sine_mode(np.asarray(x, dtype=float).reshape(dim, -1), t, box.lower, box.lengths, modes, alpha)

    centre = (0.5,) * dim
    if dim == 1:
        lines = {"x": ((0.0,), (1.0,))}
    else:
        mid = (0.5,) * (dim - 1)
        lines = {"x-axis": ((0.0,) + mid, (1.0,) + mid), "diagonal": ((0.0,) * dim, (1.0,) * dim)}
    rate = alpha * math.pi**2 * sum(m * m for m in modes)
    return Problem(
        name=name or f"decay-{dim}d",
        domain=box,
        material=Material(conductivity=alpha, heat_capacity=1.0),
        boundary={side: Dirichlet(0.0) for side in box.sides},
        initial=field,
        output_times=tuple(output_times),
        exact=field,
        probes={"center": centre},
        lines=lines,
        info={
            "title": f"{dim}D decaying sine mode {modes}, T = 0 on the boundary",
            "equation": f"T = exp(-{rate:.6g} t) prod sin(m_i pi x_i)",
            "steady": lambda x: np.zeros(np.asarray(x, dtype=float).reshape(dim, -1).shape[1]),
        },
    )


@register_problem("decay-2d")
def decay_2d(alpha: float = 1.0) -> Problem:
    """Unit square, T = 0 on the boundary, initial sin(pi x) sin(pi y): exact exp(-2 pi^2 t) sin sin."""
    return decay(dim=2, modes=1, alpha=alpha, output_times=(0.02, 0.05, 0.1), name="decay-2d")


@register_problem("neumann-1d")
def neumann_1d(mu: float = math.pi / 4, alpha: float = 1.0) -> Problem:
    """T(0) = 0, outward flux ``k dT/dx(1) = k mu cos(mu) exp(-alpha mu^2 t)`` at x = 1.

    Exact ``T = exp(-alpha mu^2 t) sin(mu x)``, initial ``sin(mu x)``. The default
    ``mu = pi/4`` gives a nonzero, decaying flux; ``mu = pi/2`` gives an insulated right end.
    """
    mu, alpha = float(mu), float(alpha)
    if not mu > 0:
        raise ValueError(f"neumann-1d needs mu > 0, got {mu!r}")
    k = alpha  # rho c = 1

    def field(x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(1, -1)
        return math.exp(-alpha * mu**2 * t) * np.sin(mu * x[0])

    def flux(x: np.ndarray, t: float) -> np.ndarray:
        return np.full(np.asarray(x).reshape(1, -1).shape[1], k * mu * math.cos(mu) * math.exp(-alpha * mu**2 * t))

    return Problem(
        name="neumann-1d",
        domain=Box((0.0,), (1.0,)),
        material=Material(conductivity=k, heat_capacity=1.0),
        boundary={"left": Dirichlet(0.0), "right": Neumann(flux)},
        initial=field,
        output_times=(0.1, 0.5, 1.0),
        exact=field,
        probes={"x=0.5": (0.5,), "x=1": (1.0,)},
        lines={"x": ((0.0,), (1.0,))},
        info={
            "title": "1D decay with a Dirichlet and a time-dependent Neumann end",
            "equation": f"T = exp(-alpha mu^2 t) sin(mu x), mu = {mu:.6g}",
            "steady": lambda x: np.zeros(np.asarray(x, dtype=float).reshape(1, -1).shape[1]),
        },
    )
