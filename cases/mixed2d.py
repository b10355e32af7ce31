"""Case (b) of Jiang et al. (2011): the unit square with mixed boundary conditions, eqs (22)-(24).

:math:`T_t = \\alpha(T_{xx}+T_{yy})`, :math:`T(x,y,0) = -1`,

- ``mixed-2d-dirichlet`` (eq 23): T = 1 on all four sides;
- ``mixed-2d-neumann`` (eq 24): T = 1 on x = 0, x = 1, y = 0 and :math:`\\partial_y T = 0` on
  y = 1; the corners (0, 1) and (1, 1) belong to the Dirichlet sides (Dirichlet wins).

The initial data are constant, so the solution is a product of 1D decays (spec 5.2):
:math:`T = 1 - 2v_D(x)v_D(y)` and :math:`T = 1 - 2v_D(x)v_N(y)`
(:func:`cases.exact.v_dirichlet`, :func:`cases.exact.v_neumann`).
"""

from __future__ import annotations

import numpy as np

from comparison import Box, Dirichlet, Material, Neumann, Problem, register_problem

from . import exact

T_BOUNDARY = 1.0
T_INITIAL = -1.0


def _mixed(name: str, insulated_top: bool, alpha: float) -> Problem:
    alpha = float(alpha)
    v_y = exact.v_neumann if insulated_top else exact.v_dirichlet

    def exact_T(x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(2, -1)
        if t <= 0:
            return np.full(x.shape[1], T_INITIAL)
        tau = alpha * t
        return T_BOUNDARY + (T_INITIAL - T_BOUNDARY) * exact.v_dirichlet(x[0], tau) * v_y(x[1], tau)

    boundary = {"left": Dirichlet(T_BOUNDARY), "right": Dirichlet(T_BOUNDARY), "bottom": Dirichlet(T_BOUNDARY)}
    boundary["top"] = Neumann(0.0) if insulated_top else Dirichlet(T_BOUNDARY)
    which = "insulated top y = 1 (eq 24)" if insulated_top else "T = 1 on every side (eq 23)"
    return Problem(
        name=name,
        domain=Box((0.0, 0.0), (1.0, 1.0)),
        material=Material(conductivity=alpha, heat_capacity=1.0),
        boundary=boundary,
        initial=T_INITIAL,
        output_times=(0.01, 0.05, 0.1),
        exact=exact_T,
        probes={"center": (0.5, 0.5), "top-center": (0.5, 1.0)},
        lines={"y=0.5": ((0.0, 0.5), (1.0, 0.5)), "y=1": ((0.0, 1.0), (1.0, 1.0))},
        defaults={"h_factor": 1.0},
        info={
            "title": f"2D conduction, initial -1, {which} (Jiang et al. 2011, case b)",
            "equation": "T_t = alpha (T_xx + T_yy) on [0,1]^2, T(x,y,0) = -1",
            "steady": lambda x: np.full(np.asarray(x, dtype=float).reshape(2, -1).shape[1], T_BOUNDARY),
            "paper": "eqs (22)-(24), Figs 3-4",
        },
    )


@register_problem("mixed-2d-dirichlet")
def mixed_2d_dirichlet(alpha: float = 1.0) -> Problem:
    """Case (b1): T = 1 on all sides, initial -1."""
    return _mixed("mixed-2d-dirichlet", insulated_top=False, alpha=alpha)


@register_problem("mixed-2d-neumann")
def mixed_2d_neumann(alpha: float = 1.0) -> Problem:
    """Case (b2): T = 1 on left, right and bottom, zero flux on top, initial -1."""
    return _mixed("mixed-2d-neumann", insulated_top=True, alpha=alpha)
