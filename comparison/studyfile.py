"""A study as data: a TOML file of groups (problem, solvers, resolutions, parameters).

Example (``cases/studies/jiang2011.toml``)::

    title = "..."
    published = "jiang2011-published.csv"     # the paper's tables, beside this file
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

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .harness import EXTRA_RUN_COLUMNS, RUN_COLUMNS, Study, StudyInputError, run_study
from .solver import ParameterError

DEFAULT_STUDY = Path(__file__).resolve().parent.parent / "cases" / "studies" / "jiang2011.toml"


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
    #: ``"module:function"`` called as ``function(out, study, spec)`` after the generic report,
    #: for a study's own tables and figures (the paper's Table 1, say).
    report: str | None = None

    @property
    def problems(self) -> list[str]:
        seen: list[str] = []
        for g in self.groups:
            if g.problem not in seen:
                seen.append(g.problem)
        return seen


def load_study(path: str | Path = DEFAULT_STUDY, quick: bool = False) -> StudySpec:
    """Parse a study TOML file; ``quick`` applies each group's ``quick`` overrides."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise StudyInputError(f"study file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyInputError(f"study file {str(path)!r} is not valid TOML: {exc}") from None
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
        groups.append(Group(
            name=str(g.get("name", g["problem"])), problem=str(g["problem"]),
            solvers=tuple(g.get("solvers", default_solvers)), resolutions=tuple(int(n) for n in g["resolutions"]),
            params=dict(g.get("params", {})), times=tuple(g["times"]) if "times" in g else None,
            timeout=g.get("timeout"),
        ))
    published = data.get("published")
    return StudySpec(path, str(data.get("title", path.stem)), tuple(groups),
                     (path.parent / published) if published else None, str(data.get("intro", "")),
                     data.get("report"))


def run_study_file(spec: StudySpec, store: Any, executor: str = "serial", scheduler: str | None = None,
                   progress: bool = False, workers: int | None = None) -> Study:
    """Run every group of a study into one store; unknown solvers are recorded as unavailable."""
    from .registry import get_problem

    runs, values = [], []
    for g in spec.groups:
        problem = get_problem(g.problem)
        if g.times:
            problem = problem.with_(output_times=tuple(g.times))
        if progress:
            import sys

            print(f"[{g.name}] {g.problem}: {', '.join(g.solvers)} at N = {', '.join(map(str, g.resolutions))}",
                  file=sys.stderr)
        for solver in g.solvers:  # one solver at a time, so a bad parameter spoils only its own rows
            try:
                s = run_study([problem], [solver], list(g.resolutions), g.params, executor=executor, store=store,
                              scheduler=scheduler, timeout=g.timeout, progress=progress, missing="record",
                              workers=workers)
            except (ParameterError, StudyInputError) as exc:
                runs.append(_failed_rows(problem.name, solver, g.resolutions, f"bad study input: {exc}"))
                continue
            runs.append(s.runs)
            values.append(s.values)
    r = pd.concat([x for x in runs if not x.empty], ignore_index=True) if runs else pd.DataFrame(
        columns=RUN_COLUMNS + EXTRA_RUN_COLUMNS)
    v = pd.concat([x for x in values if not x.empty], ignore_index=True) if values else pd.DataFrame()
    r = r.drop_duplicates("run_id")
    v = v.drop_duplicates()
    return Study(r, v, store)


def _failed_rows(problem: str, solver: str, resolutions: tuple[int, ...], message: str) -> pd.DataFrame:
    rows = [{"run_id": f"invalid-{problem}-{solver}-{n}", "problem": problem, "solver": solver, "resolution": n,
             "params": "{}", "status": "error", "message": message} for n in resolutions]
    return pd.DataFrame(rows, columns=RUN_COLUMNS + EXTRA_RUN_COLUMNS)


def study_report(spec: StudySpec, out: Path, study: Study) -> Path | None:
    """Call the study's own report writer, if it names one."""
    if not spec.report:
        return None
    import importlib

    module, _, func = spec.report.partition(":")
    return importlib.import_module(module).__dict__[func or "write"](out, study, spec)
