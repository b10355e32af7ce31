"""The ``heatbench`` command line: ``list``, ``run``, ``run-all``, ``report``.

Bad input (an unknown name, an impossible parameter, a non-numeric value) ends with one
line naming it and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from . import __version__
from .executors import default_workers

if TYPE_CHECKING:
    from .harness import Study
    from .studyfile import StudySpec

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
#: A run of more time steps than this (``t_end / dt``, where dt is known) is named before the
#: study starts; one of more than :data:`STEP_LIMIT` is refused unless ``--force`` is given.
STEP_NOTE = 10**6
STEP_LIMIT = 10**8


class InputError(Exception):
    """Bad command-line input; the message is the whole story."""


class Interrupted(Exception):
    """Ctrl-C during a study: the runs finished so far are in ``store``."""

    def __init__(self, store: Path) -> None:
        super().__init__(str(store))
        self.store = store


@contextmanager
def _interruptible(store: Path) -> Iterator[None]:
    """Turn Ctrl-C into :class:`Interrupted`, naming the store that keeps the finished runs."""
    try:
        yield
    except KeyboardInterrupt:
        raise Interrupted(store) from None


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (``heatbench run: error: ...``) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="heatbench",
        description="Compare numerical methods for transient heat conduction against exact solutions.",
    )
    p.add_argument("--version", action="version", version=f"heatbench {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sub.add_parser("list", help="problems and solvers, with availability",
                   description="List the registered problems and solvers, and whether each solver can run here.")

    r = sub.add_parser("run", help="run one problem with one or more solvers",
                       description="Run PROBLEM with every --solver at every --resolution and write runs.csv, "
                                   "values.csv, report.md, figures and results.sqlite into --out.")
    r.add_argument("problem", metavar="PROBLEM", nargs="?", help="a registered problem (see `heatbench list`)")
    r.add_argument("--solver", "-s", action="append", required=True, metavar="S",
                   help="a solver; repeat for more (or S1,S2)")
    r.add_argument("--resolution", "-n", action="extend", nargs="+", metavar="N",
                   help="points along the shortest edge (>= 3); several after it, comma-separated or in "
                        "another --resolution (default 21)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="a parameter for every solver that has it, or SOLVER.KEY=VALUE for one; "
                        "comma-separated values are swept (--set seed=0,1,2)")
    r.add_argument("--times", metavar="T1,T2", help="replace the problem's output times")
    r.add_argument("--out", metavar="DIR", help="output folder (default results/PROBLEM)")
    _executor_args(r)

    a = sub.add_parser("run-all", help="run a whole study (default: the installed study marked default)",
                       description="Run a study file (a registered study's name or a TOML file; default: the "
                                   "installed study marked `default = true`) and write its report into --out.")
    a.add_argument("--out", metavar="DIR", help="output folder (default: the study's `out`, else results/NAME)")
    a.add_argument("--quick", action="store_true", help="coarse resolutions and fewer seeds, for a first look")
    a.add_argument("--study", metavar="NAME|FILE", help="a registered study or a study TOML file")
    _executor_args(a, default="process" if default_workers() > 1 else "serial")

    rep = sub.add_parser("report", help="rewrite the tables and figures from a results folder",
                         description="Rewrite runs.csv, values.csv, report.md and the figures of DIR from its "
                                     "results.sqlite.")
    rep.add_argument("dir", metavar="DIR", help="a folder written by `run` or `run-all`")
    return p


def _executor_args(p: argparse.ArgumentParser, default: str = "serial") -> None:
    if default == "process":
        what = ("where runs execute (default: process, one worker per core, each run on one thread beside the "
                "others; serial runs each alone, for timings of a quiet machine)")
    else:
        what = "where runs execute (default %(default)s)"
    p.add_argument("--executor", choices=("serial", "process", "dask"), default=default, help=what)
    p.add_argument("--scheduler", metavar="ADDRESS", help="a dask scheduler address (with --executor dask)")
    p.add_argument("--workers", type=int, metavar="K",
                   help="worker processes for process/dask executors (default: the cores this process may use)")
    p.add_argument("--timeout", metavar="SECONDS", help="time limit per run (replaces a study group's own)")
    p.add_argument("--force", action="store_true",
                   help=f"start even a run of more than {STEP_LIMIT:.0e} time steps (refused otherwise) or one "
                        "that will not fit in the memory available (skipped otherwise)")
    p.add_argument("--repeats", type=int, default=None, metavar="K",
                   help="timed set-ups and solves of each run, after an untimed warm-up; the report keeps the "
                        "median and the range (default 3; 1 with --quick)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


# -- parsing helpers -------------------------------------------------------------------------
def _number_or_text(v: str) -> Any:
    s = v.strip()
    if s.lower() in {"true", "false"}:
        return s.lower() == "true"
    try:
        f = float(s)
    except ValueError:
        return s
    return int(f) if f.is_integer() and "." not in s and "e" not in s.lower() else f


def parse_sets(sets: Sequence[str], solvers: Sequence[str]) -> dict[str, Any]:
    """``["dt=1e-5", "fo-ssph.h_factor=1.1", "seed=0,1"]`` -> the ``params`` of :func:`run_study`.

    A bare key goes to every solver that has the parameter; a key no named solver has is
    an error.
    """
    from .registry import get_solver

    classes = {s: get_solver(s) for s in solvers}
    params: dict[str, dict[str, Any]] = {s: {} for s in solvers}
    for item in sets:
        if "=" not in item:
            raise InputError(f"--set {item!r} is not KEY=VALUE")
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = [_raw(p) for p in raw.split(",")]
        if len(set(parts)) < len(parts):
            print(f"heatbench: note: --set {item!r} repeats a value; each run is made once", file=sys.stderr)
            parts = _unique(parts)
        value: Any = parts if len(parts) > 1 else parts[0]
        if "." in key:
            sname, pkey = key.split(".", 1)
            if sname not in classes:
                raise InputError(f"--set {item!r}: {sname!r} is not one of the solvers of this run")
            targets = [sname]
            if pkey not in classes[sname].parameters:
                known = ", ".join(sorted(classes[sname].parameters))
                raise InputError(f"--set {item!r}: {sname} has no parameter {pkey!r} (parameters: {known})")
        else:
            pkey = key
            targets = [s for s, c in classes.items() if pkey in c.parameters]
            if not targets:
                raise InputError(f"--set {item!r}: no solver of this run has a parameter {pkey!r}")
        for s in targets:
            params[s][pkey] = value
    return params


def _raw(v: str) -> Any:
    """Leave parsing to each solver's declared parameter types; keep strings as given."""
    return v.strip()


def _unique(items: Iterable[Any]) -> list[Any]:
    """``items`` without repeats, in their first order (a run is asked for once)."""
    return list(dict.fromkeys(items))


def _resolutions(raw: Sequence[str] | None) -> list[int]:
    out = []
    for item in raw or ["21"]:
        for part in (p.strip() for p in str(item).split(",")):
            if not part:  # "5," or "5, 7"
                continue
            try:
                f = float(part)
            except ValueError:
                raise InputError(f"--resolution {part!r} is not an integer") from None
            if not f.is_integer() or f < 3:
                raise InputError(f"--resolution {part!r} must be an integer of at least 3")
            out.append(int(f))
    return _unique(out)


def _times(raw: str | None) -> tuple[float, ...] | None:
    if raw is None:
        return None
    try:
        times = tuple(float(t) for t in raw.split(",") if t.strip())
    except ValueError:
        raise InputError(f"--times {raw!r} is not a comma-separated list of numbers") from None
    if not all(math.isfinite(t) for t in times):
        raise InputError(f"--times {raw!r} must be finite numbers")
    if not times or any(t <= 0 for t in times) or any(b <= a for a, b in zip(times, times[1:])):
        raise InputError(f"--times {raw!r} must be positive and increasing")
    return times


def _timeout(raw: str | None) -> float | None:
    if raw is None:
        return None
    try:
        t = float(raw)
    except ValueError:
        raise InputError(f"--timeout {raw!r} is not a number of seconds") from None
    if not math.isfinite(t) or t <= 0:
        raise InputError(f"--timeout {raw!r} must be a positive number of seconds")
    return t


def _executor_options(args: argparse.Namespace) -> float | None:
    """Check --executor, --workers, --scheduler and --timeout together; the time limit."""
    from .executors import check_executor

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers} must be at least 1")
    if args.scheduler is not None and args.executor != "dask":
        raise InputError(f"--scheduler {args.scheduler!r} needs --executor dask (not {args.executor})")
    check_executor(args.executor, args.workers, args.scheduler)
    if args.repeats is not None and args.repeats < 1:
        raise InputError(f"--repeats {args.repeats} must be at least 1")
    return _timeout(args.timeout)


def _repeats(args: argparse.Namespace) -> int:
    """--repeats, or the reports' default (:data:`comparison.records.REPORT_REPEATS`; one for --quick)."""
    from .records import REPORT_REPEATS

    if args.repeats is not None:
        return int(args.repeats)
    return 1 if getattr(args, "quick", False) else REPORT_REPEATS


def _out_dir(raw: str | None, default: str) -> Path:
    """The output folder, checked (not created): not empty, not a file, in a folder we may write."""
    if raw is not None and not raw.strip():
        raise InputError("--out '' is empty; name a folder (default: results/NAME)")
    out = Path(raw if raw is not None else default)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} is a file, not a folder")
    existing = next((p for p in (out, *out.absolute().parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise InputError(f"--out {str(out)!r}: {str(existing)!r} is a file, not a folder")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"--out {str(out)!r}: cannot write into {str(existing)!r} (permission denied)")
    return out


def _make_dir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {str(out)!r}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"--out {str(out)!r}: cannot write into the folder (permission denied)")


def _check_steps(jobs: Sequence[Any], force: bool) -> None:
    """Name the longest run when its step count (where dt is known) is large; refuse one above
    :data:`STEP_LIMIT` unless forced."""
    from .jobs import estimated_steps
    from .timestep import fixed_step

    counted = [(steps, job) for job in jobs if (steps := estimated_steps(job)) is not None]
    if not counted:
        return
    steps, job = max(counted, key=lambda c: c[0])
    dt = job.params["dt"]
    step = fixed_step(dt, job.problem.domain.spacing(job.resolution))
    written = f"{step:g}" if not isinstance(dt, str) else f"{dt} = {step:.3g}"  # a rule C*dx^p: its value too
    what = (f"{job.solver} on {job.problem.name} at N = {job.resolution} takes about {steps:.2g} time steps "
            f"(dt = {written} to t = {job.problem.t_end:g})")
    if steps > STEP_LIMIT and not force:
        raise InputError(f"{what}, more than {STEP_LIMIT:.0e}: use a larger dt or shorter --times, or --force")
    if steps > STEP_NOTE:
        print(f"heatbench: note: {what}", file=sys.stderr)


# -- commands ---------------------------------------------------------------------------------
def cmd_list(args: argparse.Namespace) -> int:
    from .registry import broken_modules, get_problem, list_problems, list_reports, list_solvers, solver_status

    print("Problems:")
    for name in list_problems():
        try:
            p = get_problem(name)
            kinds = ", ".join(f"{part} {kind}" for part, kind in p.boundary_kinds().items())
            desc = f"{p.dim}D, t = {', '.join(f'{t:g}' for t in p.output_times)}; {p.describe()}; boundary: {kinds}"
        except Exception as exc:  # a broken factory is listed, not raised
            desc = f"cannot be built: {exc}"
        print(f"  {name:<22} {desc}")
    print("Solvers:")
    for name in list_solvers():
        st = solver_status(name)
        state = "available" if st.available else f"unavailable: {st.reason}"
        print(f"  {name:<22} {state}" + (f"  ({st.description})" if st.description and st.available else ""))
    print("Report writers:")
    for name in list_reports():
        print(f"  {name}")
    for name, why in broken_modules().items():
        print(f"  ({name} not loaded: {why})")
    return 0


def _write(out: Path, study: Study, title: str, published: Path | None = None, order: Sequence[str] | None = None,
           intro: str = "", spec: StudySpec | None = None) -> Path:
    """The generic report (``report.md``, or ``all-runs.md`` under a study's own report), then the study's."""
    from . import plots
    from .report import load_published, write_report
    from .studyfile import study_report

    meta = {"title": title, "published": _portable(published), "problems": list(order or []),
            "intro": intro, "study": _portable(spec.path if spec is not None else None),
            "study_name": spec.name if spec is not None else None}
    (out / "study.json").write_text(json.dumps(meta, indent=2) + "\n")
    own = spec is not None and spec.report is not None
    drawings = plots.Drawings()  # the generic report's figures are drawn while the study's own report is made
    report = write_report(out, study.runs, study.values, title=title, published=load_published(published),
                          store=study.store, problem_order=order, intro=intro,
                          filename="all-runs.md" if own else "report.md", drawings=drawings)
    if spec is None or not own:
        drawings.wait()
        return report
    try:
        mine = study_report(spec, out, study)
    except BaseException:
        with contextlib.suppress(Exception):  # its figures still drawn and its page written; the error is this one
            drawings.wait()
        raise
    drawings.wait()
    if mine is not None and mine.suffix == ".md":
        page = mine.with_suffix(".html")
        if not page.exists() or page.stat().st_mtime < mine.stat().st_mtime:
            from .html import markdown_page

            markdown_page(mine)  # report.html beside the study's own report.md (tables sortable, PNGs inside)
    return mine or report


def cmd_run(args: argparse.Namespace) -> int:
    from .harness import run_study
    from .jobs import make_jobs
    from .registry import get_problem, get_solver
    from .store import Store

    if args.problem is None:  # `run -n 5 7 plate`: the resolutions took the problem's name
        from .registry import list_problems

        named = [r for r in args.resolution or () if r in list_problems()]
        raise InputError("PROBLEM is missing" + (f" ({named[0]!r} was read as a --resolution; PROBLEM comes first: "
                                                 f"heatbench run {named[0]} --resolution N ...)" if named else ""))
    problem = get_problem(args.problem)
    times = _times(args.times)
    if times:
        problem = problem.with_(output_times=times)
    solvers = _unique(part for item in args.solver for part in item.split(",") if part)
    for s in solvers:
        get_solver(s)
    resolutions = _resolutions(args.resolution)
    params = parse_sets(args.sets, solvers)
    timeout = _executor_options(args)
    out = _out_dir(args.out, f"results/{args.problem}")
    # every job made and checked (parameters, steps) before anything is created or run
    _check_steps(make_jobs([problem], solvers, resolutions, params, timeout=timeout), args.force)
    root = _mpi_rank() == 0
    if root:
        _make_dir(out)
    # the store opened here and closed when the report is written (as run-all does): a connection left to the
    # garbage collector checkpoints its WAL into the file whenever it is collected, long after this command
    with contextlib.ExitStack() as stack, _interruptible(out / "results.sqlite"):
        store = stack.enter_context(Store(out / "results.sqlite")) if root else None
        study = run_study([problem], solvers, resolutions, params, executor=args.executor, store=store,
                          scheduler=args.scheduler, workers=args.workers, timeout=timeout,
                          progress=not args.no_progress, force=args.force, repeats=_repeats(args))
        if not root:
            return 0
        report = _write(out, study, f"heatbench run {args.problem}", order=[args.problem])
    _print_summary(study, report)
    return 0


def cmd_run_all(args: argparse.Namespace) -> int:
    from .store import Store
    from .studyfile import load_study, run_study_file, study_jobs

    spec = load_study(args.study, quick=args.quick)  # refuses an unregistered report writer, before anything
    timeout = _executor_options(args)
    out = _out_dir(args.out, spec.out or f"results/{spec.name}")
    _check_steps(study_jobs(spec), args.force)
    _make_dir(out)
    with Store(out / "results.sqlite") as store, _interruptible(store.path):
        start = time.perf_counter()
        study = run_study_file(spec, store, executor=args.executor, scheduler=args.scheduler,
                               progress=not args.no_progress, workers=args.workers, timeout=timeout,
                               force=args.force, repeats=_repeats(args))
        ran = time.perf_counter()
        title = spec.title + (" (quick)" if args.quick else "")
        report = _write(out, study, title, spec.published, spec.problems, spec.intro, spec)
    _print_summary(study, report, (ran - start, time.perf_counter() - ran))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from .harness import Study
    from .store import Store

    out = Path(args.dir)
    db = out / "results.sqlite"
    if not db.exists():
        raise InputError(f"{str(out)!r} holds no results.sqlite; run `heatbench run` or `run-all` into it first")
    meta = {}
    if (out / "study.json").exists():
        meta = json.loads((out / "study.json").read_text())
    spec = _study_of(meta)  # its report writer is checked before anything is written
    with Store(db) as store:
        runs = store.runs()
        wanted = None
        if (out / "runs.csv").exists():  # the runs of the last study, not everything ever stored
            import pandas as pd

            wanted = set(pd.read_csv(out / "runs.csv")["run_id"].astype(str))
            runs = runs[runs["run_id"].isin(wanted)]
        values = store.values()
        values = values[values["run_id"].isin(set(runs["run_id"]))]
        study = Study(runs, values, store)
        published = _located(meta.get("published"))
        report = _write(out, study, meta.get("title", "heatbench results"), published,
                        meta.get("problems") or None, meta.get("intro", ""), spec)
    print(f"wrote {report}")
    return 0


_ROOT = Path(__file__).resolve().parent.parent


def _study_of(meta: dict[str, Any]) -> StudySpec | None:
    """The study a results folder came from: its file where study.json says, else the installed
    study of that name (a study moved since), else None (the generic report only)."""
    from .registry import list_studies
    from .studyfile import load_study

    path = _located(meta.get("study"))
    if path is None and meta.get("study_name") in list_studies():
        path = list_studies()[meta["study_name"]]
    if path is None and meta.get("study"):
        print(f"heatbench: note: the study {meta['study']} is gone; writing the generic report only", file=sys.stderr)
    return load_study(path) if path is not None else None


def _portable(path: Path | None) -> str | None:
    """A path as stored in study.json: relative to the heatbench source tree when inside it."""
    if path is None:
        return None
    p = Path(path).resolve()
    try:
        return f"<heatbench>/{p.relative_to(_ROOT)}"
    except ValueError:
        return str(p)


def _located(stored: str | None) -> Path | None:
    if not stored:
        return None
    p = _ROOT / stored.removeprefix("<heatbench>/") if stored.startswith("<heatbench>/") else Path(stored)
    return p if p.exists() else None


def _print_summary(study: Study, report: Path, seconds: tuple[float, float] | None = None) -> None:
    """``N runs (k ok, ...); wrote REPORT``, with the seconds of the runs and of the report where given."""
    counts = study.runs["status"].value_counts().to_dict()
    took = f" (runs {seconds[0]:.0f} s, report {seconds[1]:.0f} s)" if seconds is not None else ""
    print(f"{len(study.runs)} runs ({', '.join(f'{v} {k}' for k, v in counts.items())}); wrote {report}{took}")


def _mpi_rank() -> int:
    mpi: Any = sys.modules.get("mpi4py.MPI")
    if mpi is None:
        import os

        if not any(k in os.environ for k in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMI_SIZE")):
            return 0
        try:
            from mpi4py import MPI as mpi  # noqa: N811
        except ImportError:
            return 0
    return int(mpi.COMM_WORLD.rank)


COMMANDS = {"list": cmd_list, "run": cmd_run, "run-all": cmd_run_all, "report": cmd_report}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``heatbench`` console script."""
    try:  # a Ctrl-C while the libraries load or the arguments are read is one line too
        from .records import StudyInputError
        from .registry import UnknownNameError
        from .solver import ParameterError

        args = _parser().parse_args(argv)
    except KeyboardInterrupt:
        print("heatbench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    try:
        return COMMANDS[args.command](args)
    except (InputError, UnknownNameError, ParameterError, StudyInputError) as exc:
        print(f"heatbench: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Interrupted as exc:
        print(f"heatbench: interrupted; the finished runs are kept in {exc.store} (the same command resumes)",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("heatbench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # anything else: one line, and a non-zero exit
        print(f"heatbench: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
