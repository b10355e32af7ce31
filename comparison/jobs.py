"""Jobs: problems x solvers x resolutions x parameter sweeps, validated before anything runs.

The parameters of a job are resolved here, once: the solver's defaults, then the problem's
suggestions (``problem.defaults``, e.g. the plate's ``h_factor = 1.1``), then the user's.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from .problem import Problem
from .records import LINE_SAMPLES, Job, StudyInputError
from .registry import UnknownNameError, get_problem, get_solver
from .solver import Solver


def _as_problem(p: str | Problem) -> Problem:
    if isinstance(p, Problem):
        return p
    return get_problem(p)


def _as_solver(s: str | type[Solver] | Solver, missing: str) -> tuple[str, type[Solver] | None]:
    if isinstance(s, Solver):
        return s.name, type(s)
    if isinstance(s, type) and issubclass(s, Solver):
        return s.name, s
    if not isinstance(s, str):
        raise StudyInputError(f"a solver is a name or a Solver class, got {s!r}")
    try:
        cls = get_solver(s)
    except UnknownNameError:
        if missing == "record":
            return s, None
        raise
    return s, None if cls is None else cls


def expand_params(params: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """The sweep over list values: ``{"a": [1, 2], "b": 3}`` -> ``[{a:1,b:3}, {a:2,b:3}]``."""
    params = dict(params or {})
    keys = [k for k, v in params.items() if isinstance(v, (list, tuple))]
    fixed = {k: v for k, v in params.items() if k not in keys}
    if not keys:
        return [fixed]
    return [{**fixed, **dict(zip(keys, combo))} for combo in itertools.product(*(params[k] for k in keys))]


def _solver_params(cls: type[Solver] | None, name: str, params: Mapping[str, Any] | None) -> Mapping[str, Any]:
    """The parameters meant for solver ``name``: per-solver dicts and ``name.key`` entries."""
    params = dict(params or {})
    out: dict[str, Any] = {}
    if name in params and isinstance(params[name], Mapping):
        out.update(params[name])
    for k, v in params.items():
        if "." in k:
            sname, key = k.split(".", 1)
            if sname == name:
                out[key] = v
    for k, v in params.get("*", {}).items() if isinstance(params.get("*"), Mapping) else ():
        if cls is not None and k in cls.parameters:
            out.setdefault(k, v)
    return out


def make_jobs(
    problems: Iterable[str | Problem],
    solvers: Iterable[str | type[Solver] | Solver],
    resolutions: Iterable[int],
    params: Mapping[str, Any] | None = None,
    *,
    missing: str = "raise",
    timeout: float | None = None,
    line_samples: int = LINE_SAMPLES,
) -> list[Job]:
    """Expand problems x solvers x resolutions x parameter sweeps into validated jobs.

    ``params`` maps a solver name to its parameters (list values are swept); the key
    ``"*"`` holds parameters for every solver that has them. Bad input raises before
    anything runs.
    """
    chosen = [_as_problem(p) for p in problems]
    named = [_as_solver(s, missing) for s in solvers]
    sizes = list(resolutions)
    for n in sizes:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 3:
            raise StudyInputError(f"resolution {n!r} must be an integer of at least 3")
    if not chosen or not named or not sizes:
        raise StudyInputError("a study needs at least one problem, one solver and one resolution")
    jobs = []
    for problem in chosen:
        for name, cls in named:
            registered = cls is not None and _registered(name, cls)
            sweep = expand_params(_solver_params(cls, name, params))
            for user in sweep:
                if cls is None:
                    resolved = dict(user)
                else:
                    merged = {k: v for k, v in problem.defaults.items() if k in cls.parameters}
                    merged.update(user)
                    resolved = cls.resolve(merged)
                for n in sizes:
                    jobs.append(Job(problem, name, int(n), resolved, None if registered else cls, timeout, line_samples))
    return jobs


def _registered(name: str, cls: type[Solver]) -> bool:
    try:
        return get_solver(name) is cls
    except UnknownNameError:
        return False


def registered_class(name: str) -> type[Solver] | None:
    try:
        return get_solver(name)
    except UnknownNameError:
        return None
