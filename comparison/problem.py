"""Value objects that describe a transient heat-conduction problem.

A :class:`Problem` is the physics only: a :class:`Box` domain, a :class:`Material`,
boundary conditions per side, initial data, a source, output times, and where one
exists the exact solution.  Every solver reads the same object; none of them may
change it (all classes here are frozen dataclasses, variants come from ``with_``).

The governing equation is

.. math::  \\rho c\\,\\partial_t T = \\nabla\\cdot(k(T)\\nabla T) + s(x, t)

with ``Dirichlet`` data ``T = g`` and ``Neumann`` data ``k\\,\\partial_n T = q`` (the
outward normal heat flux, positive when heat enters the body through the side).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
#: A field ``f(x, t) -> values``; ``x`` has shape ``(dim, n)``, the result ``(n,)``.
FieldFunction = Callable[[FloatArray, float], npt.ArrayLike]
Field = float | FieldFunction

#: Side names per axis: (lower, upper).
SIDE_NAMES: tuple[tuple[str, str], ...] = (("left", "right"), ("bottom", "top"), ("back", "front"))


def evaluate_field(f: Field, x: npt.ArrayLike, t: float) -> FloatArray:
    """Evaluate a constant or callable field at points ``x`` of shape ``(dim, n)``.

    Returns a float array of shape ``(n,)``; constants are broadcast.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[1]
    if callable(f):
        v = np.asarray(f(x, t), dtype=float)
        return np.broadcast_to(v, (n,)).copy() if v.ndim == 0 or v.shape != (n,) else v
    return np.full(n, float(f))


def _check_field(value: Any, what: str) -> None:
    if callable(value):
        return
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number or a callable f(x, t), got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} must be finite, got {value!r}")


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``[lower, upper]`` in 1, 2 or 3 dimensions."""

    lower: tuple[float, ...] = (0.0, 0.0)
    upper: tuple[float, ...] = (1.0, 1.0)

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in np.atleast_1d(self.lower))
        up = tuple(float(v) for v in np.atleast_1d(self.upper))
        if len(lo) != len(up) or not 1 <= len(lo) <= 3:
            raise ValueError(f"Box needs lower and upper of equal length 1-3, got {self.lower!r}, {self.upper!r}")
        if any(not (u > l) for l, u in zip(lo, up)):
            raise ValueError(f"Box upper {up} must exceed lower {lo} on every axis")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", up)

    @property
    def dim(self) -> int:
        """Number of space dimensions."""
        return len(self.lower)

    @property
    def lengths(self) -> tuple[float, ...]:
        """Edge lengths per axis."""
        return tuple(u - l for l, u in zip(self.lower, self.upper))

    @property
    def sides(self) -> tuple[str, ...]:
        """Names of the ``2 * dim`` sides, lower and upper per axis."""
        return tuple(s for axis in SIDE_NAMES[: self.dim] for s in axis)

    def side_axis(self, side: str) -> tuple[int, int]:
        """Return ``(axis, 0 for the lower side | 1 for the upper side)``."""
        for axis, names in enumerate(SIDE_NAMES[: self.dim]):
            if side in names:
                return axis, names.index(side)
        raise ValueError(f"unknown side {side!r} for a {self.dim}D box; sides are {', '.join(self.sides)}")

    def side_mask(self, side: str, x: npt.ArrayLike, tol: float | None = None) -> npt.NDArray[np.bool_]:
        """Boolean mask of the points of ``x`` (shape ``(dim, n)``) on ``side``."""
        axis, upper = self.side_axis(side)
        x = np.asarray(x, dtype=float)
        tol = 1e-9 * max(self.lengths) if tol is None else tol
        plane = self.upper[axis] if upper else self.lower[axis]
        return np.abs(x[axis] - plane) <= tol

    def outward_normal(self, side: str) -> FloatArray:
        """Unit outward normal of ``side``."""
        axis, upper = self.side_axis(side)
        n = np.zeros(self.dim)
        n[axis] = 1.0 if upper else -1.0
        return n

    def spacing(self, resolution: int) -> float:
        """Point spacing for ``resolution`` points along the shortest edge."""
        return min(self.lengths) / (int(resolution) - 1)

    def grid_shape(self, resolution: int) -> tuple[int, ...]:
        """Points per axis with the same spacing in every direction.

        ``resolution`` points along the shortest edge; other edges get the number of points
        that keeps the spacing (rounded to the nearest integer).
        """
        dx = self.spacing(resolution)
        return tuple(int(round(length / dx)) + 1 for length in self.lengths)

    def contains(self, x: npt.ArrayLike, tol: float = 1e-12) -> npt.NDArray[np.bool_]:
        """Mask of the points of ``x`` inside the closed box."""
        x = np.asarray(x, dtype=float).reshape(self.dim, -1)
        lo = np.asarray(self.lower)[:, None] - tol
        up = np.asarray(self.upper)[:, None] + tol
        return np.all((x >= lo) & (x <= up), axis=0)


@dataclass(frozen=True)
class Material:
    """Conductivity ``k`` (a number or a callable ``k(T)``) and heat capacity ``rho * c``.

    ``conductivity_derivative`` is ``dk/dT`` for Newton iterations; where it is not given
    for a callable ``k``, :meth:`dk` uses a central difference.
    """

    conductivity: float | Callable[[FloatArray], npt.ArrayLike] = 1.0
    heat_capacity: float = 1.0
    conductivity_derivative: Callable[[FloatArray], npt.ArrayLike] | None = None

    def __post_init__(self) -> None:
        if not callable(self.conductivity):
            k = float(self.conductivity)
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"conductivity must be positive and finite, got {self.conductivity!r}")
            object.__setattr__(self, "conductivity", k)
        c = float(self.heat_capacity)
        if not (math.isfinite(c) and c > 0):
            raise ValueError(f"heat_capacity must be positive and finite, got {self.heat_capacity!r}")
        object.__setattr__(self, "heat_capacity", c)

    @property
    def is_linear(self) -> bool:
        """True when the conductivity does not depend on temperature."""
        return not callable(self.conductivity)

    def k(self, T: npt.ArrayLike) -> FloatArray:
        """Conductivity at temperatures ``T`` (same shape as ``T``)."""
        T = np.asarray(T, dtype=float)
        if callable(self.conductivity):
            return np.broadcast_to(np.asarray(self.conductivity(T), dtype=float), T.shape).copy()
        return np.full(T.shape, self.conductivity)

    def dk(self, T: npt.ArrayLike) -> FloatArray:
        """Derivative ``dk/dT`` at ``T``: exact where given, else a central difference."""
        T = np.asarray(T, dtype=float)
        if not callable(self.conductivity):
            return np.zeros(T.shape)
        if self.conductivity_derivative is not None:
            return np.broadcast_to(np.asarray(self.conductivity_derivative(T), dtype=float), T.shape).copy()
        eps = 1e-6 * np.maximum(1.0, np.abs(T))
        return (self.k(T + eps) - self.k(T - eps)) / (2 * eps)

    def diffusivity(self, T: npt.ArrayLike | None = None) -> float | FloatArray:
        """Thermal diffusivity ``k / (rho c)``, at ``T`` when ``k`` depends on it."""
        if T is None:
            if callable(self.conductivity):
                raise ValueError("the diffusivity of a temperature-dependent material needs T")
            return self.conductivity / self.heat_capacity
        return self.k(T) / self.heat_capacity


@dataclass(frozen=True)
class Dirichlet:
    """Prescribed temperature ``T = value`` (a number or a field ``value(x, t)``)."""

    value: Field = 0.0

    def __post_init__(self) -> None:
        _check_field(self.value, "Dirichlet value")

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        return evaluate_field(self.value, x, t)


@dataclass(frozen=True)
class Neumann:
    """Prescribed outward normal heat flux ``k dT/dn = flux`` (zero: insulated)."""

    flux: Field = 0.0

    def __post_init__(self) -> None:
        _check_field(self.flux, "Neumann flux")

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        return evaluate_field(self.flux, x, t)


Condition = Dirichlet | Neumann


def _frozen_mapping(m: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(m or {}))


@dataclass(frozen=True, eq=False)
class Problem:
    """A transient heat-conduction problem: everything a solver may read.

    Parameters
    ----------
    name
        Registry name, e.g. ``"plate"``.
    domain
        The :class:`Box`.
    material
        The :class:`Material`.
    boundary
        Side name to :class:`Dirichlet` or :class:`Neumann`. Sides not named are
        insulated (``Neumann(0)``), as in the weak form. Where sides meet, Dirichlet wins
        over Neumann, and of two Dirichlet sides the later in this mapping.
    initial
        ``T(x, 0)``, a number or a field ``f(x, t)`` (called with ``t = 0``).
    output_times
        Increasing positive times at which every solver reports its field.
    source
        Volumetric heat source ``s(x, t)``.
    exact
        Analytical solution ``T(x, t)``, where one exists.
    probes
        Named points, e.g. ``{"center": (0.5, 0.5)}``.
    lines
        Named polylines for profiles, ``{"y=0.5": ((0, 0.5), (1, 0.5))}``.
    reference
        How to get a reference solution where there is no ``exact``: the name of a
        registered reference (``"mol"``, ``"dolfinx"``).
    defaults
        Parameter values this problem suggests to every solver that has the parameter
        (``{"h_factor": 1.1}`` for particle methods, say). User parameters win.
    info
        Free-form metadata: a description, the source of the equations, a steady solution.
    """

    name: str
    domain: Box
    material: Material
    boundary: Mapping[str, Condition]
    initial: Field
    output_times: tuple[float, ...]
    source: Field = 0.0
    exact: FieldFunction | None = None
    probes: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    lines: Mapping[str, tuple[tuple[float, ...], ...]] = field(default_factory=dict)
    reference: str | None = None
    defaults: Mapping[str, Any] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Problem name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.domain, Box):
            raise TypeError(f"domain must be a Box, got {type(self.domain).__name__}")
        if not isinstance(self.material, Material):
            raise TypeError(f"material must be a Material, got {type(self.material).__name__}")
        bc = dict(self.boundary)
        for side, cond in bc.items():
            self.domain.side_axis(side)  # raises on an unknown side
            if not isinstance(cond, (Dirichlet, Neumann)):
                raise TypeError(f"boundary[{side!r}] must be Dirichlet or Neumann, got {cond!r}")
        object.__setattr__(self, "boundary", _frozen_mapping(bc))
        _check_field(self.initial, "initial")
        _check_field(self.source, "source")
        times = tuple(float(t) for t in np.atleast_1d(self.output_times))
        if not times:
            raise ValueError("output_times must not be empty")
        if any(not math.isfinite(t) or t <= 0 for t in times):
            raise ValueError(f"output times must be positive and finite, got {times}")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"output times must be strictly increasing, got {times}")
        object.__setattr__(self, "output_times", times)
        probes = {}
        for pname, p in dict(self.probes).items():
            p = tuple(float(v) for v in np.atleast_1d(p))
            if len(p) != self.dim:
                raise ValueError(f"probe {pname!r} has {len(p)} coordinates, the domain is {self.dim}D")
            probes[pname] = p
        object.__setattr__(self, "probes", _frozen_mapping(probes))
        lines = {}
        for lname, pts in dict(self.lines).items():
            pts = tuple(tuple(float(v) for v in np.atleast_1d(p)) for p in pts)
            if len(pts) < 2 or any(len(p) != self.dim for p in pts):
                raise ValueError(f"line {lname!r} needs at least two {self.dim}D points, got {pts}")
            lines[lname] = pts
        object.__setattr__(self, "lines", _frozen_mapping(lines))
        object.__setattr__(self, "defaults", _frozen_mapping(self.defaults))
        object.__setattr__(self, "info", _frozen_mapping(self.info))

    # -- derived facts ---------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of space dimensions."""
        return self.domain.dim

    @property
    def is_linear(self) -> bool:
        """True when the conductivity is constant."""
        return self.material.is_linear

    @property
    def features(self) -> frozenset[str]:
        """What this problem needs of a solver beyond Dirichlet and Neumann data, k(T) and a
        source on a box: ``"convection"``, ``"radiation"``, ``"flux-sum"`` (several flux
        conditions on one part), ``"k(x)"``, ``"heat-capacity(x)"``, ``"regions"``, and
        ``"domain:<kind>"`` for a domain other than a box."""
        return frozenset()

    @property
    def t_end(self) -> float:
        """The last output time."""
        return self.output_times[-1]

    def condition(self, side: str) -> Condition:
        """The condition on ``side``; sides not named are insulated."""
        self.domain.side_axis(side)
        return self.boundary.get(side, Neumann(0.0))

    @property
    def dirichlet_sides(self) -> tuple[str, ...]:
        """Sides with a prescribed temperature, in mapping order."""
        return tuple(s for s in self.domain.sides if isinstance(self.condition(s), Dirichlet))

    @property
    def neumann_sides(self) -> tuple[str, ...]:
        """Sides with a prescribed flux (including the insulated default)."""
        return tuple(s for s in self.domain.sides if isinstance(self.condition(s), Neumann))

    def initial_values(self, x: npt.ArrayLike) -> FloatArray:
        """``T(x, 0)`` at points ``x`` of shape ``(dim, n)``."""
        return evaluate_field(self.initial, x, 0.0)

    def source_values(self, x: npt.ArrayLike, t: float) -> FloatArray:
        """``s(x, t)`` at points ``x``."""
        return evaluate_field(self.source, x, t)

    @property
    def has_source(self) -> bool:
        """False when the source is the constant zero."""
        return callable(self.source) or float(self.source) != 0.0

    def dirichlet(self, x: npt.ArrayLike, t: float, tol: float | None = None) -> tuple[npt.NDArray[np.bool_], FloatArray]:
        """Mask of the points of ``x`` on a Dirichlet side and their prescribed values.

        Applies the Dirichlet sides in mapping order (later sides win at shared corners).
        The returned values are zero where the mask is False.
        """
        x = np.asarray(x, dtype=float).reshape(self.dim, -1)
        mask = np.zeros(x.shape[1], dtype=bool)
        values = np.zeros(x.shape[1])
        for side, cond in self.boundary.items():
            if isinstance(cond, Dirichlet):
                on = self.domain.side_mask(side, x, tol)
                if on.any():
                    values[on] = cond(x[:, on], t)
                    mask |= on
        return mask, values

    def neumann(
        self, x: npt.ArrayLike, t: float, tol: float | None = None
    ) -> dict[str, tuple[npt.NDArray[np.bool_], FloatArray]]:
        """Per Neumann side: mask of the points of ``x`` on it (not on a Dirichlet side) and the flux."""
        x = np.asarray(x, dtype=float).reshape(self.dim, -1)
        dmask, _ = self.dirichlet(x, t, tol)
        out = {}
        for side in self.neumann_sides:
            on = self.domain.side_mask(side, x, tol) & ~dmask
            flux = np.zeros(x.shape[1])
            if on.any():
                flux[on] = self.condition(side)(x[:, on], t)
            out[side] = (on, flux)
        return out

    def exact_values(self, x: npt.ArrayLike, t: float) -> FloatArray | None:
        """The exact solution at ``x`` and ``t``, or None where there is none."""
        if self.exact is None:
            return None
        return evaluate_field(self.exact, x, t)

    def with_(self, **changes: Any) -> Problem:
        """A copy with ``changes`` applied, e.g. ``problem.with_(output_times=(0.1,))``."""
        return dataclasses.replace(self, **changes)

    def describe(self) -> str:
        """One line for listings."""
        return str(self.info.get("title", f"{self.dim}D {'linear' if self.is_linear else 'nonlinear'} conduction"))


def line_points(points: tuple[tuple[float, ...], ...], samples: int = 101) -> tuple[FloatArray, FloatArray]:
    """Sample a polyline evenly by arc length.

    Returns ``(x, s)``: points of shape ``(dim, samples)`` and their arc-length coordinate.
    """
    p = np.asarray(points, dtype=float)  # (k, dim)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, cum[-1], samples)
    x = np.stack([np.interp(s, cum, p[:, d]) for d in range(p.shape[1])])
    return x, s
