"""A study as data: a TOML file of groups (problem, solvers, resolutions, parameters).

A study file names registered things only (problems, solvers, a report writer) and never a
module to import: reading one runs no code of its own. Example::

    name = "mystudy"
    title = "..."
    out = "reports/mystudy"                   # run-all's output folder unless --out is given
    default = true                            # the study run-all runs without --study
    published = "published.csv"               # published values, beside this file
    report = "mystudy"                        # a report writer registered under this name
    solvers = ["fo-ssph", "fem-skfem"]        # the default for every group

    [[group]]
    name = "table1"
    problem = "slab-1d"
    resolutions = [21, 41, 81, 121]
    quick = { resolutions = [11, 21] }        # what --quick runs instead ("quick = false": skip)
    [group.params]
    fo-ssph = { distribution = "irregular", seed = [0, 1, 2] }

A study may define manufactured problems as data (:func:`comparison.manufactured`), named
by its groups like registered ones::

    [[problem]]
    name = "mms-robin"
    T = "exp(-t) * sin(x) * cos(y) + 2"                 # the exact solution
    domain = { box = [[0, 0], [1, 1]] }                 # or disk = {center, radius}, annulus = {center,
                                                        # inner, outer}, polygon = {vertices, holes}
    boundary = { left = "dirichlet", right = "neumann", bottom = { kind = "convection", h = 3.0 },
                 top = { kind = "radiation", emissivity = 0.8, ambient = 1.0 } }
    k = "1 + x/2"                                       # optional: a number or an expression in x, y, z, T
    heat_capacity = 1                                   # optional: a number or an expression in x, y, z
    output_times = [0.1, 0.2]
"""

from __future__ import annotations

import math
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .executors import check_executor
from .harness import Batch, Study, concurrency, plan_study, run_batches
from .jobs import check_timeout, make_jobs
from .mms import manufactured
from .problem import Problem
from .records import EXTRA_RUN_COLUMNS, EXTRA_VALUE_COLUMNS, RUN_COLUMNS, VALUE_COLUMNS, Job, RunResult, StudyInputError
from .registry import UnknownNameError, get_problem, get_report, get_solver, list_studies
from .solver import ParameterError
from .store import Store

#: The keys a study file may have at its top level and in a group.
STUDY_KEYS = {"name", "title", "out", "default", "published", "report", "intro", "solvers", "group", "problem"}
PROBLEM_KEYS = {"name", "T", "domain", "boundary", "k", "heat_capacity", "output_times", "probes"}
GROUP_KEYS = {"name", "problem", "solvers", "resolutions", "params", "times", "timeout", "quick"}


@dataclass(frozen=True)
class Group:
    """One block of a study: a problem and what to run it with."""

    name: str
    problem: str
    solvers: tuple[str, ...]
    resolutions: tuple[int, ...]
    params: dict[str, Any] = field(default_factory=dict)
    times: tuple[float, ...] | None = None
    timeout: float | None = None


@dataclass(frozen=True)
class StudySpec:
    """A parsed study file."""

    path: Path
    title: str
    groups: tuple[Group, ...]
    published: Path | None
    intro: str = ""
    #: The name of a registered report writer (:func:`comparison.registry.register_report`),
    #: called as ``writer(out, study, spec)`` after the generic report for the study's own
    #: tables and figures.
    report: str | None = None
    name: str = ""
    #: run-all's output folder when no ``--out`` is given.
    out: str | None = None
    #: The problems the study defines as data, by name (they shadow registered ones).
    defined: dict[str, Problem] = field(default_factory=dict)

    def problem(self, name: str) -> Problem:
        """A problem the study defines, else the registered one."""
        return self.defined[name] if name in self.defined else get_problem(name)

    @property
    def problems(self) -> list[str]:
        seen: list[str] = []
        for g in self.groups:
            if g.problem not in seen:
                seen.append(g.problem)
        return seen


def default_study() -> Path:
    """The installed study marked ``default = true`` (the one ``run-all`` runs without ``--study``)."""
    studies = list_studies()
    marked = [p for p in studies.values() if _is_default(p)]
    if len(marked) != 1:
        known = ", ".join(studies) or "none installed"
        raise StudyInputError(f"{'no' if not marked else 'more than one'} installed study is marked default = true; "
                              f"name one with --study NAME or FILE (studies: {known})")
    return marked[0]


def _is_default(path: Path) -> bool:
    try:
        return tomllib.loads(path.read_text()).get("default") is True
    except (OSError, tomllib.TOMLDecodeError):
        return False


def study_path(name_or_file: str | Path) -> Path:
    """A registered study's file by name, or the path itself."""
    studies = list_studies()
    if isinstance(name_or_file, str) and name_or_file in studies:
        return studies[name_or_file]
    return Path(name_or_file)


def load_study(path: str | Path | None = None, quick: bool = False) -> StudySpec:
    """Parse a study TOML file (or a registered study's name; None: the default study).

    ``quick`` applies each group's ``quick`` overrides. Every key is checked, with its type
    (a list of names, of whole resolutions, of increasing times; a table of parameters; a
    ``published`` file inside the study's folder), in both variants of every group, and the
    report writer the file names must be registered (an unknown one raises
    :class:`~comparison.registry.UnknownNameError`): all before anything runs or is written.
    """
    path = study_path(path) if path is not None else default_study()
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        known = ", ".join(list_studies()) or "none installed"
        raise StudyInputError(f"study {str(path)!r} is neither a file nor an installed study ({known})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyInputError(f"study file {str(path)!r} cannot be read: {getattr(exc, 'strerror', None) or exc}") \
            from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyInputError(f"study file {str(path)!r} is not valid TOML: {exc}") from None
    where = f"study file {path.name}"
    unknown = sorted(set(data) - STUDY_KEYS)
    if unknown:
        raise StudyInputError(f"{where}: unknown key {unknown[0]!r} (keys: {', '.join(sorted(STUDY_KEYS))})")
    for key in ("name", "title", "out", "published", "report", "intro"):
        _text(data, key, where)
    if "default" in data and not isinstance(data["default"], bool):
        raise StudyInputError(f"{where}: default = {data['default']!r} must be true or false")
    report = data.get("report")
    if report is not None:
        get_report(report)  # an unregistered writer is refused before anything runs
    default_solvers = _names(data["solvers"], f"{where}: solvers") if "solvers" in data else ()
    raw_groups = data.get("group", [])
    if not isinstance(raw_groups, list) or not raw_groups or not all(isinstance(g, dict) for g in raw_groups):
        raise StudyInputError(f"{where} has no [[group]] (each names a problem, solvers and resolutions)")
    groups = []
    for i, g in enumerate(raw_groups):
        g = dict(g)
        gwhere = f"group {i + 1} of {path.name}"
        quick_part = g.pop("quick", {})
        if quick_part is not False and not isinstance(quick_part, dict):
            raise StudyInputError(f"{gwhere}: quick = {quick_part!r} must be a table of overrides or false")
        variants = [g]
        if isinstance(quick_part, dict):
            if not isinstance(quick_part.get("params", {}), dict):
                raise StudyInputError(f"{gwhere}: quick.params must be a table")
            variants.append({**g, **{k: ({**g.get(k, {}), **v} if k == "params" else v) for k, v in quick_part.items()}})
        checked = [_group(v, gwhere + (" (quick)" if k else ""), default_solvers) for k, v in enumerate(variants)]
        if quick:
            if quick_part is False:
                continue
            groups.append(checked[-1])
        else:
            groups.append(checked[0])
    published = _published(path, data.get("published"), where)
    defined = _defined_problems(data.get("problem", []), where)
    return StudySpec(path, str(data.get("title", path.stem)), tuple(groups), published, str(data.get("intro", "")),
                     report, str(data.get("name", path.stem)), data.get("out"), defined)


def _defined_problems(tables: Any, where: str) -> dict[str, Problem]:
    """The study's ``[[problem]]`` tables as manufactured problems, each checked now."""
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise StudyInputError(f"{where}: problem must be an array of tables ([[problem]])")
    out: dict[str, Problem] = {}
    for i, t in enumerate(tables):
        pwhere = f"problem {i + 1} of {where}"
        bad = sorted(set(t) - PROBLEM_KEYS)
        if bad:
            raise StudyInputError(f"{pwhere}: unknown key {bad[0]!r} (keys: {', '.join(sorted(PROBLEM_KEYS))})")
        for key in ("name", "T", "domain", "boundary"):
            if key not in t:
                raise StudyInputError(f"{pwhere}: {key} is missing")
        _text(t, "name", pwhere)
        try:
            out[t["name"]] = manufactured(
                t["T"], _domain(t["domain"], pwhere), _kinds(t["boundary"], pwhere), k=t.get("k", 1),
                heat_capacity=t.get("heat_capacity", 1), name=t["name"],
                output_times=tuple(t.get("output_times", (0.1,))),
                probes={n: tuple(p) for n, p in dict(t.get("probes", {})).items()})
        except (ValueError, TypeError) as exc:
            raise StudyInputError(f"{pwhere} ({t['name']!r}): {exc}") from None
    return out


def _domain(spec: Any, where: str) -> Any:
    """``{box = [lower, upper]}``, ``{disk = {...}}``, ``{annulus = {...}}`` or ``{polygon = {...}}``."""
    from .geometry import Annulus, Disk, Polygon
    from .problem import Box

    kinds = {"box": lambda v: Box(tuple(v[0]), tuple(v[1])), "disk": lambda v: Disk(**v),
             "annulus": lambda v: Annulus(**v),
             "polygon": lambda v: Polygon([tuple(p) for p in v["vertices"]],
                                          [[tuple(p) for p in h] for h in v.get("holes", [])])}
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in kinds:
        raise StudyInputError(f"{where}: domain = {spec!r} must be one of {{ {' | '.join(kinds)} = ... }}")
    kind, value = next(iter(spec.items()))
    try:
        return kinds[kind](value)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise StudyInputError(f"{where}: domain {kind} = {value!r}: {exc}") from None


def _kinds(spec: Any, where: str) -> dict[str, Any]:
    """Boundary parts to ``"kind"`` or ``{ kind = ..., option = value }``."""
    if not isinstance(spec, dict):
        raise StudyInputError(f"{where}: boundary = {spec!r} must be a table (part = kind)")
    out: dict[str, Any] = {}
    for part, v in spec.items():
        if isinstance(v, str):
            out[part] = v
        elif isinstance(v, dict) and isinstance(v.get("kind"), str):
            out[part] = (v["kind"], {k: x for k, x in v.items() if k != "kind"})
        else:
            raise StudyInputError(f"{where}: boundary.{part} = {v!r} must be a kind or {{ kind = ..., h = ... }}")
    return out


def _text(table: dict[str, Any], key: str, where: str) -> None:
    if key in table and not (isinstance(table[key], str) and table[key].strip()):
        raise StudyInputError(f"{where}: {key} = {table[key]!r} must be a non-empty string")


def _names(value: Any, where: str) -> tuple[str, ...]:
    """A non-empty list of non-empty strings (a lone string is refused: it is not split into letters)."""
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v.strip() for v in value):
        raise StudyInputError(f"{where} = {value!r} must be a non-empty list of names, e.g. [\"fo-ssph\"]")
    return tuple(dict.fromkeys(v.strip() for v in value))


def _group(g: dict[str, Any], where: str, default_solvers: tuple[str, ...]) -> Group:
    """One group's table, checked key by key."""
    bad = sorted(set(g) - GROUP_KEYS)
    if bad:
        raise StudyInputError(f"{where}: unknown key {bad[0]!r} (keys: {', '.join(sorted(GROUP_KEYS))})")
    if "problem" not in g:
        raise StudyInputError(f"{where} names no problem")
    for key in ("problem", "name"):
        _text(g, key, where)
    solvers = _names(g["solvers"], f"{where}: solvers") if "solvers" in g else default_solvers
    if not solvers:
        raise StudyInputError(f"{where} names no solvers (give the group or the study a list `solvers`)")
    if "resolutions" not in g:
        raise StudyInputError(f"{where} has no resolutions (a list of whole numbers of at least 3)")
    res = g["resolutions"]
    if not isinstance(res, list) or not res or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 3 for n in res):
        raise StudyInputError(f"{where}: resolutions = {res!r} must be a non-empty list of whole numbers of at least 3")
    params = g.get("params", {})
    if not isinstance(params, dict):
        raise StudyInputError(f"{where}: params = {params!r} must be a table (solver = {{ key = value }})")
    times = None
    if "times" in g:
        t = g["times"]
        if not isinstance(t, list) or not t or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in t) \
                or any(b <= a for a, b in zip(t, t[1:])):
            raise StudyInputError(f"{where}: times = {t!r} must be a non-empty list of positive, increasing numbers")
        times = tuple(float(v) for v in t)
    try:
        timeout = check_timeout(g.get("timeout"))
    except StudyInputError as exc:
        raise StudyInputError(f"{where}: {exc}") from None
    return Group(name=str(g.get("name", g["problem"])), problem=str(g["problem"]), solvers=solvers,
                 resolutions=tuple(dict.fromkeys(res)), params=dict(params), times=times, timeout=timeout)


def _published(path: Path, published: str | None, where: str) -> Path | None:
    """The published values' file: inside the study's folder, and there."""
    if not published:
        return None
    folder = path.parent.resolve()
    target = (folder / published).resolve()
    if not target.is_relative_to(folder):
        raise StudyInputError(f"{where}: published = {published!r} is outside the study's folder {str(folder)!r}")
    if not target.is_file():
        raise StudyInputError(f"{where}: published = {published!r}: no such file beside the study")
    return path.parent / published


def run_study_file(spec: StudySpec, store: Store, executor: str = "serial", scheduler: str | None = None,
                   progress: bool = False, workers: int | None = None, timeout: float | None = None,
                   force: bool = False, repeats: int = 1) -> Study:
    """Run every group of a study into one store; unknown solvers are recorded as unavailable.

    ``timeout`` (seconds per run), if given, replaces every group's own; ``force`` starts even
    the runs that will not fit in memory; ``repeats`` times each run that many times (see
    :func:`~comparison.harness.run_study`).
    """
    timeout = check_timeout(timeout)
    check_executor(executor, workers, scheduler)
    runs, values = [], []
    batches: list[Batch] = []
    for g in spec.groups:
        problem = spec.problem(g.problem)
        if g.times:
            problem = problem.with_(output_times=tuple(g.times))
        for solver in g.solvers:  # one solver at a time, so a bad parameter spoils only its own rows
            try:
                batches.append(plan_study([problem], [solver], list(g.resolutions), _params_for(g, solver),
                                          store=store, scheduler=scheduler,
                                          timeout=timeout if timeout is not None else g.timeout, missing="record",
                                          force=force, repeats=repeats))
            except (ParameterError, StudyInputError) as exc:
                failed = _failed_rows(problem.name, solver, g.resolutions, f"bad study input: {exc}")
                for row in failed.to_dict("records"):  # kept, so that `heatbench report` shows them too
                    store.save(str(row["run_id"]), RunResult(row, []))
                runs.append(failed)
    if progress:
        todo = sum(len(b.todo) for b in batches)
        print(f"[{spec.name}] {len(spec.groups)} groups, {sum(len(b.jobs) for b in batches)} runs, {todo} to run "
              f"({executor}{'' if executor == 'serial' else f', {concurrency(executor, todo, workers, scheduler)} at once'})",
              file=sys.stderr)
    run_batches(batches, executor, workers=workers, scheduler=scheduler, progress=progress)  # one pool for them all
    for b in batches:
        s = b.study()
        runs.append(s.runs)
        values.append(s.values)
    r = _concat(runs, RUN_COLUMNS + EXTRA_RUN_COLUMNS).drop_duplicates("run_id")
    v = _concat(values, VALUE_COLUMNS + EXTRA_VALUE_COLUMNS).drop_duplicates()
    return Study(r, v, store, repeats)


def study_jobs(spec: StudySpec) -> list[Job]:
    """The jobs of every group as :func:`run_study_file` makes them (for checks before a study
    runs); a solver whose jobs cannot be made is left out: its rows will say why."""
    jobs: list[Job] = []
    for g in spec.groups:
        problem = spec.problem(g.problem)
        if g.times:
            problem = problem.with_(output_times=tuple(g.times))
        for solver in g.solvers:
            try:
                jobs += make_jobs([problem], [solver], list(g.resolutions), _params_for(g, solver), missing="record")
            except (ParameterError, StudyInputError, UnknownNameError):
                continue
    return jobs


def _params_for(g: Group, solver: str) -> dict[str, Any]:
    """The group's parameters as run for one of its solvers: a bare parameter (``dt = 1e-3``,
    meant for every solver that has it) is left out for a solver without it, unless no solver
    of the group has it (then the run says so)."""
    def has(name: str, key: str) -> bool:
        try:
            return key in get_solver(name).parameters
        except UnknownNameError:
            return False

    out = {}
    for key, value in g.params.items():
        bare = key != "*" and "." not in key and not isinstance(value, dict)
        if bare and not has(solver, key) and any(has(s, key) for s in g.solvers):
            continue
        out[key] = value
    return out


def _concat(frames: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
    """The frames one below the other; the empty table with ``columns`` when none has a row
    (a study whose every run failed has runs but no values)."""
    full = [x for x in frames if not x.empty]
    return pd.concat(full, ignore_index=True) if full else pd.DataFrame(columns=columns)


def _failed_rows(problem: str, solver: str, resolutions: tuple[int, ...], message: str) -> pd.DataFrame:
    rows = [{"run_id": f"invalid-{problem}-{solver}-{n}", "problem": problem, "solver": solver, "resolution": n,
             "params": "{}", "status": "error", "message": message} for n in resolutions]
    return pd.DataFrame(rows, columns=RUN_COLUMNS + EXTRA_RUN_COLUMNS)


def study_report(spec: StudySpec, out: Path, study: Study) -> Path | None:
    """Call the study's own report writer (a registered name), if it names one."""
    if not spec.report:
        return None
    path = get_report(spec.report)(out, study, spec)
    return Path(path) if path is not None else None
