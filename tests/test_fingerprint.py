"""Problem fingerprints: the same in every process, different whenever the problem's data differ.

The store reuses a run when its problem's fingerprint (with solver, parameters and code) is
the same, so a fingerprint that changes between processes loses every stored run, and one
that misses a difference reuses a wrong one.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from comparison.fingerprint import problem_fingerprint as fp
from comparison.problem import Box, Dirichlet, Material, Problem

SCALE = 2.0  # a module constant that g2 uses: editing it must change g2's problems


def P(**kw) -> Problem:
    base = dict(name="t", domain=Box((0.0,), (1.0,)), material=Material(), boundary={"left": Dirichlet(0.0)},
                initial=0.0, output_times=(0.1,))
    return Problem(**{**base, **kw})


def g1(x, t):
    return x[0]


def g2(x, t):
    return SCALE * x[0]


class Opaque:
    pass


@dataclasses.dataclass
class Scale:
    a: float

    def __call__(self, x, t, b=0.0):
        return self.a * x[0] + b


@dataclasses.dataclass
class Apply:
    """A field made of a numpy ufunc: the ufunc is its data."""

    f: object

    def __call__(self, x, t):
        return self.f(x[0])


@dataclasses.dataclass
class Sum:
    parts: tuple

    def __call__(self, x, t):
        return sum(p(x, t) for p in self.parts)


class Method:
    def __init__(self, a: float) -> None:
        self.a = a

    def f(self, x, t):
        return self.a * x[0]


def _closure(value):
    def f(x, t):
        return 0 * x[0] + len(str(value))
    return f


def _recursive():
    def f(x, t):
        return 0 * x[0] if t <= 0 else f(x, t - 1)
    return f


def process_cases() -> dict[str, str]:
    """Problems whose fingerprints once held memory addresses or hash-seed orders."""
    cases = {
        "closure over functions": P(initial=_closure([g1, g2])),
        "closure over an object": P(initial=_closure(Opaque())),
        "closure over a set of strings": P(initial=_closure({"alpha", "beta", "gamma", "delta"})),
        "dataclass of functions": P(initial=Sum((g1, g2))),
        "partial with a function": P(initial=functools.partial(lambda x, t, q: q(x, t), q=g1)),
        "default that is a function": P(initial=(lambda x, t, q=g1: q(x, t))),
        "Dirichlet of a partial": P(boundary={"left": Dirichlet(functools.partial(g1))}),
        "defaults with a set": P(defaults={"k": {"a", "b", "c", "d", "e"}}),
        "recursive closure": P(initial=_recursive()),
    }
    return {k: fp(p) for k, p in cases.items()}


def test_fingerprints_do_not_depend_on_the_process_or_the_hash_seed() -> None:
    root, here = Path(__file__).resolve().parents[1], Path(__file__).resolve().parent
    # the same module name as here, so that the functions' qualified names agree
    code = f"import json; import {__name__} as t; print(json.dumps(t.process_cases()))"
    out = []
    for seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=seed, PYTHONPATH=os.pathsep.join([str(here), str(root)]))
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=120)
        assert r.returncode == 0, r.stderr
        out.append(json.loads(r.stdout))
    assert out[0] == out[1]
    assert out[0] == process_cases()  # and the same as in this process


a5000 = np.zeros(5000)
b5000 = a5000.copy()
b5000[2500] = 1.0


@pytest.mark.parametrize(("first", "second"), [
    pytest.param(*(lambda x, t: 0 * x[0], lambda x, t: 1 + 0 * x[0]), id="two lambdas on one line"),
    pytest.param(Scale(1.0), Scale(2.0), id="dataclass fields"),
    pytest.param(functools.partial(Scale(1.0), b=1.0), functools.partial(Scale(1.0), b=2.0), id="partial of an object"),
    pytest.param(Method(1.0).f, Method(2.0).f, id="bound method's object"),
    pytest.param(Apply(np.sin), Apply(np.cos), id="ufuncs"),
    pytest.param(_closure(np.array([0.123456789])), _closure(np.array([0.123456781])), id="array beyond repr digits"),
    pytest.param(_closure(a5000), _closure(b5000), id="long arrays differing in one entry"),
    pytest.param(g1, g2, id="functions"),
])
def test_different_initial_data_differ(first, second) -> None:
    assert fp(P(initial=first)) != fp(P(initial=second))


def test_the_order_of_the_sides_decides_the_corners_and_the_fingerprint() -> None:
    box = Box((0.0, 0.0), (1.0, 1.0))
    p1 = P(domain=box, boundary={"left": Dirichlet(0.0), "bottom": Dirichlet(1.0)})
    p2 = P(domain=box, boundary={"bottom": Dirichlet(1.0), "left": Dirichlet(0.0)})
    corner = np.array([[0.0], [0.0]])
    assert p1.dirichlet(corner, 0.0)[1] != p2.dirichlet(corner, 0.0)[1]  # the later side wins
    assert fp(p1) != fp(p2)


def test_the_conductivity_derivative_counts() -> None:
    def k(T):
        return 1 + T
    a = P(material=Material(k, 1.0, lambda T: 1 + 0 * T))
    b = P(material=Material(k, 1.0, lambda T: 2 + 0 * T))
    assert fp(a) != fp(b)


def test_a_module_constant_a_function_uses_counts() -> None:
    global SCALE
    before = fp(P(initial=g2))
    SCALE = 3.0
    try:
        assert fp(P(initial=g2)) != before  # a new problem object: not the cached fingerprint
    finally:
        SCALE = 2.0
    assert fp(P(initial=g2)) == before


def test_the_info_field_does_not_count() -> None:
    assert fp(P(info={"note": "a"})) == fp(P(info={"note": "b"}))

