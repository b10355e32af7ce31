"""Registry of solvers, problems and reference solutions.

Built-in methods and cases register themselves when their modules are imported; other
installed distributions add theirs through the entry-point groups ``heatbench.solvers``
(a :class:`~comparison.solver.Solver` subclass) and ``heatbench.problems`` (a
:class:`~comparison.problem.Problem` or a factory returning one). Everything is loaded
lazily, on the first look-up, and a module that fails to import is reported, not raised.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar, overload

from .problem import FieldFunction, Problem
from .solver import Solver

SOLVER_GROUP = "heatbench.solvers"
PROBLEM_GROUP = "heatbench.problems"

#: Packages whose ``MODULES`` list the built-in solvers and problems (imported on first look-up).
BUILTIN_MODULES: tuple[str, ...] = ("cases", "methods")

_solvers: dict[str, type[Solver]] = {}
_problems: dict[str, Callable[..., Problem]] = {}
_references: dict[str, Callable[..., FieldFunction]] = {}
_broken: dict[str, str] = {}  # solver or module name -> why it could not be loaded
_loaded = False

S = TypeVar("S", bound=type[Solver])


class UnknownNameError(KeyError):
    """An unknown solver, problem or reference; the message suggests the nearest name."""

    def __str__(self) -> str:  # KeyError quotes its argument; we want the sentence
        return str(self.args[0])


@dataclass(frozen=True)
class SolverStatus:
    """Whether a registered solver can run here, and why not."""

    name: str
    available: bool
    reason: str | None
    family: str = ""
    description: str = ""


def register_solver(cls: S) -> S:
    """Class decorator: register a :class:`Solver` subclass under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        raise TypeError(f"register_solver needs a Solver subclass, got {cls!r}")
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    old = _solvers.get(cls.name)
    if old is not None and old is not cls and f"{old.__module__}.{old.__qualname__}" != f"{cls.__module__}.{cls.__qualname__}":
        raise ValueError(f"solver name {cls.name!r} is taken by {old.__module__}.{old.__qualname__}")
    _solvers[cls.name] = cls
    return cls


@overload
def register_problem(arg: str) -> Callable[[Callable[..., Problem]], Callable[..., Problem]]: ...
@overload
def register_problem(arg: Problem) -> Problem: ...
def register_problem(arg: Any) -> Any:
    """Register a problem: ``@register_problem("name")`` on a factory, or a Problem itself."""
    if isinstance(arg, Problem):
        _problems[arg.name] = lambda: arg
        return arg
    if isinstance(arg, str):
        def decorator(factory: Callable[..., Problem]) -> Callable[..., Problem]:
            _problems[arg] = factory
            return factory
        return decorator
    raise TypeError(f"register_problem takes a name or a Problem, got {arg!r}")


def register_reference(name: str) -> Callable[[Callable[..., FieldFunction]], Callable[..., FieldFunction]]:
    """Register ``builder(problem, **options) -> field`` as the reference called ``name``."""
    def decorator(builder: Callable[..., FieldFunction]) -> Callable[..., FieldFunction]:
        _references[name] = builder
        return builder
    return decorator


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for package in BUILTIN_MODULES:
        try:
            modules = [f"{package}.{m}" for m in importlib.import_module(package).MODULES]
        except Exception as exc:
            _broken[package] = f"{type(exc).__name__}: {exc}"
            continue
        for module in modules:
            try:
                importlib.import_module(module)
            except Exception as exc:  # a broken built-in must not hide the others
                _broken[module] = f"{type(exc).__name__}: {exc}"
    for group, target in ((SOLVER_GROUP, "solver"), (PROBLEM_GROUP, "problem")):
        for ep in importlib.metadata.entry_points(group=group):
            try:
                obj = ep.load()
            except Exception as exc:
                _broken[ep.name] = f"cannot load entry point {ep.value!r}: {type(exc).__name__}: {exc}"
                continue
            try:
                if target == "solver":
                    if ep.name in _solvers and _solvers[ep.name] is obj:
                        continue
                    register_solver(obj)
                elif isinstance(obj, Problem):
                    _problems.setdefault(ep.name, lambda obj=obj: obj)
                elif callable(obj):
                    _problems.setdefault(ep.name, obj)
            except (TypeError, ValueError) as exc:
                _broken[ep.name] = str(exc)


def _unknown(kind: str, name: str, known: list[str]) -> UnknownNameError:
    near = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    hint = f"; did you mean {near[0]!r}?" if near else f"; known: {', '.join(sorted(known))}"
    return UnknownNameError(f"unknown {kind} {name!r}{hint}")


def list_solvers() -> list[str]:
    """Names of all registered solvers (available or not), sorted."""
    _load()
    return sorted(set(_solvers) | {n for n in _broken if "." not in n and n not in BUILTIN_MODULES})


def list_problems() -> list[str]:
    """Names of all registered problems, sorted."""
    _load()
    return sorted(_problems)


def get_solver(name: str) -> type[Solver]:
    """The solver class registered as ``name``."""
    _load()
    if name in _solvers:
        return _solvers[name]
    if name in _broken:
        raise UnknownNameError(f"solver {name!r} could not be loaded: {_broken[name]}")
    raise _unknown("solver", name, list(_solvers))


def get_problem(name: str, **options: Any) -> Problem:
    """Build the problem registered as ``name`` (factory ``options`` passed on)."""
    _load()
    if name not in _problems:
        raise _unknown("problem", name, list(_problems))
    problem = _problems[name](**options)
    if not isinstance(problem, Problem):
        raise TypeError(f"problem factory {name!r} returned {type(problem).__name__}, not a Problem")
    return problem


def get_reference(name: str) -> Callable[..., FieldFunction]:
    """The reference builder registered as ``name``."""
    _load()
    if name not in _references:
        raise _unknown("reference", name, list(_references))
    return _references[name]


def solver_status(name: str) -> SolverStatus:
    """Availability of a solver: importable back end, or the reason it is not."""
    _load()
    if name not in _solvers:
        reason = _broken.get(name) or "not registered"
        return SolverStatus(name, False, reason)
    cls = _solvers[name]
    ok, reason = cls.available()
    return SolverStatus(name, ok, reason, cls.family, cls.description)


def broken_modules() -> dict[str, str]:
    """Built-in modules or entry points that failed to load, with the reason."""
    _load()
    return dict(_broken)
