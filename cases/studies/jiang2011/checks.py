"""The checks of the reproduction: the tables and the tolerances -> a list of :class:`~comparison.checks.Check`.

Each check sets one number of ours against the paper's, the method spec's printed digits
or a closed form. The tolerances are data (:class:`Tolerances`): :data:`FULL` for the
study at the paper's resolutions, :data:`QUICK` for the quick study at N = 11 and 21. The
report's summary states them, and ``tests/test_paper.py`` holds the report to them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from comparison.checks import Check
from comparison.query import RunQuery, finest

from .tables import (
    METHOD_NAMES,
    MIXED,
    PAPER_N,
    SPEC_MIXED,
    SPEC_PLATE_EXACT,
    SPEC_STEADY,
    SPEC_TABLE1_FIT,
    STEADY_X,
    T2_TIMES,
    closed_form_steady,
    nonlinear_problems,
    published_values,
    table2_exact,
    table2_resolution,
)
from .text import text


@dataclass(frozen=True)
class Tolerances:
    """How close ours must be for a check to count as reproduced."""

    plate_paper: float  # |ours - paper| of FO-SSPH and EFG at the centre, degC, t <= 0.5
    plate_exact: float  # |ours - exact| at the centre, degC, every method meeting its order
    steady_paper: float  # |ours - paper| at t = 10, degC (FO-SSPH, EFG)
    steady_transient: float  # |T(10) - T(5)|, degC
    fit_alpha: float  # our fit of the paper's Table 1 against the spec's alpha
    fit_C_rel: float  # ... and relative C
    exact_abs: float  # our exact solutions against the spec's printed digits
    nonlinear_steady: float  # FO-SSPH at t = 2 against the closed-form steady state
    mixed_line: float  # max |FO-SSPH - exact| on the paper's profile lines


FULL = Tolerances(plate_paper=0.1, plate_exact=0.2, steady_paper=0.05, steady_transient=1e-6,
                  fit_alpha=0.01, fit_C_rel=0.02, exact_abs=1e-5, nonlinear_steady=2e-3, mixed_line=0.02)
#: The quick study runs at N = 11 and 21, not the paper's 81: the comparisons with the
#: paper's 81 x 81 values hold only to what a 21 x 21 discretisation gives.
QUICK = Tolerances(plate_paper=3.0, plate_exact=3.0, steady_paper=0.5, steady_transient=1e-6,
                   fit_alpha=0.01, fit_C_rel=0.02, exact_abs=1e-5, nonlinear_steady=2e-2, mixed_line=0.1)
#: Solvers whose Laplacian is the two-pass split (G G): their plate keeps a slow checkerboard mode.
SPLIT = ("fo-ssph", "sph")


# == Table 1 ======================================================================================
def table1_checks(t1: pd.DataFrame, fit: pd.DataFrame, tol: Tolerances) -> list[Check]:
    """The paper's Ae against the range of our draws, and our fit of the paper's Table 1 against spec 4.1's."""
    fo = t1[(t1["solver"] == "fo-ssph") & t1["paper"].notna()]
    checks = [_inside_draws(r) for r in fo.itertuples() if r.seeds != 0]
    for r in fit[(fit["solver"] == "fo-ssph") & (fit["source"] == "paper")].itertuples():
        a, c = SPEC_TABLE1_FIT[round(r.t, 12)]
        rounding = 0.5 * 10 ** (math.floor(math.log10(c)) - 1) / c  # half a unit of the last printed digit
        checks += [Check("Table 1", f"fit of the paper's Table 1 at t = {r.t:g}: alpha against spec 4.1", r.alpha, a,
                         tol.fit_alpha + 0.005),
                   Check("Table 1", f"fit of the paper's Table 1 at t = {r.t:g}: C against spec 4.1", r.C, c,
                         tol.fit_C_rel + rounding, relative=True)]
    return checks


def _inside_draws(r: tuple) -> Check:
    """Inside the range of our draws: 0; outside: the factor by which it lies outside, minus 1."""
    outside = max(r.min / r.paper, r.paper / r.max, 1.0) - 1.0 if r.paper > 0 and r.max > 0 else math.inf
    return Check("Table 1", f"FO-SSPH irregular, N = {r.N}, t = {r.t:g}: the paper's Ae {r.paper:.3e} against the "
                 f"range [{r.min:.2e}, {r.max:.2e}] of our {r.seeds} draws (factor outside it, minus 1)",
                 outside, 0.0, 0.0, expected=False,
                 short=f"N = {r.N}, t = {r.t:g}: paper {r.paper:.2e} outside our [{r.min:.2e}, {r.max:.2e}]",
                 why=text("why-table1-draws"))


# == Figure 3 =====================================================================================
def figure3_checks(q: RunQuery, errors: pd.DataFrame, tol: Tolerances) -> list[Check]:
    """FO-SSPH along the paper's profile lines against the exact solution; our exact values against spec 5.2."""
    checks = []
    for problem, line, _ in MIXED:
        fo = errors[(errors["problem"] == problem) & (errors["solver"] == "fo-ssph")]
        if not fo.empty:
            worst = fo.loc[fo["max_abs_error"].idxmax()]
            checks.append(Check("Figure 3", f"{problem}: max abs(FO-SSPH - exact) along {line}, N = {int(worst['N'])}, "
                                "t = 0.01-0.1", float(worst["max_abs_error"]), 0.0, tol.mixed_line))
    for (problem, probe), ref in SPEC_MIXED.items():
        ok = q.ok(problem)
        if not ok.empty:
            rid = ok["run_id"].iloc[0]
            checks += [Check("Figure 3", f"{problem}: exact T at {probe}, t = {t:g} against spec 5.2",
                             q.probe(rid, probe, t, "exact"), v, tol.exact_abs) for t, v in ref.items()]
    return checks


# == Table 2 ======================================================================================
def table2_checks(t2: pd.DataFrame, published: pd.DataFrame | None, tol: Tolerances) -> list[Check]:
    """The plate centre against the paper's and the exact values, the steady stand-in settled, and our exact
    values against spec 4.3's digits."""
    if t2.empty:
        return []
    n = table2_resolution(t2)
    at_n = t2[t2["N"] == n]
    pub = published_values(published, table=2)
    exact = table2_exact(t2)
    checks = []
    for solver, method in (("fo-ssph", "fo-ssph"), ("efg", "efg"), ("fem-dolfinx", "fem"), ("fem-skfem", "fem")):
        r = at_n[at_n["solver"] == solver]
        if not r.empty:
            checks += _centre_checks(r.iloc[0], method, n, pub, exact, tol)
    for t in T2_TIMES[1:]:
        checks.append(Check("Table 2", f"exact centre T at t = {t:g} s against spec 4.3", exact[t], SPEC_PLATE_EXACT[t],
                            tol.exact_abs * max(1.0, abs(SPEC_PLATE_EXACT[t])) if t >= 0.05 else tol.exact_abs))
    return checks


def _centre_checks(r: pd.Series, method: str, n: int, pub: dict, exact: dict[float, float],
                   tol: Tolerances) -> list[Check]:
    """One solver's centre at N = n against the paper's method ``method`` and the exact values."""
    solver = r["solver"]
    checks = []
    for t in T2_TIMES[1:]:
        p = pub.get((solver, PAPER_N["plate"], t), math.nan)
        if np.isfinite(p):
            ours = float(r[f"T({t:g})"])
            checks.append(Check("Table 2", f"{solver} centre T at t = {t:g} s (N = {n}) against the paper's "
                                f"{METHOD_NAMES[method]}", ours, p, tol.steady_paper if t == 10.0 else tol.plate_paper,
                                expected=method != "fem",
                                why=text("why-table2-fem") if method == "fem" else "",
                                short=f"{solver} at t = {t:g} s: ours {ours:.2f}, paper {p:g}"))
    for t in T2_TIMES[1:]:
        checks.append(Check("Table 2", f"{solver} centre T at t = {t:g} s (N = {n}) against the exact value",
                            float(r[f"T({t:g})"]), exact[t], tol.plate_exact if t < 10 else tol.steady_paper))
    if np.isfinite(r["transient_10_5"]):
        split = solver in SPLIT
        checks.append(Check("Table 2", f"{solver}: abs(T(10) - T(5)) at the centre (steady stand-in)",
                            float(r["transient_10_5"]), 0.0, tol.steady_transient, expected=not split,
                            short=f"{solver}: abs(T(10) - T(5)) = {float(r['transient_10_5']):.2e} degC at the centre",
                            why=text("why-table2-split") if split else ""))
    return checks


# == Figure 7 =====================================================================================
def figure7_checks(q: RunQuery, steady: pd.DataFrame, tol: Tolerances) -> list[Check]:
    """FO-SSPH's steady state against the closed form; the closed form against spec 4.4's digits."""
    checks = []
    for problem in nonlinear_problems(q):
        n = finest(q.select(problem), PAPER_N[problem])
        if n is None:
            continue
        fo = steady[(steady["problem"] == problem) & (steady["solver"] == "fo-ssph")] if not steady.empty else steady
        for r in fo.itertuples():
            checks.append(Check("Figure 7", f"{problem}: max abs(FO-SSPH - closed-form steady state) at t = {r.t:g}, "
                                f"N = {r.N}", r.max_abs_vs_closed_form, 0.0, tol.nonlinear_steady))
        checks += [Check("Figure 7", f"{problem}: closed-form steady T at x = {x:g} against spec 4.4", float(v), spec,
                         tol.exact_abs) for x, v, spec in zip(STEADY_X, closed_form_steady(problem), SPEC_STEADY[problem])]
    return checks
