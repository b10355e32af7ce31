"""A 3D problem with an exact solution: the fundamental sine mode of the unit cube.

``cube-3d``: :math:`T_t = \\Delta T` on :math:`[0,1]^3`, T = 0 on every face, initial
:math:`\\sin\\pi x\\sin\\pi y\\sin\\pi z`, exact :math:`e^{-3\\pi^2 t}\\sin\\pi x\\sin\\pi y\\sin\\pi z`
(:func:`cases.slab.decay` with ``dim=3``).
"""

from __future__ import annotations

from comparison import Problem, register_problem

from .slab import decay


@register_problem("cube-3d")
def cube_3d(alpha: float = 1.0) -> Problem:
    """Unit cube, cold faces, decaying fundamental mode."""
    problem = decay(dim=3, modes=1, alpha=alpha, output_times=(0.01, 0.02, 0.05), name="cube-3d")
    return problem.with_(info={**problem.info, "title": "3D decaying sine mode in the unit cube, T = 0 on every face"})
