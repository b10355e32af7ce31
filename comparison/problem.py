"""Value objects that describe a transient heat-conduction problem.

A :class:`Problem` is the physics only: a :class:`Box` domain, a :class:`Material` (and
:class:`Region` s with materials of their own), boundary conditions per side, initial
data, a source, output times, and where one exists the exact solution.  Every solver
reads the same object; none of them may change it (all classes here are frozen
dataclasses, variants come from ``with_``).

The governing equation is

.. math::  \\rho c(x)\\,\\partial_t T = \\nabla\\cdot(k(x, T)\\nabla T) + s(x, t)

with ``Dirichlet`` data ``T = g`` and flux data on the rest of the boundary,
``k\\,\\partial_n T = q(x, t, T)``, the heat entering the body through its boundary
(:meth:`FluxCondition.inward_flux`): ``Neumann(q)`` prescribes it, ``Convection(h,
T_inf)`` has ``q = -h (T - T_inf)`` and ``Radiation(eps, T_inf)`` has
``q = -eps sigma (T^4 - T_inf^4)`` (absolute temperatures); a side may carry a sum of them.
Temperature and flux are continuous across the interfaces of regions.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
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

#: The Stefan-Boltzmann constant (CODATA 2018, exact in SI), W m^-2 K^-4.
STEFAN_BOLTZMANN = 5.670374419e-8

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
        if v.shape == (n,):
            return v
        if v.size != 1:
            name = getattr(f, "__name__", type(f).__name__)
            raise ValueError(f"the field {name} returned shape {v.shape} for {n} points; a field f(x, t) takes x of "
                             f"shape (dim, n) and returns shape (n,) (or one number)")
        return np.full(n, float(v.reshape(())))
    return np.full(n, float(f))


#: Fractions of the end time at which :func:`varies_in_time` compares a field with its value at
#: ``t = 0`` (irrational, so that no periodic data with a period that divides ``t_end`` hides).
TIME_PROBES = (0.3183098861837907, 0.7071067811865476, 1.0)


def varies_in_time(f: Any, x: npt.ArrayLike, t_end: float) -> bool:
    """Whether the field ``f`` (a number or a callable ``f(x, t)``) changes with ``t`` at the points
    ``x`` (shape ``(dim, n)``): its values at :data:`TIME_PROBES` of ``t_end`` against those at 0.

    A solver that finds data constant evaluates them once instead of at every step."""
    x = np.asarray(x, dtype=float)
    if not callable(f) or x.size == 0:
        return False
    return not same_at_time_probes(lambda t: evaluate_field(f, x, t), t_end)


def same_at_time_probes(values_at: Callable[[float], npt.ArrayLike], t_end: float) -> bool:
    """Whether ``values_at(t)`` (data derived from fields, e.g. a solver's constraint values) is the
    same array at :data:`TIME_PROBES` of ``t_end`` as at 0: the test of :func:`varies_in_time`."""
    ref = np.asarray(values_at(0.0))
    return all(np.array_equal(np.asarray(values_at(c * t_end)), ref) for c in TIME_PROBES)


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
        if not all(math.isfinite(v) for v in lo + up):
            raise ValueError(f"Box corners must be finite, got lower {lo}, upper {up}")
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

    def outward_normal(self, side: str, x: npt.ArrayLike | None = None) -> FloatArray:
        """Unit outward normal of ``side``: shape ``(dim,)``, or ``(dim, n)`` at points ``x``."""
        axis, upper = self.side_axis(side)
        n = np.zeros(self.dim)
        n[axis] = 1.0 if upper else -1.0
        if x is None:
            return n
        return np.repeat(n[:, None], np.asarray(x, dtype=float).reshape(self.dim, -1).shape[1], axis=1)

    def check_part(self, part: str) -> None:
        """Raise naming the valid parts if ``part`` is not a side of this box."""
        if part not in self.sides:
            raise ValueError(f"unknown boundary part {part!r} of a {self.dim}D box; its parts are {', '.join(self.sides)}")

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


def _arity(f: Callable[..., Any], what: str, allowed: tuple[int, ...]) -> int:
    """The number of positional arguments ``f`` takes without a default (one of ``allowed``);
    a callable object may say it with an ``arity`` attribute."""
    declared = getattr(f, "arity", None)
    if isinstance(declared, int) and declared in allowed:
        return declared
    try:
        params = inspect.signature(f).parameters.values()
    except (TypeError, ValueError):  # a builtin or numpy ufunc: one argument
        return allowed[0]
    n = sum(1 for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty)
    if any(p.kind == p.VAR_POSITIONAL for p in params):
        n = max(n, allowed[0])
    if n not in allowed:
        forms = " or ".join({1: "f(T)", 2: "f(x, T)"}[a] if what == "conductivity" else "f(x)" for a in allowed)
        raise ValueError(f"{what} callable {getattr(f, '__name__', f)!r} takes {n} arguments; write it as {forms}")
    return n


@dataclass(frozen=True)
class Material:
    """Conductivity ``k`` and heat capacity ``rho * c``.

    ``conductivity`` is a number, a callable ``k(T)`` (one argument) or ``k(x, T)`` (two:
    points of shape ``(dim, n)`` and temperatures of shape ``(n,)``). ``heat_capacity`` is a
    number or a callable ``rho_c(x)``. ``conductivity_derivative`` is ``dk/dT`` for Newton
    iterations, with the same arguments as ``conductivity``; where it is not given for a
    callable ``k``, :meth:`dk` uses a central difference. ``temperature_dependent`` says
    whether a ``k(x, T)`` depends on ``T`` (None: the problem finds out by evaluating it).
    """

    conductivity: float | Callable[..., npt.ArrayLike] = 1.0
    heat_capacity: float | Callable[[FloatArray], npt.ArrayLike] = 1.0
    conductivity_derivative: Callable[..., npt.ArrayLike] | None = None
    temperature_dependent: bool | None = None
    #: ``k(x, T)`` (two arguments): found once here, not at every evaluation (an explicit run
    #: evaluates k at every step, and ``inspect.signature`` costs about 10 us)
    _k_of_x: bool = field(default=False, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if callable(self.conductivity):
            object.__setattr__(self, "_k_of_x", _arity(self.conductivity, "conductivity", (1, 2)) == 2)
        else:
            k = _number(self.conductivity, "conductivity")
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"conductivity must be positive and finite, got {self.conductivity!r}")
            object.__setattr__(self, "conductivity", k)
        if callable(self.heat_capacity):
            _arity(self.heat_capacity, "heat_capacity", (1,))
        else:
            c = _number(self.heat_capacity, "heat_capacity")
            if not (math.isfinite(c) and c > 0):
                raise ValueError(f"heat_capacity must be positive and finite, got {self.heat_capacity!r}")
            object.__setattr__(self, "heat_capacity", c)
        if self.temperature_dependent is not None and not isinstance(self.temperature_dependent, bool):
            raise ValueError(f"temperature_dependent must be True, False or None, got {self.temperature_dependent!r}")

    # -- what kind of material ---------------------------------------------------------
    @property
    def space_dependent(self) -> bool:
        """True for ``k(x, T)``."""
        return self._k_of_x

    @property
    def varying_heat_capacity(self) -> bool:
        """True for ``rho_c(x)``."""
        return callable(self.heat_capacity)

    @property
    def is_linear(self) -> bool:
        """True when the conductivity does not depend on temperature (a ``k(x, T)`` is taken
        to depend on it unless ``temperature_dependent=False``; :class:`Problem` finds out)."""
        if not callable(self.conductivity):
            return True
        return self.space_dependent and self.temperature_dependent is False

    # -- values ----------------------------------------------------------------------
    def k(self, T: npt.ArrayLike, x: npt.ArrayLike | None = None) -> FloatArray:
        """Conductivity at temperatures ``T`` (and points ``x``, shape ``(dim, n)``, for k(x, T))."""
        T = np.asarray(T, dtype=float)
        if not callable(self.conductivity):
            return np.full(T.shape, self.conductivity)
        if self.space_dependent:
            return _fresh(self.conductivity(_points(x, T, "k(x, T)"), T), T)
        return _fresh(self.conductivity(T), T)

    def dk(self, T: npt.ArrayLike, x: npt.ArrayLike | None = None) -> FloatArray:
        """Derivative ``dk/dT`` at ``T`` (and ``x``): exact where given, else a central difference."""
        T = np.asarray(T, dtype=float)
        if not callable(self.conductivity):
            return np.zeros(T.shape)
        if self.conductivity_derivative is not None:
            args = (_points(x, T, "dk(x, T)"), T) if self.space_dependent else (T,)
            return _fresh(self.conductivity_derivative(*args), T)
        eps = 1e-6 * np.maximum(1.0, np.abs(T))
        return (self.k(T + eps, x) - self.k(T - eps, x)) / (2 * eps)

    def rho_c(self, x: npt.ArrayLike | None = None) -> float | FloatArray:
        """Heat capacity per volume: the number, or ``rho_c(x)`` at points ``x``."""
        if not callable(self.heat_capacity):
            return float(self.heat_capacity)
        if x is None:
            raise ValueError("a heat capacity rho_c(x) needs the points x")
        xx = np.asarray(x, dtype=float)
        return np.broadcast_to(np.asarray(self.heat_capacity(xx), dtype=float), xx.shape[1:]).copy()

    def diffusivity(self, T: npt.ArrayLike | None = None, x: npt.ArrayLike | None = None) -> float | FloatArray:
        """Thermal diffusivity ``k / (rho c)``, at ``T`` (and ``x``) where they matter."""
        if T is None:
            if callable(self.conductivity):
                raise ValueError("the diffusivity of a temperature- or space-dependent material needs T (and x)")
            return self.conductivity / self.rho_c(x)
        return self.k(T, x) / self.rho_c(x)


def _fresh(value: Any, T: FloatArray) -> FloatArray:
    """``value`` as a new float array of ``T``'s shape (broadcast where it is a number or smaller)."""
    v = np.asarray(value, dtype=float)
    if v.shape == T.shape:  # np.broadcast_to costs ~4 us, a copy of a small array ~0.3 us
        return v.copy()
    return np.broadcast_to(v, T.shape).copy()


def _number(value: Any, what: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number or a callable, got {value!r}") from None


def _points(x: npt.ArrayLike | None, T: FloatArray, what: str) -> FloatArray:
    if x is None:
        raise ValueError(f"a conductivity {what} needs the points x as well as T")
    return np.asarray(x, dtype=float)


@dataclass(frozen=True)
class Region:
    """A part of the domain with a material of its own: ``indicator(x) -> bool array`` over
    points of shape ``(dim, n)`` (or None for a physical group of a meshed domain)."""

    material: Material
    indicator: Callable[[FloatArray], npt.ArrayLike] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.material, Material):
            raise TypeError(f"a region's material must be a Material, got {self.material!r}")
        if self.indicator is not None and not callable(self.indicator):
            raise TypeError(f"a region's indicator must be a callable f(x) -> bool array, got {self.indicator!r}")

    def contains(self, x: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Mask of the points of ``x`` in this region."""
        if self.indicator is None:
            raise ValueError("this region is a physical group of a meshed domain; it has no indicator")
        xx = np.asarray(x, dtype=float)
        return np.broadcast_to(np.asarray(self.indicator(xx), dtype=bool), xx.shape[1:]).copy()


@dataclass(frozen=True)
class Dirichlet:
    """Prescribed temperature ``T = value`` (a number or a field ``value(x, t)``)."""

    value: Field = 0.0

    def __post_init__(self) -> None:
        _check_field(self.value, "Dirichlet value")

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        return evaluate_field(self.value, x, t)


class FluxCondition:
    """A condition on the heat entering through a boundary part, ``k dT/dn = q(x, t, T)``."""

    #: Whether ``q`` depends on the temperature (convection, radiation), and whether it does
    #: so nonlinearly (radiation; convection is affine in T).
    depends_on_T: bool = False
    nonlinear: bool = False

    def inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        """``q = k dT/dn`` at points ``x`` (shape ``(dim, n)``), time ``t`` and temperatures ``T``."""
        raise NotImplementedError

    def d_inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        """``dq/dT`` (for Newton iterations and the linear part of a Robin condition)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Neumann(FluxCondition):
    """Prescribed outward normal heat flux ``k dT/dn = flux`` (zero: insulated)."""

    flux: Field = 0.0

    def __post_init__(self) -> None:
        _check_field(self.flux, "Neumann flux")

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        return evaluate_field(self.flux, x, t)

    def inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        return evaluate_field(self.flux, x, t)

    def d_inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        return np.zeros(np.shape(T))


@dataclass(frozen=True)
class Convection(FluxCondition):
    """Convective exchange with an ambient: outward flux ``h (T - ambient)``, so
    ``k dT/dn = -h (T - ambient)`` (Newton's law of cooling; a Robin condition).
    ``h`` (>= 0) and ``ambient`` are numbers or fields ``f(x, t)``."""

    h: Field = 1.0
    ambient: Field = 0.0
    depends_on_T = True

    def __post_init__(self) -> None:
        _check_field(self.h, "Convection h")
        _check_field(self.ambient, "Convection ambient")
        if not callable(self.h) and float(self.h) < 0:
            raise ValueError(f"Convection h must not be negative, got {self.h!r}")

    def inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        return -evaluate_field(self.h, x, t) * (np.asarray(T, dtype=float) - evaluate_field(self.ambient, x, t))

    def d_inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        return -evaluate_field(self.h, x, t) * np.ones(np.shape(T))


@dataclass(frozen=True)
class Radiation(FluxCondition):
    """Grey-body radiation to an ambient: outward flux ``emissivity sigma (T^4 - ambient^4)``
    in absolute temperatures (kelvin), ``sigma`` = :data:`STEFAN_BOLTZMANN`. ``emissivity``
    (in [0, 1]) and ``ambient`` (>= 0) are numbers or fields ``f(x, t)``."""

    emissivity: Field = 1.0
    ambient: Field = 0.0
    depends_on_T = True
    nonlinear = True

    def __post_init__(self) -> None:
        _check_field(self.emissivity, "Radiation emissivity")
        _check_field(self.ambient, "Radiation ambient")
        if not callable(self.emissivity) and not 0.0 <= float(self.emissivity) <= 1.0:
            raise ValueError(f"Radiation emissivity must lie in [0, 1], got {self.emissivity!r}")
        if not callable(self.ambient) and float(self.ambient) < 0:
            raise ValueError(f"Radiation ambient is an absolute temperature (kelvin), >= 0; got {self.ambient!r}")

    def inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        T = np.asarray(T, dtype=float)
        eps, amb = evaluate_field(self.emissivity, x, t), evaluate_field(self.ambient, x, t)
        return -eps * STEFAN_BOLTZMANN * (T**4 - amb**4)

    def d_inward_flux(self, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        T = np.asarray(T, dtype=float)
        return -4.0 * evaluate_field(self.emissivity, x, t) * STEFAN_BOLTZMANN * T**3


Condition = Dirichlet | Neumann | Convection | Radiation
#: A domain: the :class:`Box`, or one of :mod:`comparison.geometry` (Disk, Annulus, Polygon, GmshDomain).
Domain = Any
#: What a boundary part may carry: a condition, or a sum of flux conditions.
BoundaryData = Condition | tuple[FluxCondition, ...]


def _frozen_mapping(m: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(m or {}))


def _boundary_data(side: str, cond: Any) -> BoundaryData:
    """A condition, or a list of flux conditions as a tuple; anything else is an error naming the side."""
    kinds = "Dirichlet, Neumann, Convection, Radiation, or a list of flux conditions"
    if isinstance(cond, (Dirichlet, Neumann, Convection, Radiation)):
        return cond
    if isinstance(cond, (list, tuple)):
        if not cond:
            raise ValueError(f"boundary[{side!r}] is an empty list; leave the side out to insulate it")
        for c in cond:
            if not isinstance(c, FluxCondition):
                raise TypeError(f"boundary[{side!r}]: a sum holds flux conditions (Neumann, Convection, Radiation), "
                                f"got {c!r}")
        return tuple(cond)
    raise TypeError(f"boundary[{side!r}] must be {kinds}, got {cond!r}")


def _regions(regions: Mapping[str, Any] | None, domain: Any) -> dict[str, Region]:
    """Regions by name: ``(indicator, Material)``, a :class:`Region`, or a ``Material`` for a
    physical group of a ``GmshDomain`` (whose mesh then tells which points it holds)."""
    out: dict[str, Region] = {}
    groups = tuple(getattr(domain, "regions", ()) or ())
    for name, spec in dict(regions or {}).items():
        if isinstance(spec, Region):
            region = spec
        elif isinstance(spec, tuple) and len(spec) == 2 and callable(spec[0]) and isinstance(spec[1], Material):
            region = Region(spec[1], spec[0])
        elif isinstance(spec, Material):
            if name not in groups:
                where = f"its regions are {', '.join(groups)}" if groups else "give (indicator, Material) on this domain"
                raise ValueError(f"region {name!r}: a Material alone names a physical group of a GmshDomain; {where}")
            region = Region(spec, functools.partial(domain.region_mask, name))
        else:
            raise TypeError(f"region {name!r} must be (indicator, Material) or a Region, got {spec!r}")
        if region.indicator is None:
            raise ValueError(f"region {name!r} has no indicator; give indicator(x) -> bool array")
        out[str(name)] = region
    return out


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
        Side name to :class:`Dirichlet`, :class:`Neumann`, :class:`Convection`,
        :class:`Radiation`, or a list of flux conditions whose fluxes add up (convection
        plus radiation). Sides not named are insulated (``Neumann(0)``), as in the weak form.
        Where sides meet, Dirichlet wins over a flux condition, and of two Dirichlet sides
        the later in this mapping.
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
    regions
        Parts of the domain with a material of their own: name to ``(indicator, Material)``
        (``indicator(x) -> bool array``) or to a :class:`Region`. Where regions overlap the
        later one wins; elsewhere ``material`` holds.
    """

    name: str
    domain: Domain
    material: Material
    boundary: Mapping[str, BoundaryData]
    initial: Field
    output_times: tuple[float, ...]
    source: Field = 0.0
    exact: FieldFunction | None = None
    probes: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    lines: Mapping[str, tuple[tuple[float, ...], ...]] = field(default_factory=dict)
    reference: str | None = None
    defaults: Mapping[str, Any] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)
    regions: Mapping[str, Region] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Problem name must be a non-empty string, got {self.name!r}")
        from .geometry import MESHED_DOMAINS

        if not isinstance(self.domain, (Box, *MESHED_DOMAINS)):
            raise TypeError(f"domain must be a Box, Disk, Annulus, Polygon or GmshDomain, got {type(self.domain).__name__}")
        if not isinstance(self.material, Material):
            raise TypeError(f"material must be a Material, got {type(self.material).__name__}")
        bc = {side: _boundary_data(side, cond) for side, cond in dict(self.boundary).items()}
        for side in bc:
            self.domain.check_part(side)
        object.__setattr__(self, "boundary", _frozen_mapping(bc))
        object.__setattr__(self, "regions", _frozen_mapping(_regions(self.regions, self.domain)))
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
            if not self.domain.contains(np.asarray(p)[:, None], tol=1e-9 * max(self.domain.lengths))[0]:
                raise ValueError(f"probe {pname!r} at {p} lies outside the domain")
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
        self._check_initial()
        object.__setattr__(self, "_linear", self._find_linear())
        self._check_material()

    # -- derived facts ---------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of space dimensions."""
        return self.domain.dim

    @property
    def materials(self) -> tuple[Material, ...]:
        """The material and every region's, in order."""
        assert self.regions is not None
        return (self.material, *(r.material for r in self.regions.values()))

    @property
    def is_linear(self) -> bool:
        """True when no conductivity depends on temperature and no boundary flux is nonlinear in it
        (radiation; convection is affine, so a problem with it stays linear)."""
        return bool(getattr(self, "_linear", True)) and not any(
            c.nonlinear for side in self.domain.sides for c in self.flux_conditions(side))

    @property
    def has_nonlinear_conductivity(self) -> bool:
        """True when a conductivity depends on temperature."""
        return not bool(getattr(self, "_linear", True))

    @property
    def features(self) -> frozenset[str]:
        """What this problem needs of a solver beyond Dirichlet and Neumann data, k(T) and a
        source on a box: ``"convection"``, ``"radiation"``, ``"flux-sum"`` (several flux
        conditions on one part), ``"k(x)"``, ``"heat-capacity(x)"``, ``"regions"``, and
        ``"domain:<kind>"`` for a domain other than a box."""
        out: set[str] = set()
        for side in self.domain.sides:
            conds = self.flux_conditions(side)
            out.update({Convection: "convection", Radiation: "radiation"}[type(c)] for c in conds
                       if isinstance(c, (Convection, Radiation)))
            if isinstance(self.boundary.get(side), tuple):
                out.add("flux-sum")
        if any(m.space_dependent for m in self.materials):
            out.add("k(x)")
        if any(m.varying_heat_capacity for m in self.materials):
            out.add("heat-capacity(x)")
        if self.regions:
            out.add("regions")
        if not isinstance(self.domain, Box):
            out.add(f"domain:{type(self.domain).__name__.lower()}")
        return frozenset(out)

    @property
    def t_end(self) -> float:
        """The last output time."""
        return self.output_times[-1]

    def condition(self, side: str) -> BoundaryData:
        """The condition on ``side`` (a tuple for a sum of flux conditions); sides not named are insulated."""
        self.domain.check_part(side)
        return self.boundary.get(side, Neumann(0.0))

    def flux_conditions(self, side: str) -> tuple[FluxCondition, ...]:
        """The flux conditions on ``side`` (none on a Dirichlet side; ``Neumann(0)`` if not named)."""
        cond = self.condition(side)
        if isinstance(cond, Dirichlet):
            return ()
        return cond if isinstance(cond, tuple) else (cond,)

    def inward_flux(self, side: str, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        """The heat entering through ``side``, ``k dT/dn``, summed over its flux conditions."""
        total = np.zeros(np.shape(T), dtype=float)
        for c in self.flux_conditions(side):
            total = total + c.inward_flux(x, t, T)
        return total

    def d_inward_flux(self, side: str, x: npt.ArrayLike, t: float, T: npt.ArrayLike) -> FloatArray:
        """``d(k dT/dn)/dT`` on ``side``, summed over its flux conditions."""
        total = np.zeros(np.shape(T), dtype=float)
        for c in self.flux_conditions(side):
            total = total + c.d_inward_flux(x, t, T)
        return total

    # -- materials by position -----------------------------------------------------------
    def region_index(self, x: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Per point of ``x``: 0 for the base material, ``i`` for the i-th region (the later wins)."""
        xx = np.asarray(x, dtype=float).reshape(self.dim, -1)
        index = np.zeros(xx.shape[1], dtype=np.int64)
        assert self.regions is not None
        for i, region in enumerate(self.regions.values(), start=1):
            index[region.contains(xx)] = i
        return index

    def conductivity(self, T: npt.ArrayLike, x: npt.ArrayLike) -> FloatArray:
        """``k(x, T)`` at points ``x`` (shape ``(dim, n)``), each in its region's material."""
        return self._by_region(x, T, lambda m, xs, Ts: m.k(Ts, xs))

    def d_conductivity(self, T: npt.ArrayLike, x: npt.ArrayLike) -> FloatArray:
        """``dk/dT`` at points ``x``, each in its region's material."""
        return self._by_region(x, T, lambda m, xs, Ts: m.dk(Ts, xs))

    def heat_capacity(self, x: npt.ArrayLike) -> FloatArray:
        """``rho c`` at points ``x``, each in its region's material."""
        xx = np.asarray(x, dtype=float).reshape(self.dim, -1)
        return self._by_region(xx, np.zeros(xx.shape[1]), lambda m, xs, Ts: np.broadcast_to(m.rho_c(xs), Ts.shape))

    def _by_region(self, x: npt.ArrayLike, T: npt.ArrayLike,
                   value: Callable[[Material, FloatArray, FloatArray], npt.ArrayLike]) -> FloatArray:
        xx = np.asarray(x, dtype=float).reshape(self.dim, -1)
        TT = np.broadcast_to(np.asarray(T, dtype=float), (xx.shape[1],))
        if not self.regions:
            return np.asarray(value(self.material, xx, TT), dtype=float)
        index = self.region_index(xx)
        out = np.empty(xx.shape[1])
        for i, m in enumerate(self.materials):
            on = index == i
            if on.any():
                out[on] = value(m, xx[:, on], TT[on])
        return out

    def _samples(self, per_axis: int = 7) -> FloatArray:
        """A lattice of points over the domain (its bounding box, the points inside), for checks of the data."""
        axes = [np.linspace(lo, up, per_axis) for lo, up in zip(self.domain.lower, self.domain.upper)]
        x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")])
        return x if isinstance(self.domain, Box) else x[:, self.domain.contains(x, tol=1e-9 * max(self.domain.lengths))]

    def _find_linear(self) -> bool:
        """Whether every conductivity is independent of T; a ``k(x, T)`` with
        ``temperature_dependent=None`` is evaluated at sample points for several T."""
        x = self._samples(5)
        for m in self.materials:
            if not callable(m.conductivity):
                continue
            if not m.space_dependent or m.temperature_dependent:
                return False
            if m.temperature_dependent is None:
                k0 = m.k(np.zeros(x.shape[1]), x)
                if any(not np.array_equal(m.k(np.full(x.shape[1], T), x), k0) for T in (1.0, -1.0, 300.0, 1e3)):
                    return False
        return True

    def _check_initial(self) -> None:
        """A callable initial field must give one finite value per point, checked at a few points."""
        if not callable(self.initial):
            return
        x = self._samples(3)
        try:
            with np.errstate(all="ignore"):  # a non-finite value is reported below, not warned about
                v = self.initial_values(x)
        except Exception as exc:
            raise ValueError(f"{self.name}: the initial field cannot be evaluated as f(x, t) with x of shape "
                             f"{x.shape}: {type(exc).__name__}: {exc}") from None
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{self.name}: the initial field is not finite at x = {tuple(x[:, int(np.argmin(np.isfinite(v)))])}")

    def _check_material(self) -> None:
        """Conductivity and heat capacity positive and finite over the domain, at the initial
        temperatures (where the data are callables, at a lattice of sample points)."""
        if not any(callable(m.conductivity) or callable(m.heat_capacity) for m in self.materials):
            return  # numbers, checked by Material
        x = self._samples()
        T = self.initial_values(x)
        for what, v in (("conductivity", self.conductivity(T, x)), ("heat capacity", self.heat_capacity(x))):
            bad = ~(np.isfinite(v) & (v > 0))
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"{self.name}: the {what} must be positive and finite; it is {float(v[i])!r} at "
                                 f"x = {tuple(float(c) for c in x[:, i])}, T = {float(T[i])!r}")

    @property
    def dirichlet_sides(self) -> tuple[str, ...]:
        """Sides with a prescribed temperature, in mapping order."""
        return tuple(s for s in self.domain.sides if isinstance(self.condition(s), Dirichlet))

    @property
    def neumann_sides(self) -> tuple[str, ...]:
        """Sides with a prescribed flux only (including the insulated default)."""
        return tuple(s for s in self.domain.sides if isinstance(self.condition(s), Neumann))

    @property
    def flux_sides(self) -> tuple[str, ...]:
        """Sides with any flux condition (Neumann, convection, radiation or a sum)."""
        return tuple(s for s in self.domain.sides if not isinstance(self.condition(s), Dirichlet))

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
            cond = self.condition(side)
            if on.any() and isinstance(cond, Neumann):
                flux[on] = cond(x[:, on], t)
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

    def boundary_kinds(self) -> dict[str, str]:
        """Each boundary part's kind of condition: ``"dirichlet"``, ``"neumann"`` (``"insulated"``
        where not named), ``"convection"``, ``"radiation"``, or a sum such as ``"convection+radiation"``."""
        out = {}
        for part in self.domain.sides:
            cond = self.boundary.get(part)
            if cond is None:
                out[part] = "insulated"
            elif isinstance(cond, tuple):
                out[part] = "+".join(type(c).__name__.lower() for c in cond)
            else:
                out[part] = type(cond).__name__.lower()
        return out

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
