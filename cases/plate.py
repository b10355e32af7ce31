"""Case (c) of Jiang et al. (2011): heating of a 1 m x 1 m plate, eq (25), Table 2.

Top side y = 1 at 500 degC, the other three sides at 100 degC, initial 0 degC,
:math:`k = \\rho c = 1` (so :math:`\\alpha = 1` m^2/s). The two top corners are where a
500 degC side meets a 100 degC side; their value is the parameter ``corner_value``
(spec [A]: 100, the side value) and every side's Dirichlet field returns it there, so the
corners are the same whichever side a solver applies last.

Exact solution (spec 5.3-5.4): :math:`T = T_s + (T_t - T_s)\\theta + u`, with the steady
:math:`\\theta` of eq (25) (:func:`cases.exact.plate_theta`) and the decaying double sine
series u (:func:`cases.exact.plate_decay`).
"""

from __future__ import annotations

import numpy as np

from comparison import Box, Dirichlet, Material, Problem, register_problem

from . import exact

T_SIDE = 100.0
T_TOP = 500.0
T_INITIAL = 0.0
_EDGE = 1e-9  # points this close to a side are on it (the tolerance of Box.side_mask)


@register_problem("plate")
def plate(corner_value: float = T_SIDE) -> Problem:
    """Case (c): the heated plate; ``corner_value`` is the temperature of the two top corners."""
    corner_value = float(corner_value)

    def on_top_corner(x: np.ndarray) -> np.ndarray:
        return (x[1] >= 1.0 - _EDGE) & ((x[0] <= _EDGE) | (x[0] >= 1.0 - _EDGE))

    def top_value(x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(2, -1)
        return np.where(on_top_corner(x), corner_value, T_TOP)

    def side_value(x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(2, -1)
        return np.where(on_top_corner(x), corner_value, T_SIDE)

    def steady(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(2, -1)
        T = T_SIDE + (T_TOP - T_SIDE) * exact.plate_theta(x[0], x[1])
        return _with_boundary(x, T)

    def _with_boundary(x: np.ndarray, T: np.ndarray) -> np.ndarray:
        on_side = (x[0] <= _EDGE) | (x[0] >= 1.0 - _EDGE) | (x[1] <= _EDGE)
        on_top = x[1] >= 1.0 - _EDGE
        T = np.where(on_side, T_SIDE, T)
        T = np.where(on_top, T_TOP, T)
        return np.where(on_top_corner(x), corner_value, T)

    def exact_T(x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(2, -1)
        if t <= 0:
            return np.full(x.shape[1], T_INITIAL)
        T = T_SIDE + (T_TOP - T_SIDE) * exact.plate_theta(x[0], x[1]) + exact.plate_decay(x[0], x[1], t, T_SIDE, T_TOP)
        return _with_boundary(x, T)

    side = Dirichlet(side_value)
    return Problem(
        name="plate",
        domain=Box((0.0, 0.0), (1.0, 1.0)),
        material=Material(conductivity=1.0, heat_capacity=1.0),
        boundary={"bottom": side, "left": side, "right": side, "top": Dirichlet(top_value)},
        initial=T_INITIAL,
        output_times=(0.001, 0.01, 0.05, 0.1, 0.5, 10.0),
        exact=exact_T,
        probes={"center": (0.5, 0.5)},
        lines={"y=0.5": ((0.0, 0.5), (1.0, 0.5)), "x=0.5": ((0.5, 0.0), (0.5, 1.0))},
        defaults={"h_factor": 1.1},
        info={
            "title": "Plate heating: top 500 degC, other sides 100 degC (Jiang et al. 2011, case c)",
            "equation": "T_t = T_xx + T_yy on [0,1]^2, T(x,y,0) = 0",
            "steady": steady,
            "corner_value": corner_value,
            "paper": "eq (25), Table 2, Table 3, Fig. 5",
        },
    )
