"""The generic figures' palette: one style per solver, plugins included, never shared."""

from __future__ import annotations

from comparison import list_solvers
from comparison.plots import palette, styles


def test_every_solver_has_its_own_colour_and_marker():
    extra = [f"plugin-{i}" for i in range(40)]  # unregistered names, beyond the fixed colours
    pal = palette(extra)
    names = [*list_solvers(), *extra]
    assert set(pal) == set(names)
    colours = [pal[n].colour for n in names]
    assert len(set(colours)) == len(names)  # a curve is told apart by its colour alone
    assert {pal[n].marker for n in list_solvers()} >= {"o", "s"}  # markers vary too


def test_a_solvers_style_does_not_depend_on_the_figure():
    one = palette(["zz-mine"])
    two = palette(["aa-other", "zz-mine"])
    assert all(one[n] == two[n] for n in list_solvers())  # registered solvers: fixed by the registry
    s = styles([("fem-skfem P1", "fem-skfem"), ("fem-skfem P2", "fem-skfem")])
    assert s["fem-skfem P1"]["color"] == s["fem-skfem P2"]["color"] and s["fem-skfem P1"]["ls"] != s["fem-skfem P2"]["ls"]
