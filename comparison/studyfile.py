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
"""

from __future__ import annotations

import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .harness import Study, run_study
from .records import EXTRA_RUN_COLUMNS, EXTRA_VALUE_COLUMNS, RUN_COLUMNS, VALUE_COLUMNS, RunResult, StudyInputError
from .registry import get_problem, get_report, list_studies
from .solver import ParameterError
from .store import Store

#: The keys a study file may have at its top level and in a group.
STUDY_KEYS = {"name", "title", "out", "default", "published", "report", "intro", "solvers", "group"}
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

    ``quick`` applies each group's ``quick`` overrides. The report writer the file names must
    be registered: an unknown one raises :class:`~comparison.registry.UnknownNameError` here,
    before anything runs or is written.
    """
    path = study_path(path) if path is not None else default_study()
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        known = ", ".join(list_studies()) or "none installed"
        raise StudyInputError(f"study {str(path)!r} is neither a file nor an installed study ({known})") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyInputError(f"study file {str(path)!r} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - STUDY_KEYS)
    if unknown:
        raise StudyInputError(f"study file {path.name}: unknown key {unknown[0]!r} (keys: {', '.join(sorted(STUDY_KEYS))})")
    report = data.get("report")
    if report is not None:
        get_report(report)  # an unregistered writer is refused before anything runs
    default_solvers = tuple(data.get("solvers", ()))
    groups = []
    for i, g in enumerate(data.get("group", [])):
        g = dict(g)
        quick_part = g.pop("quick", {})
        if quick:
            if quick_part is False:
                continue
            if isinstance(quick_part, dict):
                g.update({k: ({**g.get(k, {}), **v} if k == "params" else v) for k, v in quick_part.items()})
        if "problem" not in g:
            raise StudyInputError(f"group {i + 1} of {path.name} names no problem")
        bad = sorted(set(g) - GROUP_KEYS)
        if bad:
            raise StudyInputError(f"group {i + 1} of {path.name}: unknown key {bad[0]!r} (keys: {', '.join(sorted(GROUP_KEYS))})")
        groups.append(Group(
            name=str(g.get("name", g["problem"])), problem=str(g["problem"]),
            solvers=tuple(g.get("solvers", default_solvers)), resolutions=tuple(int(n) for n in g["resolutions"]),
            params=dict(g.get("params", {})), times=tuple(g["times"]) if "times" in g else None,
            timeout=g.get("timeout"),
        ))
    published = data.get("published")
    return StudySpec(path, str(data.get("title", path.stem)), tuple(groups),
                     (path.parent / published) if published else None, str(data.get("intro", "")),
                     report, str(data.get("name", path.stem)), data.get("out"))


def run_study_file(spec: StudySpec, store: Store, executor: str = "serial", scheduler: str | None = None,
                   progress: bool = False, workers: int | None = None) -> Study:
    """Run every group of a study into one store; unknown solvers are recorded as unavailable."""
    runs, values = [], []
    for g in spec.groups:
        problem = get_problem(g.problem)
        if g.times:
            problem = problem.with_(output_times=tuple(g.times))
        if progress:
            print(f"[{g.name}] {g.problem}: {', '.join(g.solvers)} at N = {', '.join(map(str, g.resolutions))}",
                  file=sys.stderr)
        for solver in g.solvers:  # one solver at a time, so a bad parameter spoils only its own rows
            try:
                s = run_study([problem], [solver], list(g.resolutions), g.params, executor=executor, store=store,
                              scheduler=scheduler, timeout=g.timeout, progress=progress, missing="record",
                              workers=workers)
            except (ParameterError, StudyInputError) as exc:
                failed = _failed_rows(problem.name, solver, g.resolutions, f"bad study input: {exc}")
                for row in failed.to_dict("records"):  # kept, so that `heatbench report` shows them too
                    store.save(str(row["run_id"]), RunResult(row, []))
                runs.append(failed)
                continue
            runs.append(s.runs)
            values.append(s.values)
    r = _concat(runs, RUN_COLUMNS + EXTRA_RUN_COLUMNS).drop_duplicates("run_id")
    v = _concat(values, VALUE_COLUMNS + EXTRA_VALUE_COLUMNS).drop_duplicates()
    return Study(r, v, store)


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
