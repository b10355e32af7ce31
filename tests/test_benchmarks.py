"""The benchmarks' shared helpers (benchmarks/history.py) on synthetic data: growth exponents,
verdicts, the JSON history and the ratios against the last saved run."""

from __future__ import annotations

import datetime as dt
import importlib.util
import json
import math
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "history.py"
_spec = importlib.util.spec_from_file_location("bench_history", _PATH)
history = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(history)


@pytest.mark.parametrize("p", [1.0, 1.5, 0.5, 2.0])
def test_growth_exponent_of_a_power_law(p: float) -> None:
    sizes = [1e3, 1e4, 1e5, 1e6]
    values = [3e-6 * n**p for n in sizes]
    assert history.growth_exponent(sizes, values) == pytest.approx(p, abs=1e-12)  # exact up to rounding
    assert history.extrapolate(sizes[:3], values[:3], 1e6) == pytest.approx(values[3], rel=1e-10)


def test_growth_exponent_is_the_least_squares_slope() -> None:
    # log2 n = 0, 1, 2; log2 y = 0, 2, 2: slope of the fit through (0,0), (1,2), (2,2) is 1 in log2 units
    assert history.growth_exponent([1, 2, 4], [1, 4, 4]) == pytest.approx(1.0, abs=1e-12)
    # a constant cost plus a linear one: the exponent over 1e3..1e5 lies strictly between 0 and 1
    sizes = [1e3, 1e4, 1e5]
    p = history.growth_exponent(sizes, [1.0 + n / 1e4 for n in sizes])
    assert 0.3 < p < 0.9


@pytest.mark.parametrize("sizes, values, match", [
    ([1e3], [1.0], "at least two"),
    ([1e3, 1e4], [1.0], "one value per size"),
    ([1e3, 1e3], [1.0, 2.0], "all equal"),
    ([1e3, 1e4], [1.0, 0.0], "0.0 is not a positive"),
])
def test_growth_exponent_refuses_bad_input(sizes, values, match) -> None:
    with pytest.raises(ValueError, match=match):
        history.growth_exponent(sizes, values)


def test_verdicts() -> None:
    assert history.verdict(1.14, target=1.0) == "meets"
    assert history.verdict(1.16, target=1.0) == "MISSES"  # the 0.15 of the issue
    assert history.verdict(0.84, target=1.0) == "MISSES"
    assert history.verdict(1.0, at_most=1.0) == "meets" and history.verdict(1.01, at_most=1.0) == "MISSES"
    with pytest.raises(ValueError, match="exactly one"):
        history.verdict(1.0)


def test_growth_lines_judge_targets_and_bounds_and_print_references(capsys: pytest.CaptureFixture) -> None:
    n = [1e4, 4e4, 1.6e5]
    assert history.growth_line("quadratic", n, [x**2 for x in n])[1] == "MISSES"  # 2 against 1 +- 0.15
    assert history.growth_line("sub-linear", n, [x**0.5 for x in n], at_most=1.15)[1] == "meets"  # a bound
    p, v = history.growth_line("beside", n, [x**2 for x in n], reference=True)
    assert abs(p - 2.0) < 1e-12 and v == "reference"  # a reference line has no verdict
    out = capsys.readouterr().out.splitlines()
    assert out[-1].endswith(": reference") and "target" not in out[-1]


def test_history_saves_runs_and_compares_with_the_last(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    t0 = dt.datetime(2026, 1, 1, 12, 0, tzinfo=dt.UTC)
    assert history.last_run("demo", tmp_path) is None
    history.save("demo", {"a_s": 2.0, "b": 10, "label": "x"}, tmp_path, now=t0)
    history.save("demo", {"a_s": 4.0, "b": 5}, tmp_path, now=t0 + dt.timedelta(hours=1))
    history.save("other", {"a_s": 100.0}, tmp_path, now=t0 + dt.timedelta(hours=2))
    last = history.last_run("demo", tmp_path)
    assert last["figures"] == {"a_s": 4.0, "b": 5}  # the later of the two, not the other benchmark's
    for key in ("commit", "machine", "versions", "time"):
        assert key in last
    assert "numpy" in last["versions"] and last["machine"]["cores"] >= 1
    ratios = history.ratios({"a_s": 3.0, "b": 5, "c": 1.0, "label": "y"}, last["figures"])
    assert ratios == {"a_s": pytest.approx(0.75), "b": pytest.approx(1.0)}  # only numbers in both
    assert history.ratios({"a": 1.0}, {"a": 0.0}) == {}  # no ratio to a zero
    path = history.keep("demo", {"a_s": 8.0, "b": 5}, tmp_path)
    out = capsys.readouterr().out
    assert "x  2.00" in out and "x  1.00" in out  # 8 / 4 and 5 / 5, printed
    data = json.loads(path.read_text())
    assert data["figures"]["a_s"] == 8.0 and path.stat().st_size < 4000  # one small file per run
    assert len(list(tmp_path.glob("demo-*.json"))) == 3


def test_saved_figures_are_rounded_to_six_digits(tmp_path: Path) -> None:
    path = history.save("round", {"x": math.pi * 1e-5, "y": 0.0, "z": math.inf}, tmp_path)
    figures = json.loads(path.read_text().replace("Infinity", "1e999"))["figures"]
    assert figures["x"] == pytest.approx(math.pi * 1e-5, rel=1e-6) and figures["x"] != math.pi * 1e-5
    assert figures["y"] == 0.0


@pytest.mark.parametrize("text,mib", [("16384K\n", 16.0), ("32M", 32.0), ("1G", 1024.0), ("33554432", 32.0),
                                      ("garbage", None), ("", None)])
def test_l3_size_is_read_from_the_kernels_entry(tmp_path: Path, text: str, mib: float | None) -> None:
    entry = tmp_path / "size"
    entry.write_text(text)
    assert history.l3_mib(entry) == mib
    assert history.l3_mib(tmp_path / "missing") is None  # (not Linux, or no L3: the benches then say L3_FALLBACK_MIB)
