"""What a solver returns: numpy arrays only, and a way to evaluate them anywhere."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
#: ``interpolator(x, nodal) -> values``: evaluates the discrete field with coefficients
#: ``nodal`` (shape ``(n,)``, the solver's own ordering) at points ``x`` (shape ``(dim, k)``).
Interpolator = Callable[[FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True, eq=False)
class Solution:
    """A solver's result at the problem's output times.

    Parameters
    ----------
    points
        The solver's own points, shape ``(dim, n)``: particles, nodes or DOF locations.
    times
        Output times, shape ``(m,)``.
    values
        Temperatures, shape ``(m, n)``: ``values[i]`` at ``times[i]`` on ``points``.
    counters
        Work counters, named as :data:`comparison.records.COUNTERS` (``steps``, ``nnz``, ``dofs``, ``nonlinear_iterations`` ...).
    interpolator
        The method's own reconstruction (FEM basis, MLS). Without it, :meth:`evaluate`
        interpolates linearly: on a tensor grid by :class:`scipy.interpolate.RegularGridInterpolator`,
        otherwise by Delaunay triangulation (nearest point outside the hull).
    coefficients
        The interpolator's coefficients when they are not ``values`` (for instance
        MLS nodal parameters); shape ``(m, ncoef)``.
    """

    points: FloatArray
    times: FloatArray
    values: FloatArray
    counters: Mapping[str, Any] = field(default_factory=dict)
    interpolator: Interpolator | None = None
    coefficients: FloatArray | None = None

    def __post_init__(self) -> None:
        pts = np.atleast_2d(np.asarray(self.points, dtype=float))
        times = np.atleast_1d(np.asarray(self.times, dtype=float))
        vals = np.atleast_2d(np.asarray(self.values, dtype=float))
        if vals.shape != (times.size, pts.shape[1]):
            raise ValueError(
                f"values has shape {vals.shape}, expected (len(times), n) = {(times.size, pts.shape[1])}"
            )
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "counters", dict(self.counters))
        if self.coefficients is not None:
            object.__setattr__(self, "coefficients", np.atleast_2d(np.asarray(self.coefficients, dtype=float)))

    def __getattr__(self, name: str) -> Any:
        counters = self.__dict__.get("counters", {})
        if name in counters:
            return counters[name]
        raise AttributeError(name)

    @property
    def dim(self) -> int:
        """Number of space dimensions."""
        return self.points.shape[0]

    @property
    def n_points(self) -> int:
        """Number of the solver's own points."""
        return self.points.shape[1]

    def time_index(self, t: float) -> int:
        """Index of output time ``t`` (relative tolerance 1e-9)."""
        i = int(np.argmin(np.abs(self.times - t)))
        if abs(self.times[i] - t) > 1e-9 * max(1.0, abs(t)):
            raise ValueError(f"t = {t} is not an output time of this solution ({', '.join(map(str, self.times))})")
        return i

    def at(self, t: float) -> FloatArray:
        """The values on the solver's points at output time ``t``."""
        return self.values[self.time_index(t)]

    def evaluate(self, x: npt.ArrayLike, t: float) -> FloatArray:
        """The discrete field at points ``x`` (shape ``(dim, k)``) and output time ``t``."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            x = x.reshape(self.dim, -1)
        i = self.time_index(t)
        if self.interpolator is not None:
            nodal = self.values[i] if self.coefficients is None else self.coefficients[i]
            return np.asarray(self.interpolator(x, nodal), dtype=float)
        return self._linear(x, self.values[i])

    # -- default linear reconstruction -------------------------------------------------
    @cached_property
    def _grid(self) -> tuple[tuple[FloatArray, ...], npt.NDArray[np.intp]] | None:
        """Axes and the point ordering when the points form a full tensor grid."""
        axes = tuple(np.unique(np.round(c, 12)) for c in self.points)
        if int(np.prod([a.size for a in axes])) != self.n_points:
            return None
        idx = [np.searchsorted(a, np.round(c, 12)) for a, c in zip(axes, self.points)]
        flat = np.ravel_multi_index(idx, tuple(a.size for a in axes))
        if np.unique(flat).size != self.n_points:
            return None
        order = np.empty(self.n_points, dtype=np.intp)
        order[flat] = np.arange(self.n_points)
        return axes, order

    @cached_property
    def _delaunay(self) -> Any:
        from scipy.spatial import Delaunay

        return Delaunay(self.points.T)

    def _linear(self, x: FloatArray, v: FloatArray) -> FloatArray:
        if self.dim == 1:
            order = np.argsort(self.points[0])
            return np.interp(x[0], self.points[0, order], v[order])
        grid = self._grid
        if grid is not None:
            from scipy.interpolate import RegularGridInterpolator

            axes, order = grid
            table = v[order].reshape(tuple(a.size for a in axes))
            rgi = RegularGridInterpolator(axes, table, bounds_error=False, fill_value=None)
            return rgi(x.T)
        from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

        out = LinearNDInterpolator(self._delaunay, v)(x.T)
        bad = ~np.isfinite(out)
        if bad.any():
            out[bad] = NearestNDInterpolator(self.points.T, v)(x.T[bad])
        return out
