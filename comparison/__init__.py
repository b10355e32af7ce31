"""heatbench: compare numerical methods for transient heat conduction side by side.

The public API: value objects (:class:`Box`, :class:`Material`, :class:`Region`,
:class:`Dirichlet`, :class:`Neumann`, :class:`Convection`, :class:`Radiation`,
:class:`Problem`; :func:`manufactured` builds one from an exact solution), the :class:`Solver` interface and its
:class:`Solution`, the registry (solvers, problems, references, report writers, studies),
and :func:`run_study`. The framework names no method, problem or study of its own: they
come in through the registry's entry points, heatbench's own as any plugin's.
"""

import importlib
from typing import TYPE_CHECKING, Any

#: Where each public name lives; imported on first use, so that ``import comparison`` (and the
#: command line's start-up) costs nothing until a name is used.
_WHERE = {
    **dict.fromkeys(("Annulus", "Disk", "GmshDomain", "Polygon"), "geometry"),
    "manufactured": "mms",
    **dict.fromkeys(("STEFAN_BOLTZMANN", "Box", "Convection", "Dirichlet", "Material", "Neumann", "Problem",
                     "Radiation", "Region", "evaluate_field", "line_points"), "problem"),
    **dict.fromkeys(("get_problem", "get_reference", "get_report", "get_solver", "list_problems", "list_reports",
                     "list_solvers", "list_studies", "register_problem", "register_reference", "register_report",
                     "register_solver", "solver_status"), "registry"),
    "Solution": "solution",
    **dict.fromkeys(("ParameterError", "Solver"), "solver"),
    **dict.fromkeys(("run_study", "Study"), "harness"),
}

if TYPE_CHECKING:  # for type checkers and editors: the names as if imported here
    from .geometry import Annulus, Disk, GmshDomain, Polygon
    from .harness import Study, run_study
    from .mms import manufactured
    from .problem import (
        STEFAN_BOLTZMANN,
        Box,
        Convection,
        Dirichlet,
        Material,
        Neumann,
        Problem,
        Radiation,
        Region,
        evaluate_field,
        line_points,
    )
    from .registry import (
        get_problem,
        get_reference,
        get_report,
        get_solver,
        list_problems,
        list_reports,
        list_solvers,
        list_studies,
        register_problem,
        register_reference,
        register_report,
        register_solver,
        solver_status,
    )
    from .solution import Solution
    from .solver import ParameterError, Solver

__version__ = "0.1.0"

__all__ = [
    "STEFAN_BOLTZMANN",
    "Annulus",
    "Box",
    "Convection",
    "Dirichlet",
    "Disk",
    "GmshDomain",
    "Material",
    "Neumann",
    "ParameterError",
    "Polygon",
    "Problem",
    "Radiation",
    "Region",
    "Solution",
    "Solver",
    "Study",
    "evaluate_field",
    "get_problem",
    "get_reference",
    "get_report",
    "get_solver",
    "line_points",
    "list_problems",
    "list_reports",
    "list_solvers",
    "list_studies",
    "manufactured",
    "register_problem",
    "register_reference",
    "register_report",
    "register_solver",
    "run_study",
    "solver_status",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'comparison' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
