"""Bad input: one clear line naming it and exit status 2, before anything runs (nothing is
written, no run is made)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comparison.cli import main

RUN = ["run", "slab-1d", "-n", "5", "--no-progress"]


def refused(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one line ``heatbench ARGS`` ends with; asserts exit 2 and nothing else on stderr."""
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- the particle solvers refuse impossible values when the jobs are made ------------------------------
@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ("dt=-1", "dt=-1.0 must be positive"),
        ("dt=0", "dt=0.0 must be positive"),
        ("gamma=1.5", "gamma=1.5 must be in [0, 1)"),
        ("h_factor=-1", "h_factor=-1.0 must be positive"),
        ("seed=-1", "seed=-1 must not be negative"),
        ("theta=2", "theta=2.0 must lie in [0, 1]"),
    ],
)
@pytest.mark.parametrize("solver", ["fo-ssph", "cspm", "sph-brookshaw"])
def test_particle_parameters_are_refused_before_anything_runs(solver, setting, needle, tmp_path, capsys):
    out = tmp_path / "out"
    line = refused([*RUN, "-s", solver, "--set", setting, "--out", str(out)], capsys)
    assert f"{solver}: {needle}" in line
    assert not (out / "results.sqlite").exists()  # no run was made


# -- the command line ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--times", "nan"], "--times 'nan' must be finite numbers"),
        (["--times", "0.1,inf"], "--times '0.1,inf' must be finite numbers"),
        (["--timeout", "0"], "--timeout '0' must be a positive number of seconds"),
        (["--timeout", "-1"], "--timeout '-1' must be a positive number of seconds"),
        (["--timeout", "nan"], "--timeout 'nan' must be a positive number of seconds"),
        (["--timeout", "soon"], "--timeout 'soon' is not a number of seconds"),
        (["--workers", "0"], "--workers 0 must be at least 1"),
        (["--workers", "-1", "--executor", "process"], "--workers -1 must be at least 1"),
        (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler 'tcp://127.0.0.1:8786' needs --executor dask"),
        (["--scheduler", "tcp://127.0.0.1:8786", "--executor", "process"], "needs --executor dask (not process)"),
        (["--set", "dt=1e300"], "fem-skfem: dt=1e+300 is longer than the last output time of slab-1d (t = 0.5)"),
        (["--set", "dt=1e-5", "--times", "1e6"], "about 1e+11 time steps (dt = 1e-05 to t = 1e+06), more than 1e+08"),
    ],
)
def test_bad_options_are_refused_before_anything_is_written(extra, needle, tmp_path, capsys):
    out = tmp_path / "out"
    line = refused([*RUN, "-s", "fem-skfem", "--out", str(out), *extra], capsys)
    assert needle in line, line
    assert not out.exists()  # not even the folder


def test_a_usage_error_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main([*RUN, "-s", "fem-skfem", "--workers", "many"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.strip().splitlines() == [
        "heatbench run: error: argument --workers: invalid int value: 'many' (see heatbench run --help)"]


def test_out_must_be_a_folder_we_can_write(tmp_path, capsys):
    assert "--out '' is empty" in refused([*RUN, "-s", "fem-skfem", "--out", ""], capsys)
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert f"--out {str(afile)!r} is a file, not a folder" in refused([*RUN, "-s", "fem-skfem", "--out", str(afile)],
                                                                       capsys)
    inside = afile / "sub"
    assert f"{str(afile)!r} is a file, not a folder" in refused([*RUN, "-s", "fem-skfem", "--out", str(inside)], capsys)
    line = refused([*RUN, "-s", "fem-skfem", "--out", "/proc/heatbench-out"], capsys)  # no one may create it
    assert "--out '/proc/heatbench-out': cannot create the folder" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into any folder")
def test_out_in_a_read_only_folder_is_named(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        line = refused([*RUN, "-s", "fem-skfem", "--out", str(ro / "out")], capsys)
    finally:
        ro.chmod(0o700)
    assert f"cannot write into {str(ro)!r}" in line


def test_a_long_run_is_refused_unless_forced_and_named(tmp_path, capsys, monkeypatch):
    import comparison.cli as cli

    # the limits scaled down (1e6 and 1e8 steps by default), so that the forced run is short
    monkeypatch.setattr(cli, "STEP_NOTE", 100)
    monkeypatch.setattr(cli, "STEP_LIMIT", 400)
    out = tmp_path / "out"
    args = [*RUN, "-s", "fem-skfem", "--set", "dt=1e-3", "--out", str(out)]
    what = "fem-skfem on slab-1d at N = 5 takes about 5e+02 time steps (dt = 0.001 to t = 0.5)"
    assert refused(args, capsys) == f"heatbench: error: {what}, more than 4e+02: use a larger dt or shorter --times, " \
                                    "or --force"
    assert not out.exists()
    assert main([*args, "--force"]) == 0
    assert capsys.readouterr().err.strip().splitlines() == [f"heatbench: note: {what}"]
    assert main([*RUN, "-s", "fem-skfem", "--set", "dt=1e-2", "--out", str(out)]) == 0  # 50 steps: nothing said
    assert capsys.readouterr().err == ""


def test_a_repeated_value_is_one_run_with_a_note(tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*RUN, "-s", "fem-skfem", "--set", "theta=1,1", "--times", "0.01", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.strip().splitlines() == ["heatbench: note: --set 'theta=1,1' repeats a value; each run is made once"]
    assert len(pd.read_csv(out / "runs.csv")) == 1


# -- run-all: --timeout reaches every group ------------------------------------------------------------------
TWO_GROUPS = """
title = "two groups"
solvers = ["fem-skfem"]
[[group]]
problem = "slab-1d"
resolutions = [5]
[[group]]
name = "own-limit"
problem = "slab-1d"
resolutions = [7]
timeout = 600
"""


def test_run_all_passes_timeout_to_every_group(tmp_path, capsys):
    study = tmp_path / "two.toml"
    study.write_text(TWO_GROUPS)
    out = tmp_path / "out"
    assert main(["run-all", "--study", str(study), "--out", str(out), "--timeout", "0.001", "--no-progress"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    assert list(runs["status"]) == ["timeout", "timeout"]  # the group's own 600 s is replaced too
    assert set(runs["message"]) == {"run exceeded its time limit of 0.001 s"}
    assert "--timeout '0' must be a positive" in refused(
        ["run-all", "--study", str(study), "--out", str(out), "--timeout", "0"], capsys)


# -- study files: every key of the right type, before anything runs -----------------------------------------
GOOD_GROUP = {"problem": '"slab-1d"', "solvers": '["fem-skfem"]', "resolutions": "[5]"}


def study_text(top: dict[str, str] | None = None, **group: str | None) -> str:
    keys = {**GOOD_GROUP, **group}
    lines = ['title = "t"', *(f"{k} = {v}" for k, v in (top or {}).items()), "[[group]]"]
    return "\n".join(lines + [f"{k} = {v}" for k, v in keys.items() if v is not None]) + "\n"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (study_text(solvers='"fem-skfem"'), "solvers = 'fem-skfem' must be a non-empty list of names"),
        (study_text(solvers="[]"), "solvers = [] must be a non-empty list of names"),
        (study_text(solvers="[1]"), "solvers = [1] must be a non-empty list of names"),
        (study_text({"solvers": '"abc"'}, solvers=None), "solvers = 'abc' must be a non-empty list of names"),
        (study_text(resolutions="[11.7]"), "resolutions = [11.7] must be a non-empty list of whole numbers"),
        (study_text(resolutions="[]"), "resolutions = [] must be a non-empty list"),
        (study_text(resolutions="[2]"), "resolutions = [2] must be a non-empty list of whole numbers of at least 3"),
        (study_text(resolutions='"5"'), "resolutions = '5' must be"),
        (study_text(resolutions=None), "group 1 of s.toml has no resolutions"),
        (study_text(solvers=None), "group 1 of s.toml names no solvers"),
        (study_text(problem=None), "group 1 of s.toml names no problem"),
        (study_text(problem="3"), "problem = 3 must be a non-empty string"),
        (study_text(times="[]"), "times = [] must be a non-empty list of positive, increasing numbers"),
        (study_text(times="[0.1, 0.05]"), "times = [0.1, 0.05] must be"),
        (study_text(times="[nan]"), "times = [nan] must be"),
        (study_text(time="[0.1]"), "unknown key 'time'"),
        (study_text(timeout="0"), "group 1 of s.toml: timeout=0 must be a positive number of seconds"),
        (study_text(timeout='"1"'), "timeout='1' must be a positive number"),
        (study_text(params='"dt=1"'), "params = 'dt=1' must be a table"),
        (study_text(quick="true"), "quick = True must be a table of overrides or false"),
        (study_text(quick="{ resolutions = [4.5] }"), "group 1 of s.toml (quick): resolutions = [4.5]"),
        (study_text({"published": '"../elsewhere.csv"'}), "published = '../elsewhere.csv' is outside the study's folder"),
        (study_text({"published": '"/etc/passwd"'}), "published = '/etc/passwd' is outside the study's folder"),
        (study_text({"published": '"missing.csv"'}), "published = 'missing.csv': no such file beside the study"),
        (study_text({"default": '"yes"'}), "default = 'yes' must be true or false"),
        (study_text({"intro": "1"}), "intro = 1 must be a non-empty string"),
        ('title = "no groups"\n', "study file s.toml has no [[group]]"),
    ],
)
def test_a_study_file_of_the_wrong_shape_is_refused(text, needle, tmp_path, capsys):
    (tmp_path / "elsewhere.csv").write_text("x\n")
    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "s.toml").write_text(text)
    out = tmp_path / "out"
    line = refused(["run-all", "--study", str(folder / "s.toml"), "--out", str(out), "--no-progress"], capsys)
    assert needle in line, line
    assert not out.exists()


def test_a_study_folder_is_not_a_study_file(tmp_path, capsys):
    assert "cannot be read" in refused(["run-all", "--study", str(tmp_path), "--no-progress"], capsys)


# -- the Python API --------------------------------------------------------------------------------------------
def test_a_bare_parameter_means_every_solver_that_has_it():
    from heatbench_toyplugin import ToyFD, toy_decay

    from comparison import run_study

    study = run_study([toy_decay()], [ToyFD, "fem-skfem"], [5], params={"dt": 0.05, "toy-fd": {"cfl": 0.3}})
    params = {r.solver: json.loads(r.params) for r in study.runs.itertuples()}
    assert params["fem-skfem"]["dt"] == 0.05 and "dt" not in params["toy-fd"] and params["toy-fd"]["cfl"] == 0.3
    # a solver's own value wins over the bare one, as `--set S.key` does over `--set key`
    study = run_study([toy_decay()], ["fem-skfem"], [5], params={"dt": 0.05, "fem-skfem": {"dt": 0.01}})
    assert json.loads(study.runs["params"].iloc[0])["dt"] == 0.01


@pytest.mark.parametrize(
    ("kwargs", "error", "needle"),
    [
        ({"params": {"dtt": 0.05}}, "StudyInputError", "no solver of this study has a parameter 'dtt'"),
        ({"params": {"fem-skfm": {"dt": 0.05}}}, "UnknownNameError", "did you mean 'fem-skfem'"),
        ({"params": {"fem-skfem": 0.05}}, "StudyInputError", "params['fem-skfem'] must map parameter names"),
        ({"params": {"dt": 1.0}}, "StudyInputError", "dt=1.0 is longer than the last output time of toy-decay"),
        ({"timeout": 0}, "StudyInputError", "timeout=0 must be a positive number of seconds"),
        ({"timeout": float("inf")}, "StudyInputError", "timeout=inf must be a positive number"),
        ({"workers": 0, "executor": "process"}, "StudyInputError", "workers=0 must be a whole number of at least 1"),
        ({"scheduler": "tcp://127.0.0.1:8786"}, "StudyInputError", "needs the dask executor"),
        ({"resolutions": [11.7]}, "StudyInputError", "resolution 11.7 must be an integer of at least 3"),
    ],
)
def test_bad_python_api_input_raises_before_anything_runs(kwargs, error, needle):
    from heatbench_toyplugin import toy_decay

    from comparison import run_study

    resolutions = kwargs.pop("resolutions", [5])
    with pytest.raises(Exception) as exc:
        run_study([toy_decay()], ["fem-skfem"], resolutions, **kwargs)
    assert type(exc.value).__name__ == error and needle in str(exc.value)


def test_the_same_run_asked_for_twice_is_made_once():
    from heatbench_toyplugin import ToyFD, toy_decay

    from comparison.jobs import make_jobs

    jobs = make_jobs([toy_decay()], [ToyFD, ToyFD], [11, 11], {"toy-fd": {"cfl": [0.3, 0.30]}})
    assert len(jobs) == 1


def test_a_bare_parameter_in_a_study_group_goes_to_the_solvers_that_have_it(tmp_path, monkeypatch, capsys):
    from heatbench_toyplugin import ToyFD

    from comparison import registry

    class NoStep(ToyFD):
        name = "toy-no-dt"

    monkeypatch.setitem(registry._solvers, NoStep.name, NoStep)  # registered for this test only
    study = tmp_path / "s.toml"
    out = tmp_path / "out"
    text = ('title = "t"\n[[group]]\nproblem = "slab-1d"\nsolvers = ["fem-skfem", "toy-no-dt"]\nresolutions = [5]\n'
            "times = [0.05]\n")
    study.write_text(text + "params = { dt = 1e-2 }\n")
    assert main(["run-all", "--study", str(study), "--out", str(out), "--no-progress"]) == 0
    runs = pd.read_csv(out / "runs.csv").set_index("solver")
    assert list(runs["status"]) == ["ok", "ok"]
    assert json.loads(runs.loc["fem-skfem", "params"])["dt"] == 0.01 and "dt" not in runs.loc["toy-no-dt", "params"]
    study.write_text(text + "params = { dtt = 1e-2 }\n")  # no solver of the group has it: each row says so
    assert main(["run-all", "--study", str(study), "--out", str(out), "--no-progress"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    assert list(runs["status"]) == ["error", "error"]
    assert all("no solver of this study has a parameter 'dtt'" in m for m in runs["message"])


# -- property: whatever the command line or the study file, exit 0 or 2, never a traceback ----------------------
def _stub_studies(monkeypatch, calls: list) -> None:
    """The studies replaced by a record of the call: what is checked is everything before running."""
    from comparison import cli, harness, studyfile
    from comparison.harness import Study
    from comparison.records import EXTRA_RUN_COLUMNS, EXTRA_VALUE_COLUMNS, RUN_COLUMNS, VALUE_COLUMNS

    def empty(*args, **kwargs):
        calls.append(kwargs)
        return Study(pd.DataFrame(columns=RUN_COLUMNS + EXTRA_RUN_COLUMNS),
                     pd.DataFrame(columns=VALUE_COLUMNS + EXTRA_VALUE_COLUMNS), None)

    monkeypatch.setattr(harness, "run_study", empty)
    monkeypatch.setattr(studyfile, "run_study_file", empty)
    monkeypatch.setattr(cli, "_write", lambda out, *a, **k: out / "report.md")


def _exit_code(args: list[str]) -> int:
    try:
        return main(args)
    except SystemExit as exc:  # argparse's usage errors
        return int(exc.code or 0)


VALUE = st.one_of(st.sampled_from(["", "0", "-1", "nan", "inf", "-inf", "1e300", "1e-3", "0.05", "abc", "0,0",
                                   "3", "5,7", "1,", ",", "=", "1e6", "true", "auto", "None", "2,1", "11.7"]),
                  st.text(alphabet="0123456789.,-=e naif", max_size=6))
KEY = st.sampled_from(["dt", "theta", "seed", "gamma", "h_factor", "degree", "fem-skfem.dt", "fo-ssph.gamma",
                       "nope", "fem-skfm.dt", ""])
OPTION = st.one_of(
    st.tuples(st.sampled_from(["--times", "--timeout", "--workers", "-n", "--scheduler"]), VALUE),
    st.tuples(st.just("--set"), st.builds(lambda k, v: f"{k}={v}", KEY, VALUE)),
    st.tuples(st.just("--solver"), st.sampled_from(["fem-skfem", "fo-ssph", "fo-ssph,cspm", "nope", ""])),
    st.tuples(st.just("--executor"), st.sampled_from(["serial", "process", "dask", "threads"])),
    st.tuples(st.just("--out"), st.sampled_from(["", "{tmp}/out", "{tmp}/afile", "{tmp}/afile/x", "/proc/hb"])),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(problem=st.sampled_from(["slab-1d", "plate", "slab1d", ""]), options=st.lists(OPTION, max_size=5))
def test_any_command_line_exits_0_or_2_without_a_traceback(problem, options, monkeypatch, capsys):
    tmp = Path(tempfile.mkdtemp())
    (tmp / "afile").write_text("x")
    _stub_studies(monkeypatch, [])
    args = ["run", problem, "--no-progress"]
    if not any(o == "--solver" for o, _ in options):
        args += ["--solver", "fem-skfem"]
    if not any(o == "--out" for o, _ in options):
        args += ["--out", str(tmp / "out")]
    for opt, value in options:
        args.append(f"{opt}={value.format(tmp=tmp)}")
    code = _exit_code(args)
    err = capsys.readouterr().err
    assert code in (0, 2), (args, err)
    assert "Traceback" not in err, (args, err)
    if code == 2:
        assert err.strip().splitlines()[-1].startswith("heatbench"), (args, err)
    shutil.rmtree(tmp)


STUDY_VALUE = st.sampled_from(['"slab-1d"', '["fem-skfem"]', '"fem-skfem"', "[5]", "[11.7]", "[]", "[2]", "5", "true",
                               "false", '"abc"', "[0.1, 0.05]", "[0.05]", "0", "-1", "1.5", '{ dt = 1e-3 }',
                               '{ fem-skfem = { dt = 1e-3 } }', '{ resolutions = [7] }', '"../x.csv"', '"x.csv"',
                               "nan", '{ fo-sph = { dt = 1 } }', '{ dtt = 1 }'])
STUDY_KEY = st.sampled_from(["name", "problem", "solvers", "resolutions", "params", "times", "timeout", "quick",
                             "time", "solver"])
TOP_KEY = st.sampled_from(["title", "name", "out", "default", "published", "report", "intro", "solvers", "extra"])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(top=st.dictionaries(TOP_KEY, STUDY_VALUE, max_size=3),
       groups=st.lists(st.dictionaries(STUDY_KEY, STUDY_VALUE, max_size=6), max_size=2), quick=st.booleans())
def test_any_study_file_exits_0_or_2_without_a_traceback(top, groups, quick, monkeypatch, capsys):
    tmp = Path(tempfile.mkdtemp())
    (tmp / "x.csv").write_text("table,case\n")
    top.pop("out", None)  # the output folder stays in tmp
    lines = [f"{k} = {v}" for k, v in top.items()]
    for g in groups:
        lines += ["[[group]]", *(f"{k} = {v}" for k, v in g.items())]
    (tmp / "s.toml").write_text("\n".join(lines) + "\n")
    calls: list = []
    _stub_studies(monkeypatch, calls)
    args = ["run-all", "--study", str(tmp / "s.toml"), "--out", str(tmp / "out"), "--no-progress"]
    code = _exit_code(args + (["--quick"] if quick else []))
    err = capsys.readouterr().err
    assert code in (0, 2), err
    assert "Traceback" not in err, err
    assert (code == 0) == bool(calls)  # a refused study runs nothing
    shutil.rmtree(tmp)
