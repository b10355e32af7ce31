"""Error norms and observed convergence orders: the harness's yardstick, pure functions."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def max_error(u: npt.ArrayLike, exact: npt.ArrayLike) -> float:
    """Maximum norm ``max_i |u_i - T(x_i)|``."""
    d = np.abs(np.asarray(u, dtype=float) - np.asarray(exact, dtype=float))
    return float(d.max()) if d.size else math.nan


def l2_error(u: npt.ArrayLike, exact: npt.ArrayLike) -> float:
    """Discrete L2 (root-mean-square) error ``sqrt(mean_i (u_i - T(x_i))^2)``.

    On evenly spread points of a unit domain this approximates the continuous L2 norm.
    """
    d = np.asarray(u, dtype=float) - np.asarray(exact, dtype=float)
    return float(np.sqrt(np.mean(d * d))) if d.size else math.nan


@dataclass(frozen=True)
class OrderFit:
    """Observed order of ``e = C h^alpha`` over a set of spacings.

    ``alpha`` and ``C`` come from least squares on ``log e = log C + alpha log h``;
    ``pairwise`` are the local orders between successive resolutions.
    """

    alpha: float
    C: float
    pairwise: tuple[float, ...]
    n: int

    def verdict(self, expected: float | None, slack: float = 0.3) -> str:
        """``"meets"`` when alpha >= expected - slack, ``"below"`` otherwise, ``"n/a"`` without a claim."""
        if expected is None or not math.isfinite(self.alpha):
            return "n/a"
        if self.alpha >= expected - slack:
            return "meets"
        return "below"


def observed_order(h: npt.ArrayLike, e: npt.ArrayLike) -> OrderFit:
    """Fit ``e = C h^alpha`` by least squares in log-log, and the pairwise orders.

    Points with a non-positive or non-finite error are left out; with fewer than two
    left, ``alpha`` is NaN.
    """
    h = np.asarray(h, dtype=float)
    e = np.asarray(e, dtype=float)
    order = np.argsort(-h)  # coarse to fine
    h, e = h[order], e[order]
    keep = np.isfinite(e) & (e > 0) & np.isfinite(h) & (h > 0)
    h, e = h[keep], e[keep]
    if h.size < 2:
        return OrderFit(math.nan, math.nan, (), int(h.size))
    A = np.stack([np.ones_like(h), np.log(h)], axis=1)
    (logC, alpha), *_ = np.linalg.lstsq(A, np.log(e), rcond=None)
    pair = tuple(float(np.log(e[i] / e[i + 1]) / np.log(h[i] / h[i + 1])) if h[i] != h[i + 1] else math.nan
                 for i in range(h.size - 1))
    return OrderFit(float(alpha), float(np.exp(logC)), pair, int(h.size))


#: what each convergence verdict means (printed under the tables that use them)
VERDICTS = ("`meets`: alpha >= expected - 0.3; `below`: lower; `floor` (an implicit time integrator, "
            "fixed dt): the error changes by less than a factor 2 over N, or stays below 1e-6, so the time "
            "discretisation (or the reference's accuracy) is measured, not the spatial order; "
            "`meets, then floor`: a pairwise order reaches the expected one before the error levels off")


def implicit(params: Mapping[str, Any]) -> bool:
    """Whether a run's parameters step with the theta scheme (FEM and EFG always do; the particle
    methods when ``time_integrator = "theta"``): its error may be a fixed-dt floor."""
    return params.get("time_integrator", "theta") == "theta"


def convergence_verdict(fit: OrderFit, expected: float | None, errors: npt.ArrayLike, implicit: bool,
                        slack: float = 0.3) -> str:
    """:meth:`OrderFit.verdict`, and for an implicit method at a fixed dt that is ``below``:
    ``"floor"`` when its ``errors`` (coarse to fine) change by less than a factor 2 or all stay
    below 1e-6 (the backward-Euler time error, or nodally exact values against a reference of
    about that accuracy, is then what is measured), ``"meets, then floor"`` when a pairwise
    order reaches the expected one before the error levels off."""
    v = fit.verdict(expected, slack)
    e = np.asarray(errors, dtype=float)
    if v == "below" and implicit and e.size and np.all(e > 0):
        if e.max() / e.min() < 2.0 or e.max() < 1e-6:
            return "floor"
        if expected is not None and fit.pairwise and max(fit.pairwise) >= expected - slack:
            return "meets, then floor"
    return v
