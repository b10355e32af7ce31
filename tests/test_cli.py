"""The command line: outputs, and one clear line for every kind of bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from comparison.cli import main

HEATBENCH = [sys.executable, "-m", "comparison.cli"]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*HEATBENCH, *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "slab1d", "--solver", "fem-skfem"], "did you mean 'slab-1d'"),
        (["run", "slab-1d", "--solver", "fem-skfm"], "did you mean 'fem-skfem'"),
        (["run", "slab-1d", "--solver", "fem-skfem", "-n", "2"], "--resolution '2' must be an integer of at least 3"),
        (["run", "slab-1d", "--solver", "fem-skfem", "--set", "dt=abc"], "dt='abc' is not a number"),
        (["run", "slab-1d", "--solver", "fem-skfem", "--set", "dtt=1"], "no solver of this run has a parameter 'dtt'"),
        (["run", "slab-1d", "--solver", "fem-skfem", "--times", "0.1,0.05"], "must be positive and increasing"),
        (["report", "/nonexistent/folder"], "holds no results.sqlite"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle, capsys, tmp_path):
    code = main([*args, "--out", str(tmp_path)] if args[0] == "run" else args)
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_every_command_has_help():
    for cmd in ([], ["list"], ["run"], ["run-all"], ["report"]):
        r = run_cli(*cmd, "--help")
        assert r.returncode == 0 and "usage: heatbench" in r.stdout


def test_run_writes_the_report(tmp_path):
    out = tmp_path / "decay"
    r = run_cli("run", "decay-2d", "--solver", "fem-skfem", "-n", "11", "-n", "21", "--set", "theta=0.5",
                "--set", "dt=1e-3", "--times", "0.05,0.1", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    for f in ("runs.csv", "values.csv", "report.md", "results.sqlite", "decay-2d_convergence.png"):
        assert (out / f).exists(), f
    runs = pd.read_csv(out / "runs.csv")
    assert list(runs["status"]) == ["ok", "ok"]
    # Q1 with Crank-Nicolson on a smooth field: the error falls by about 4 per halving (order 2 within 0.5)
    e = runs.sort_values("resolution")["max_error"].to_numpy()
    assert 2 ** 1.5 < e[0] / e[1] < 2 ** 2.5
    text = (out / "report.md").read_text()
    assert "### Temperature at probe `center`" in text and "t = 0.1" in text
    # `report` rewrites the same tables from the store
    (out / "report.md").unlink()
    r2 = run_cli("report", str(out))
    assert r2.returncode == 0, r2.stderr
    assert (out / "report.md").read_text() == text


def test_list_shows_availability():
    r = run_cli("list")
    assert r.returncode == 0
    assert "slab-1d" in r.stdout and "plate" in r.stdout
    assert "fem-skfem" in r.stdout and "available" in r.stdout


def test_resolutions_and_solvers_in_every_spelling(tmp_path):
    # `-n 5 7`, `-n 5 -n 7` and `-n 5,7` are the same study, as are `-s a -s b` and `-s a,b`;
    # options may come before PROBLEM when they take one value; repeats run once
    spellings = (["slab-1d", "-s", "fem-skfem", "-s", "fem-dolfinx", "-n", "5", "7"],
                 ["-s", "fem-skfem,fem-dolfinx", "slab-1d", "-n", "5", "-n", "7", "-n", "7"],
                 ["slab-1d", "-s", "fem-skfem", "-s", "fem-dolfinx", "-s", "fem-skfem", "-n", "5, 7"])
    counts = []
    for k, args in enumerate(spellings):
        out = tmp_path / str(k)
        assert main(["run", *args, "--times", "0.01", "--out", str(out), "--no-progress"]) == 0
        runs = pd.read_csv(out / "runs.csv")
        counts.append(sorted(zip(runs["solver"], runs["resolution"])))
    assert counts[0] == counts[1] == counts[2] == sorted(
        (s, n) for s in ("fem-skfem", "fem-dolfinx") for n in (5, 7))


def test_a_problem_after_resolutions_is_named_in_the_error(capsys, tmp_path):
    assert main(["run", "-s", "fem-skfem", "-n", "5", "slab-1d", "--out", str(tmp_path)]) == 2
    assert "PROBLEM comes first" in capsys.readouterr().err


# -- a study file is data: its report writer is a registered name, never code to import ----------------
DANGEROUS_STUDY = """
title = "runs shutil.rmtree if the report key were imported"
report = "shutil:rmtree"
[[group]]
problem = "slab-1d"
solvers = ["fem-skfem"]
resolutions = [5]
"""


def _snapshot(folder) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_study_naming_an_unregistered_report_writer_is_refused_and_touches_nothing(tmp_path, capsys):
    study = tmp_path / "study.toml"
    study.write_text(DANGEROUS_STUDY)
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.sqlite").write_bytes(b"not touched")
    (out / "study.json").write_text(json.dumps({"study": str(study), "title": "x"}))
    before = _snapshot(out)
    for args in (["run-all", "--study", str(study), "--out", str(out)], ["report", str(out)]):
        code = main([*args, "--no-progress"] if args[0] == "run-all" else args)
        err = capsys.readouterr().err
        assert code == 2, args
        assert "unknown report writer 'shutil:rmtree'" in err and len(err.strip().splitlines()) == 1
        assert _snapshot(out) == before  # nothing written, nothing deleted
    # a new folder is not even created
    assert main(["run-all", "--study", str(study), "--out", str(tmp_path / "new"), "--no-progress"]) == 2
    assert not (tmp_path / "new").exists()


def test_a_registered_report_writer_is_called_by_name(tmp_path):
    from comparison.registry import register_report

    calls = []

    @register_report("test-writer")
    def writer(out, study, spec):
        calls.append((spec.name, sorted(study.runs["status"])))
        path = out / "own.md"
        path.write_text("own report\n")
        return path

    study = tmp_path / "mine.toml"
    study.write_text(DANGEROUS_STUDY.replace('"shutil:rmtree"', '"test-writer"').replace("title", 'name = "mine"\ntitle'))
    out = tmp_path / "out"
    assert main(["run-all", "--study", str(study), "--out", str(out), "--no-progress"]) == 0
    assert calls == [("mine", ["ok"])]  # one run of fem-skfem at N = 5
    assert (out / "own.md").read_text() == "own report\n" and (out / "all-runs.md").exists()
