"""Registry of solvers, problems, reference solutions and report writers.

The framework names no method, case or study: every distribution, heatbench's own
included, declares what it brings under the entry-point groups ``heatbench.solvers`` (a
:class:`~comparison.solver.Solver` subclass), ``heatbench.problems`` (a
:class:`~comparison.problem.Problem` or a factory returning one) and ``heatbench.reports``
(a report writer), and a module that is imported registers with the decorators
:func:`register_solver`, :func:`register_problem`, :func:`register_reference` and
:func:`register_report`. Everything is loaded lazily, on the first look-up, and an entry
point that fails to load is reported, not raised.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, overload

from .problem import FieldFunction, Problem
from .solver import Solver

SOLVER_GROUP = "heatbench.solvers"
PROBLEM_GROUP = "heatbench.problems"
REPORT_GROUP = "heatbench.reports"
#: Study files shipped by a distribution: name -> the path of its TOML (a ``str`` or ``Path``).
STUDY_GROUP = "heatbench.studies"

#: A report writer: ``writer(out, study, spec) -> path of the report it wrote (or None)``;
#: ``study`` is a :class:`~comparison.harness.Study`, ``spec`` the
#: :class:`~comparison.studyfile.StudySpec` that named the writer.
ReportWriter = Callable[..., Any]

_solvers: dict[str, type[Solver]] = {}
_problems: dict[str, Callable[..., Problem]] = {}
_references: dict[str, Callable[..., FieldFunction]] = {}
_reports: dict[str, ReportWriter] = {}
_broken: dict[str, str] = {}  # solver entry point -> why it could not be loaded
_broken_problems: dict[str, str] = {}
_broken_reports: dict[str, str] = {}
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


def register_report(name: str) -> Callable[[ReportWriter], ReportWriter]:
    """Register ``writer(out, study, spec)`` as the report writer called ``name``.

    A study file names its writer by this name (``report = "name"``); the writer runs after
    the generic report and returns the path of the report it wrote.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"register_report takes a non-empty name, got {name!r}")

    def decorator(writer: ReportWriter) -> ReportWriter:
        if not callable(writer):
            raise TypeError(f"report writer {name!r} is not callable: {writer!r}")
        old = _reports.get(name)
        if old is not None and old is not writer and _qualname(old) != _qualname(writer):
            raise ValueError(f"report name {name!r} is taken by {_qualname(old)}")
        _reports[name] = writer
        return writer
    return decorator


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for ep in importlib.metadata.entry_points(group=SOLVER_GROUP):
        obj = _entry_point(ep, _broken)
        if obj is None or (ep.name in _solvers and _solvers[ep.name] is obj):
            continue
        try:
            register_solver(obj)
        except (TypeError, ValueError) as exc:
            _broken[ep.name] = str(exc)
    for ep in importlib.metadata.entry_points(group=PROBLEM_GROUP):
        obj = _entry_point(ep, _broken_problems)
        if isinstance(obj, Problem):
            _problems.setdefault(ep.name, lambda obj=obj: obj)
        elif callable(obj):
            _problems.setdefault(ep.name, obj)
        elif obj is not None:
            _broken_problems[ep.name] = f"entry point {ep.value!r} is neither a Problem nor a factory"


def _load_reports() -> None:
    """Report writers load apart from solvers: a study's report may pull in plotting code."""
    _load()
    if _broken_reports.get("") == "loaded":
        return
    _broken_reports[""] = "loaded"
    for ep in importlib.metadata.entry_points(group=REPORT_GROUP):
        obj = _entry_point(ep, _broken_reports)
        if obj is None:
            continue
        if not callable(obj):
            _broken_reports[ep.name] = f"entry point {ep.value!r} is not callable"
            continue
        try:
            register_report(ep.name)(obj)
        except (TypeError, ValueError) as exc:
            _broken_reports[ep.name] = str(exc)


def _entry_point(ep: importlib.metadata.EntryPoint, broken: dict[str, str]) -> Any:
    try:
        return ep.load()
    except Exception as exc:  # a broken distribution must not hide the others
        broken[ep.name] = f"cannot load entry point {ep.value!r}: {type(exc).__name__}: {exc}"
        return None


def _unknown(kind: str, name: str, known: list[str]) -> UnknownNameError:
    near = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    hint = f"; did you mean {near[0]!r}?" if near else f"; known: {', '.join(sorted(known))}"
    return UnknownNameError(f"unknown {kind} {name!r}{hint}")


def list_solvers() -> list[str]:
    """Names of all registered solvers (available or not), sorted."""
    _load()
    return sorted(set(_solvers) | set(_broken))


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
        if name in _broken_problems:
            raise UnknownNameError(f"problem {name!r} could not be loaded: {_broken_problems[name]}")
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


def list_reports() -> list[str]:
    """Names of all registered report writers, sorted."""
    _load_reports()
    return sorted(_reports)


def get_report(name: str) -> ReportWriter:
    """The report writer registered as ``name``.

    Raises
    ------
    UnknownNameError
        For a name no installed distribution registers (the message lists the known ones).
    """
    _load_reports()
    if not isinstance(name, str):
        raise UnknownNameError(f"a report writer is named by a string, got {name!r}")
    if name in _reports:
        return _reports[name]
    if name in _broken_reports:
        raise UnknownNameError(f"report writer {name!r} could not be loaded: {_broken_reports[name]}")
    raise _unknown("report writer", name, list(_reports))


def list_studies() -> dict[str, Path]:
    """The study files that installed distributions ship, by name (entry points of
    ``heatbench.studies`` naming the path of a TOML file); broken ones are left out."""
    out: dict[str, Path] = {}
    for ep in importlib.metadata.entry_points(group=STUDY_GROUP):
        try:
            out[ep.name] = Path(ep.load())
        except Exception:  # a broken distribution must not hide the others
            continue
    return dict(sorted(out.items()))


def solver_status(name: str) -> SolverStatus:
    """Availability of a solver: importable back end, or the reason it is not."""
    _load()
    if name not in _solvers:
        return SolverStatus(name, False, _broken.get(name) or "not registered")
    cls = _solvers[name]
    ok, reason = cls.available()
    return SolverStatus(name, ok, reason, cls.family, cls.description)


def broken_modules() -> dict[str, str]:
    """Problem and report entry points that failed to load, with the reason (broken solvers
    are listed by :func:`list_solvers` and explained by :func:`solver_status`)."""
    _load_reports()
    return {**_broken_problems, **{k: v for k, v in _broken_reports.items() if k}}
