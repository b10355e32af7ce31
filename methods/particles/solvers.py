"""The particle solvers: FO-SSPH (the paper's method), plain SPH, SPH with the Brookshaw
Laplacian, CSPM and MSPH, in 1D, 2D and 3D, on a box and on the curved and holed domains of
:mod:`comparison.geometry`, with constant, temperature- or space-dependent k, a varying
heat capacity and regions of other materials.

Composition, shared by all: particles (:mod:`.particleset`), neighbour pairs
(:mod:`.neighbours`), sparse operators built once (:mod:`.operators`), the flux constraints
of the boundary particles (:mod:`.boundary`), boundary data from the Problem, and the shared
time integrators (:mod:`.integrators`).

The equation per particle is :math:`\\rho c_i\\,\\dot T_i = [A T]_i + [C q]_i + s_i`, with ``A``
the conduction operator (conductivity inside), ``q`` the prescribed inward fluxes of the
flux constraints (:class:`~.boundary.BoundaryFluxes`) and ``C`` their way in.

Boundary conditions
-------------------
* Dirichlet particles (those on a Dirichlet part) are held at their (possibly
  time-dependent) values; the free particles see them through an affine vector.
* Flux conditions (Neumann, convection :math:`-h(T - T_\\infty)`, radiation, sums) act on
  the boundary particles through their outward normals (:mod:`.boundary`):

  - split methods (``fo-ssph``, ``sph``, spec 2.3): the pass-1 flux of a boundary particle
    is projected, :math:`\\mathbf q \\leftarrow \\mathbf q - (\\mathbf n\\cdot\\mathbf q)\\mathbf n + \\mathbf n q_n`;
    on a box side (:math:`\\mathbf n = \\pm\\mathbf e_a`) that is the overwrite of the
    component :math:`k q_a` by the prescribed flux times the normal sign;
  - Laplacian-form methods (``cspm``, ``msph``): the prescribed normal derivative
    :math:`g = q_n/k` enters the particle's own Taylor system (MSPH: the equation of the
    gradient component along which the normal is largest is replaced by
    :math:`\\mathbf n\\cdot\\nabla T = g`, on a box :math:`Q_a = g_a`; CSPM: that component of
    the gradient is solved from the constraint);
  - ``sph-brookshaw``: the truncated sum is the weak zero-flux condition of spec 3.1, and a
    flux adds :math:`-(\\boldsymbol\\beta_i\\cdot\\mathbf n)\\,q_n` with
    :math:`\\boldsymbol\\beta_i = 2\\sum_j\\omega_{ij}(\\mathbf x_j - \\mathbf x_i)`, the term that makes
    the truncated sum vanish for the linear field with that normal flux.

  Convection is linear (``L = A + C diag(-h) S`` plus an affine part); radiation, a
  time-dependent ``h`` and k(T) go through the nonlinear right-hand side.

Measured off the box (manufactured disk, ``tests/test_particles_domains.py``)
---------------------------------------------------------------------------
Orders on regular sets (N = 11, 21, 41, h = dx): MSPH 2.0 - 2.2 with Dirichlet, Neumann,
convection and radiation, and 2.0 - 2.5 on irregular (jitter 0.25), Poisson-disc and gmsh-node
sets; FO-SSPH 1.8 with Dirichlet. The rightmost eigenvalue of ``L`` at N = 21 (jitter 0.25 for
``irregular``), Dirichlet | Neumann:

* fo-ssph: regular -0.8 | +1.9, irregular -0.05 | +5.2, Poisson +14 | +18, mesh +17 | +19;
* sph: regular -0.7 | +0.35, irregular +0.2 | +1.5, Poisson +7 | +7.6, mesh +7 | +7.3;
* sph-brookshaw: -4.7 | 0, -4.5 | 0, -4.1 | 0, -4.7 | 0;
* cspm: -5.6 | 0, -5.7 | +33, +48 | +62, +65 | +74;
* msph: -5.8 | 0, -5.8 | 0, -5.7 | 0, -5.7 | 0.

(0: round-off, the constant of a pure Neumann problem.) The split methods therefore refuse flux
conditions off the box (:meth:`SplitSolver.supports`, unless ``allow_unstable``); their growth
comes from the boundary particles' rows of the two-pass operator, not from the projection
(dropping the tangential flux there leaves max Re at +1.4). Irregular sets are the other
half of issue #12 (the operators' stability).

Linear problems are one sparse operator ``L`` on the free particles plus an affine
vector, so an explicit Euler step is a single fused sparse mat-vec: with
``backend="numba"`` (the default when numba is installed) a compiled kernel runs all the
steps between two output times in one call (compiled in ``setup``, counted as ``jit_s``);
``backend="scipy"`` steps with scipy's kernels. Time-dependent data are evaluated at many
times in one call where the data allow it (:func:`.boundary.at_times`, ``affine_at``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
from scipy import sparse

from comparison.problem import Box, Dirichlet, Problem, evaluate_field, varies_in_time
from comparison.registry import register_solver
from comparison.solution import Solution
from comparison.solver import ParameterError, Solver
from comparison.timestep import fixed_step, implicit_step

from . import boundary as bnd
from . import operators as ops
from .integrators import (
    BACKENDS,
    DEFAULT_BACKEND,
    EXPLICIT,
    INTEGRATORS,
    SemiDiscrete,
    check_backend,
    compiled_euler,
    integrate,
    numba_available,
    stability_estimate,
    warm_stability,
)
from .kernels import KERNELS, get_kernel
from .kernels_scipy import Product
from .neighbours import Pairs, find_pairs
from .particleset import BOX_DISTRIBUTIONS, DISTRIBUTIONS, VOLUMES, particle_set

FloatArray = npt.NDArray[np.float64]

COMMON_PARAMETERS: dict[str, Any] = {
    "h_factor": 1.0,
    "kernel": "cubic",
    "distribution": "regular",
    "gamma": 0.5,
    "seed": 0,
    "volume": "uniform",
    "dt": "auto",
    "time_integrator": "euler",
    "theta": 1.0,
    "allow_unstable": False,
    "backend": DEFAULT_BACKEND,
}
COMMON_CHOICES: dict[str, tuple[Any, ...]] = {
    "kernel": KERNELS,
    "distribution": DISTRIBUTIONS,
    "volume": VOLUMES,
    "time_integrator": INTEGRATORS,
    "backend": BACKENDS,
}
#: What every particle solver handles beyond Dirichlet and Neumann data on a box (``Problem.features``).
FEATURES = frozenset({"convection", "radiation", "flux-sum", "k(x)", "heat-capacity(x)", "regions",
                      "domain:disk", "domain:annulus", "domain:polygon", "domain:gmshdomain"})
#: ``SemiDiscrete`` takes ``affine_at`` (c at several times at once) where the integrators know it.
_AFFINE_AT = "affine_at" in {f.name for f in dataclasses.fields(SemiDiscrete)}


def _split_columns(L: sparse.csr_matrix, free: npt.NDArray[np.intp], fixed: npt.NDArray[np.intp],
                   in_place: bool = False) -> tuple[sparse.csr_matrix, sparse.csr_matrix]:
    """``(L[free][:, free], L[free][:, fixed])``, entries in the same order: compiled, in two passes
    over the free rows (counts, then fill), holding no copy of ``L`` (scipy's fancy indexing copies
    the rows once per product; a 3D operator of 10^6 particles is ~2 GB a copy). ``in_place``: the
    free block is written over ``L``'s own arrays (``free`` ascending; ``L`` is spoilt), so that it
    takes no memory of its own."""
    L = sparse.csr_matrix(L)
    in_place = in_place and bool(np.all(np.diff(free) > 0))
    n = L.shape[1]
    itype = L.indices.dtype
    where = np.full(n, -1, dtype=np.int64)  # a column's place among the free (>= 0) or the fixed (< 0: -1 - k)
    where[free] = np.arange(free.size)
    where[fixed] = -1 - np.arange(fixed.size)
    rows = np.asarray(free, dtype=np.int64)
    ptr_f, ptr_d = np.zeros(rows.size + 1, dtype=np.int64), np.zeros(rows.size + 1, dtype=np.int64)
    kernels = _split_kernels()
    kernels[0](L.indptr, L.indices, where, rows, ptr_f, ptr_d)
    if in_place:  # every entry is written at or before the place it is read from
        idx_f, val_f = L.indices[:int(ptr_f[-1])], L.data[:int(ptr_f[-1])]
    else:
        idx_f, val_f = np.empty(int(ptr_f[-1]), dtype=itype), np.empty(int(ptr_f[-1]))
    idx_d, val_d = np.empty(int(ptr_d[-1]), dtype=itype), np.empty(int(ptr_d[-1]))
    kernels[1](L.indptr, L.indices, L.data, where, rows, ptr_f, ptr_d, idx_f, val_f, idx_d, val_d)
    return (sparse.csr_matrix((val_f, idx_f, ptr_f.astype(itype)), shape=(rows.size, free.size)),
            sparse.csr_matrix((val_d, idx_d, ptr_d.astype(itype)), shape=(rows.size, fixed.size)))


@functools.cache
def _split_kernels() -> tuple[Callable[..., None], Callable[..., None]]:
    """The two passes of :func:`_split_columns`, compiled by numba (cached on disk), else in Python."""

    def count(indptr, indices, where, rows, ptr_f, ptr_d):  # pragma: no cover - compiled
        for r in range(rows.size):
            i = rows[r]
            nf = 0
            for k in range(indptr[i], indptr[i + 1]):
                if where[indices[k]] >= 0:
                    nf += 1
            ptr_f[r + 1] = ptr_f[r] + nf
            ptr_d[r + 1] = ptr_d[r] + (indptr[i + 1] - indptr[i] - nf)

    def fill(indptr, indices, data, where, rows, ptr_f, ptr_d, idx_f, val_f, idx_d, val_d):  # pragma: no cover
        for r in range(rows.size):
            i = rows[r]
            a, b = ptr_f[r], ptr_d[r]
            for k in range(indptr[i], indptr[i + 1]):
                w = where[indices[k]]
                if w >= 0:
                    idx_f[a] = w
                    val_f[a] = data[k]
                    a += 1
                else:
                    idx_d[b] = -1 - w
                    val_d[b] = data[k]
                    b += 1

    if not numba_available():  # pragma: no cover - numba is a dependency
        return count, fill
    import numba

    jit = numba.njit(cache=True, nogil=True)
    return jit(count), jit(fill)


def _rows(M: sparse.spmatrix, scale: float | FloatArray) -> sparse.csr_matrix:
    """``diag(scale) M`` (a number: ``scale * M``)."""
    if np.isscalar(scale):
        return sparse.csr_matrix(float(scale) * M)  # type: ignore[arg-type]
    return sparse.csr_matrix(sparse.diags(np.asarray(scale, dtype=float)) @ M)


@dataclass(frozen=True, eq=False)
class ScatteredLinear:
    """The field between particles off the box: linear on the Delaunay triangulation of the particles,
    found by matplotlib's trapezoid-map :class:`~matplotlib.tri.TrapFinder` (scipy's ``find_simplex``
    walks slowly on these sets, whose lattice and circle points are cocircular: measured 0.3 - 4 s a
    point), the nearest particle's value outside the hull."""

    points: FloatArray

    def __call__(self, x: FloatArray, nodal: FloatArray) -> FloatArray:
        from matplotlib.tri import LinearTriInterpolator, Triangulation
        from scipy.spatial import Delaunay, cKDTree

        x = np.asarray(x, dtype=float).reshape(self.points.shape[0], -1)
        nodal = np.asarray(nodal, dtype=float)
        out = nodal[cKDTree(self.points.T).query(x.T)[1]]  # outside the hull: the nearest particle
        tri = Triangulation(self.points[0], self.points[1], Delaunay(self.points.T).simplices)
        inside = np.ma.filled(LinearTriInterpolator(tri, nodal)(x[0], x[1]).astype(float), np.nan)
        return np.where(np.isfinite(inside), inside, out)


class ParticleSolver(Solver):
    """What the particle solvers share: particles, boundary data, assembly, stepping.

    A subclass implements :meth:`discretise` (operators that do not depend on the
    conductivity), :meth:`operator` (the conduction operator ``A`` for given conductivities),
    :meth:`flux_matrix` (``C``) and :meth:`conduction` (the nonlinear ``A(T) T + C q`` for k(T)).
    """

    family: ClassVar[str] = "particle"
    requires: ClassVar[tuple[str, ...]] = ("scipy",)
    parameters: ClassVar[dict[str, Any]] = dict(COMMON_PARAMETERS)
    choices: ClassVar[dict[str, tuple[Any, ...]]] = dict(COMMON_CHOICES)
    features: ClassVar[frozenset[str]] = FEATURES
    #: pairs including (i, i)
    self_pairs: ClassVar[bool] = False
    #: whether flux conditions may have any normal (False: a box's sides only)
    any_normal: ClassVar[bool] = True

    # -- interface ------------------------------------------------------------------------
    @classmethod
    def resolve(cls, params: Any = None) -> dict[str, Any]:
        """As :meth:`Solver.resolve`; ``dt`` is a number or ``"auto"`` (also None), the default:
        explicit integrators take 0.8 of the stability limit measured from the operator's
        spectrum, theta the rule of :func:`comparison.timestep.implicit_step`, the exponential
        integrator one step per output interval. The paper's 1e-5 (spec 2.4 [A]) is set by its study."""
        params = dict(params or {})
        if "dt" in params and params["dt"] is None:
            params["dt"] = "auto"
        p = super().resolve(params)
        cls.check_values(p)
        return p

    @classmethod
    def check_values(cls, p: Mapping[str, Any]) -> None:
        """Refuse impossible values, naming them: called by :meth:`resolve`, so a bad value stops
        a study when its jobs are made, before anything runs."""
        if not p["h_factor"] > 0:
            raise ParameterError(f"{cls.name}: h_factor={p['h_factor']!r} must be positive")
        if not 0.0 <= p["gamma"] < 1.0:
            raise ParameterError(f"{cls.name}: gamma={p['gamma']!r} must be in [0, 1)")
        if p["seed"] < 0:
            raise ParameterError(f"{cls.name}: seed={p['seed']!r} must not be negative")
        if not 0.0 <= p["theta"] <= 1.0:
            raise ParameterError(
                f"{cls.name}: theta={p['theta']!r} must lie in [0, 1] (1 backward Euler, 0.5 Crank-Nicolson)"
            )

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if problem.dim not in (1, 2, 3):
            return False, f"{problem.dim}D domains are not supported"
        box = isinstance(problem.domain, Box)
        if box and self.params["distribution"] not in BOX_DISTRIBUTIONS:
            return False, (f"distribution={self.params['distribution']!r} needs a meshed domain; "
                           f"on a box use one of {', '.join(BOX_DISTRIBUTIONS)}")
        if not box and not self.any_normal and problem.flux_sides:
            return False, (f"{self.name} imposes flux conditions on a box's sides only (normal +-e_a); "
                           f"{', '.join(problem.flux_sides)} of the {type(problem.domain).__name__} carry flux conditions")
        return True, None

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        p = self.given(params)
        return 2.0 if p["distribution"] == "regular" or (p["distribution"] == "irregular" and p["gamma"] == 0) else 1.0

    def _step(self) -> float | None:
        """The given ``dt``; for ``"auto"``: None (the integrator's own rule) or, for theta, the
        implicit rule of :mod:`comparison.timestep`."""
        p = self.params
        if p["dt"] != "auto":
            return fixed_step(p["dt"], self.spacing)
        return implicit_step(self.problem, self.spacing) if p["time_integrator"] == "theta" else None

    def setup(self, problem: Problem, resolution: int, **params: Any) -> None:
        p = self.bind(params)  # checked by resolve
        self.spacing = problem.domain.spacing(resolution)
        try:
            check_backend(p["backend"])
        except ParameterError as err:
            raise ParameterError(f"{self.name}: {err}") from None
        ok, reason = self.supports(problem)
        if not ok:
            raise ParameterError(f"{self.name}: {reason}")
        if p["time_integrator"] in ("theta", "exponential") and not problem.is_linear:
            raise ParameterError(
                f"{self.name}: time_integrator={p['time_integrator']!r} needs a linear problem (no k(T), no radiation); "
                "use 'euler' or 'rk4'"
            )
        self.params, self.problem = p, problem
        dim = problem.dim
        ps = particle_set(problem.domain, resolution, p["distribution"], p["gamma"], p["seed"], p["volume"])
        kernel = get_kernel(p["kernel"], dim)
        self.ps, self.kernel = ps, kernel
        self.pairs = find_pairs(ps.x, ps.spacing, p["h_factor"], kernel.support, include_self=self.self_pairs)
        x = ps.x
        # boundary sets (positions do not move, so the masks are fixed)
        self.dmask = np.zeros(ps.n, dtype=bool)
        for part in problem.dirichlet_sides:
            self.dmask[ps.boundary[part]] = True
        self.free = np.flatnonzero(~self.dmask)
        self.fixed = np.flatnonzero(self.dmask)
        xf = x[:, self.fixed]
        #: the Dirichlet parts in mapping order (a later one wins where parts meet), each with its fixed particles
        self.dirichlet_parts = [(cond, np.isin(self.fixed, ps.boundary[part])) for part, cond in problem.boundary.items()
                                if isinstance(cond, Dirichlet)]
        self.dirichlet_parts = [(c, on) for c, on in self.dirichlet_parts if on.any()]
        self._xf = xf
        self.fb = bnd.flux_boundary(problem, ps.boundary, ps.normals, self.dmask)
        self.fluxes = bnd.BoundaryFluxes(problem, self.fb, x)
        #: per axis, the particles with a flux constraint along it (a box's sides: spec 2.3's Neumann rows)
        self.neumann_rows = self.fb.rows() if self.fb.axis_aligned else [np.zeros(ps.n, dtype=bool) for _ in range(dim)]
        self.counters: dict[str, Any] = {"dofs": int(self.free.size), "particles": ps.n,
                                          "neighbour_pairs": int(self.pairs.i.size)}
        self.counters.update(self._quality())
        mats = problem.materials
        plain = not problem.regions
        self.rho_c: float | FloatArray = (float(problem.material.heat_capacity)
                                          if plain and not callable(problem.material.heat_capacity)
                                          else problem.heat_capacity(x))
        #: a number (one constant k), the values k(x_i) (linear, varying), or None (k depends on T)
        self.k: float | FloatArray | None
        if problem.has_nonlinear_conductivity:
            self.k = None
        elif plain and not callable(problem.material.conductivity):
            self.k = float(problem.material.conductivity)
        else:
            self.k = problem.conductivity(np.zeros(ps.n), x)
        self.k_of_x = not plain or any(m.space_dependent for m in mats)
        self.discretise()
        self.system = self._semi_discrete()
        if p["time_integrator"] == "euler" and p["backend"] == "numba" and self.system.is_linear:
            stepper = compiled_euler(self.system)  # the operator's layout: setup time
            with self.jit():  # compiling, or loading the cached machine code
                stepper.warm()
        if p["time_integrator"] in EXPLICIT:
            dt = self._step()
            with self.jit():  # the Lanczos machine code (numba's disk cache); with a step given, the
                warm_stability(compiled=dt is None)  # kernels' steps only where the bound does not suffice
            # the stable step (or the check of the step given), in set-up; its own time is the counter stability_s
            stability_estimate(self.system, dt, p["time_integrator"])

    def _quality(self) -> dict[str, float]:
        """``min_spacing_over_h`` and ``fill_distance_over_h`` of the particle set (on a regular
        box lattice ``dx`` and ``sqrt(d) dx / 2``, exactly)."""
        p, ps = self.params, self.ps
        if isinstance(self.problem.domain, Box) and (p["distribution"] == "regular" or p["gamma"] == 0):
            return {"min_spacing_over_h": 1.0 / p["h_factor"], "fill_distance_over_h": np.sqrt(ps.dim) / 2 / p["h_factor"]}
        return ps.quality(self.problem.domain, p["h_factor"])

    def solve(self) -> Solution:
        problem, p = self.problem, self.params
        T0 = problem.initial_values(self.ps.x)
        u0 = T0[self.free]
        times = np.asarray(problem.output_times)
        uvals, report = integrate(self.system, u0, times, p["time_integrator"], dt=self._step(), theta=p["theta"],
                                  allow_unstable=p["allow_unstable"], backend=p["backend"])
        values = np.empty((times.size, self.ps.n))
        values[:, self.free] = uvals
        if self.fixed.size:
            values[:, self.fixed] = self._dirichlet_at(times)
        counters = dict(self.counters)
        counters.update(steps=report.steps, dt=report.dt, **report.counters)
        if report.dt_stable is not None:
            counters["dt_stable"] = report.dt_stable
        interpolator = None if isinstance(problem.domain, Box) else ScatteredLinear(self.ps.x)
        return Solution(points=self.ps.x, times=times, values=values, counters=counters, interpolator=interpolator)

    def release_unit_operator(self) -> bool:
        """Let go of the unit-conductivity operator (:attr:`L_unit`) for the linear system to take
        its memory; True where it did (a solver that can build it again on demand overrides this)."""
        return False

    # -- method-specific ---------------------------------------------------------------------
    def discretise(self) -> None:
        """Build the operators that do not depend on the conductivity."""
        raise NotImplementedError

    def operator(self, k: float | FloatArray) -> sparse.csr_matrix:
        """``A``: the conduction operator for conductivities ``k`` (a number or per particle),
        flux constraints imposed, their data left out (``C q``)."""
        raise NotImplementedError

    def flux_matrix(self, k: float | FloatArray) -> sparse.csr_matrix:
        """``C`` (``n x m``): the prescribed fluxes ``q`` of the constraints into the right-hand side."""
        raise NotImplementedError

    def conduction(self, T: FloatArray, q: FloatArray) -> FloatArray:
        """:math:`\\nabla\\cdot(k(x, T)\\nabla T)` at the particles with the constraint fluxes ``q`` (k depends on T)."""
        raise NotImplementedError

    # -- materials -------------------------------------------------------------------------
    def _k_T(self, T: FloatArray) -> FloatArray:
        """k at the particles and temperatures ``T``."""
        pr = self.problem
        return pr.material.k(T) if not self.k_of_x else pr.conductivity(T, self.ps.x)

    def _dk_T(self, T: FloatArray) -> FloatArray:
        pr = self.problem
        return pr.material.dk(T) if not self.k_of_x else pr.d_conductivity(T, self.ps.x)

    # -- boundary data ----------------------------------------------------------------------
    def _dirichlet_values(self, t: float) -> FloatArray:
        v = np.zeros(self.fixed.size)
        for cond, on in self.dirichlet_parts:
            v[on] = cond(self._xf[:, on], t)
        return v

    def _dirichlet_at(self, ts: FloatArray) -> FloatArray:
        """The Dirichlet values at every time of ``ts``, shape ``(len(ts), n_fixed)``."""
        v = np.zeros((np.size(ts), self.fixed.size))
        for cond, on in self.dirichlet_parts:
            v[:, on] = bnd.at_times(cond.value, self._xf[:, on], ts)
        return v

    def _source(self, t: float) -> FloatArray:
        if not self.problem.has_source:
            return np.zeros(self.ps.n)
        return self.problem.source_values(self.ps.x, t)

    def _boundary_time_dependent(self) -> bool:
        pr, t_end = self.problem, self.problem.t_end
        for cond, on in self.dirichlet_parts:
            if varies_in_time(cond.value, self._xf[:, on], t_end):
                return True
        return self.fluxes.time_dependent or varies_in_time(pr.source, self.ps.x, t_end)

    # -- the semi-discrete system on the free particles -----------------------------------
    def _semi_discrete(self) -> SemiDiscrete:
        pr, fl, fb = self.problem, self.fluxes, self.fb
        free, fixed = self.free, self.fixed
        rc = self.rho_c
        const = not self._boundary_time_dependent()
        if pr.is_linear and fl.linear:
            k = self.k
            assert k is not None
            b = fl.coefficient()
            if np.isscalar(k) and np.isscalar(rc):
                scale = float(k) / float(rc)  # type: ignore[arg-type]
                L = self.L_unit if scale == 1.0 else sparse.csr_matrix(scale * self.L_unit)
            else:
                L = _rows(self.operator(k), 1.0 / rc)
            C = self.flux_matrix(k) if fb.m else None
            if C is not None and b.any():
                L = sparse.csr_matrix(L + _rows(C @ sparse.diags(b) @ fb.select(), 1.0 / rc))
            # L is the system's own where it is a copy, or where the solver can build its unit operator again
            own = L is not self.L_unit or self.release_unit_operator()
            L_ff, L_fd = _split_columns(L, free, fixed, in_place=own)
            del L  # the memory of a large 3D operator: reused by L_ff in place, or let go
            C_f = _rows(C, 1.0 / rc)[free] if C is not None else None
            self.counters["nnz"] = int(L_ff.nnz)
            rc_f = rc if np.isscalar(rc) else np.asarray(rc)[free]

            def c_of_t(t: float) -> FloatArray:
                c = self._source(t)[free] / rc_f
                if C_f is not None:
                    c = c + C_f @ fl.affine(t)
                if fixed.size:
                    c = c + L_fd @ self._dirichlet_values(t)
                return c

            def c_at(ts: FloatArray) -> FloatArray:
                """``c`` at every time of ``ts`` (shape ``(len(ts), n_free)``), the data in as few calls as they allow."""
                ts = np.atleast_1d(np.asarray(ts, dtype=float))
                if pr.has_source:
                    c = bnd.at_times(pr.source, self.ps.x[:, free], ts) / rc_f
                else:
                    c = np.zeros((ts.size, free.size))
                if C_f is not None:
                    c = c + (C_f @ fl.affine_at(ts).T).T
                if fixed.size:
                    c = c + (L_fd @ self._dirichlet_at(ts).T).T
                return c

            self.c_of_t, self.c_at = c_of_t, c_at
            affine: FloatArray | Callable[[float], FloatArray] = c_of_t(0.0) if const else c_of_t

            def rhs(t: float, u: FloatArray) -> FloatArray:
                return L_ff @ u + (affine if const else c_of_t(t))  # type: ignore[operator]

            extra = {"affine_at": c_at} if _AFFINE_AT and not const else {}
            return SemiDiscrete(n=free.size, rhs=rhs, L=L_ff, affine=affine, affine_constant=const,
                                stability_operator=L_ff, **extra)
        return self._nonlinear(const)

    def _nonlinear(self, const: bool) -> SemiDiscrete:
        """k(T), radiation or a time-dependent h: the right-hand side evaluated as it is."""
        pr, fl, fb = self.problem, self.fluxes, self.fb
        free, fixed = self.free, self.fixed
        rc = self.rho_c
        T_lo, T_hi = self._temperature_range()
        Ts = np.linspace(T_lo, T_hi, 21)
        if self.k is None:
            k_hi: float | FloatArray = (float(np.max(pr.material.k(np.linspace(T_lo, T_hi, 201)))) if not self.k_of_x
                                        else np.max([pr.conductivity(np.full(self.ps.n, T), self.ps.x) for T in Ts], axis=0))
        else:
            k_hi = self.k
        b_hi = np.min([fl.derivative(0.0, np.full(fb.m, T)) for T in Ts], axis=0) if fb.m else np.zeros(0)
        if np.isscalar(k_hi) and np.isscalar(rc):
            stab = sparse.csr_matrix((float(k_hi) / float(rc)) * self.L_unit)  # type: ignore[arg-type]
        else:
            stab = _rows(self.operator(k_hi), 1.0 / rc)
        if fb.m and b_hi.any():
            stab = stab + _rows(self.flux_matrix(k_hi) @ sparse.diags(b_hi) @ fb.select(), 1.0 / rc)
        stab = sparse.csr_matrix(sparse.csr_matrix(stab)[free][:, free])
        if self.k is not None:  # linear conduction, nonlinear boundary: A T + C q(T)
            A = Product(self.operator(self.k))
            C = Product(self.flux_matrix(self.k)) if fb.m else None

            def conduction(T: FloatArray, q: FloatArray) -> FloatArray:
                return A(T) + (C(q) if C is not None else 0.0)
        else:
            conduction = self.conduction
        T = np.zeros(self.ps.n)
        cache: dict[str, Any] = {}
        on = fb.particle

        def rhs(t: float, u: FloatArray) -> FloatArray:
            if const:
                if "s" not in cache:
                    cache["s"], cache["Td"] = self._source(t), self._dirichlet_values(t)
                s, Td = cache["s"], cache["Td"]
            else:
                s, Td = self._source(t), self._dirichlet_values(t)
            T[free] = u
            T[fixed] = Td
            q = fl.total(t, T[on]) if fb.m else np.zeros(0)
            return ((conduction(T, q) + s) / rc)[free]

        self.counters["nnz"] = int(stab.nnz)
        return SemiDiscrete(n=free.size, rhs=rhs, stability_operator=stab)

    def _temperature_range(self) -> tuple[float, float]:
        """The range of the initial, boundary and ambient temperatures, widened by 5%
        (the maximum principle keeps T there when there are no sources or fluxes)."""
        pr = self.problem
        vals = [pr.initial_values(self.ps.x)]
        for t in (0.0, pr.t_end):
            vals.append(self._dirichlet_values(t))
            for _, xs, conds in self.fluxes.groups:
                vals.extend(evaluate_field(cond.ambient, xs, t) for cond in conds if hasattr(cond, "ambient"))
        v = np.concatenate(vals)
        lo, hi = float(v.min()), float(v.max())
        span = max(hi - lo, 1e-12)
        return lo - 0.05 * span, hi + 0.05 * span

    def _k_max(self) -> float:
        """Largest conductivity over the range of the initial and boundary temperatures."""
        lo, hi = self._temperature_range()
        return float(np.max(self.problem.material.k(np.linspace(lo, hi, 201))))


def irregular_multid(params: Mapping[str, Any], problem: Problem) -> bool:
    """Whether ``params`` put jittered particles in a 2D or 3D ``problem``."""
    return problem.dim > 1 and params["distribution"] != "regular" and params["gamma"] > 0


#: Why the two-pass operator is refused on irregular 2D/3D particles (tests/test_particles_stability.py).
TWO_PASS_UNSTABLE = (
    "the two-pass operator sum_b G_b G_b has eigenvalues with positive real part on irregular 2D/3D particles "
    "(max Re/rho +0.06 to +0.11 at gamma 0.5 on 13 x 13 and 6^3, +0.008 at 0.25 on 31 x 31, and on a periodic set "
    "without boundary: the diagonal of the difference gradient, methods/particles/stability.py)"
)
#: FO-SSPH's stabilisations on irregular particles (see :class:`FOSSPH`).
STABILISATIONS: tuple[str, ...] = ("none", "consistent")


class SplitSolver(ParticleSolver):
    """The first-order split :math:`q = \\nabla T`, :math:`\\rho c\\,\\dot T = \\nabla\\cdot(k q)` (spec 2.3)
    with a sparse gradient ``G`` built by :meth:`gradient`; the fluxes of the constrained particles
    projected between the passes (:func:`.boundary.flux_projection`)."""

    def gradient(self) -> list[sparse.csr_matrix]:
        raise NotImplementedError

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if not isinstance(problem.domain, Box) and problem.flux_sides and not self.params["allow_unstable"]:
            where = type(problem.domain).__name__.lower()
            return False, (f"{self.name}: with flux conditions on the {where} the split operator has "
                           "eigenvalues with positive real part, so a run grows (measured on the manufactured disk, "
                           "Neumann, regular particles: max Re +1.9 at N = 21 and h = dx, +25 at h = 1.3 dx; "
                           "on the L-shape +0.3 and +51); allow_unstable=true runs it anyway")
        return super().supports(problem)

    #: the two-pass operator at k = 1 (:attr:`L_unit`), None once released
    _L_unit: sparse.csr_matrix | None = None

    @property
    def L_unit(self) -> sparse.csr_matrix:
        """The two-pass operator at k = 1, built again if it was released (a linear run's system
        holds its own copy, so the solver does not keep a second one: 1.7 GB at 10^6 particles in 3D)."""
        if self._L_unit is None:
            self._L_unit = self._unit_operator()
        return self._L_unit

    @L_unit.setter
    def L_unit(self, value: sparse.csr_matrix) -> None:
        self._L_unit = value

    def release_unit_operator(self) -> bool:
        self._L_unit = None
        return True

    def _unit_operator(self) -> sparse.csr_matrix:
        if self.aligned:  # a box's sides: the projection zeroes the rows (spec 2.3)
            return ops.split_laplacian(self.G, self.neumann_rows)
        return bnd.split_operator(self.G, self.P)

    def discretise(self) -> None:
        self.G = G = self.gradient()
        fb = self.fb
        self.aligned = fb.axis_aligned
        self.P, self.B = bnd.flux_projection(fb)
        self.L_unit = self._unit_operator()
        if fb.m:
            self.C = bnd.split_flux(G, self.B)
            a, sign = fb.axis()
            self._axis, self._sign = a, sign
        self._G = [Product(Ga) for Ga in G]  # conduction()'s products (a nonlinear run: every step)

    def operator(self, k: float | FloatArray) -> sparse.csr_matrix:
        if np.isscalar(k):
            return _rows(self.L_unit, float(k))  # type: ignore[arg-type]
        return bnd.split_operator(self.G, self.P, np.asarray(k))

    def flux_matrix(self, k: float | FloatArray) -> sparse.csr_matrix:
        return self.C

    def conduction(self, T: FloatArray, q: FloatArray) -> FloatArray:
        kT = self._k_T(T)
        rows, n = self.neumann_rows, self.ps.n
        out = np.zeros(n)
        if self.aligned:
            phi = np.zeros((len(self._G), n))
            if q.size:
                phi[self._axis, self.fb.particle] = self._sign * q
            for a, Ga in enumerate(self._G):
                F = kT * Ga(T)  # pass 1: k(T_i) <grad T>_i
                F[rows[a]] = phi[a, rows[a]]  # the normal flux is prescribed
                out += Ga(F)  # pass 2: divergence
            return out
        F = np.concatenate([kT * Ga(T) for Ga in self._G])
        F = self.P @ F + (self.B @ q if q.size else 0.0)
        for a, Ga in enumerate(self._G):
            out += Ga(F[a * n:(a + 1) * n])
        return out


@register_solver
class FOSSPH(SplitSolver):
    """FO-SSPH, Jiang et al. 2011: the split with the corrected, symmetrised gradient.

    The two-pass operator ``sum_b G_b G_b`` is not symmetric, and on irregular 2D/3D particles it
    has eigenvalues with positive real part (max Re/rho +0.06 at gamma 0.5 on 13 x 13, +0.008 at
    0.25 on 31 x 31; on a periodic set with no boundary as well), so long runs there grow without
    bound; regular particles and 1D irregular sets are stable. With ``stabilisation="none"`` (the
    paper's scheme, the default) such sets are refused unless ``allow_unstable``.
    ``stabilisation="consistent"`` replaces the two passes by the one-pass consistent Laplacian of
    Fatehi & Manzari (2011), the family Korzilius et al. (2017) survey
    (:func:`~.operators.consistent_laplacian`), with the gradient of the second-order SSPH fit in its
    correction term (:func:`~.operators.ssph_operators`, basis ``"difference"``): stable on the same
    sets (tests/test_particles_stability.py), order 2 on regular and irregular particles (measured
    2.0-2.1 in 1D and 2D at jitter 0.25 and 0.5). FO-SSPH's own first-order gradient in that term
    leaves an O(gamma^2) truncation error that does not converge (measured order 0.0 in 1D at jitter
    0.5, 0.8 in 2D at 0.25), so it is not offered.
    """

    name = "fo-ssph"
    description = "first-order symmetric SPH (Jiang et al. 2011): corrected, symmetrised gradient, two passes"
    parameters: ClassVar[dict[str, Any]] = {**COMMON_PARAMETERS, "gradient": "kgc", "stabilisation": "none"}
    choices: ClassVar[dict[str, tuple[Any, ...]]] = {**COMMON_CHOICES, "gradient": ("kgc", "ssph"),
                                                     "stabilisation": STABILISATIONS}

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if self.params["stabilisation"] == "consistent":  # a Laplacian form, not a split
            ok, why = ParticleSolver.supports(self, problem)
            if ok and problem.regions:
                return False, ("stabilisation='consistent' is a Laplacian form, k Lap T + grad k . grad T, "
                               "which needs a smooth k; regions make k jump")
            if ok and not isinstance(problem.domain, Box) and problem.flux_sides:
                return False, ("stabilisation='consistent' imposes flux conditions on a box's sides only; "
                               f"{', '.join(problem.flux_sides)} carry flux conditions")
            return ok, why
        if irregular_multid(self.params, problem) and not self.params["allow_unstable"]:
            return False, f"{TWO_PASS_UNSTABLE}; use stabilisation='consistent' (allow_unstable=true runs it anyway)"
        return super().supports(problem)

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        """Second order on regular sets, first on irregular ones; first order too with flux
        conditions on a curved or slanted boundary, where the boundary particles' neighbourhoods are
        irregular and their first-order gradient is differentiated once more (measured 0.8 - 1.0 on
        the manufactured disk with Neumann, convection and radiation; 1.8 - 2.0 with Dirichlet).
        ``stabilisation="consistent"``: 2 on any set (exact for quadratics)."""
        if self.given(params)["stabilisation"] == "consistent":
            return 2.0
        order = super().expected_order(problem, params)
        if order is not None and not isinstance(problem.domain, Box) and problem.flux_sides:
            return min(order, 1.0)
        return order

    def gradient(self) -> list[sparse.csr_matrix]:
        G, fallbacks = ops.corrected_gradient(self.pairs, self.kernel, self.ps.volume, self.params["gradient"])
        self.counters["gradient_fallbacks"] = fallbacks
        return G

    # -- stabilisation="consistent": a Laplacian form, with the methods of LaplacianFormSolver -------
    def form(self) -> ops.LaplacianForm:
        second = ops.ssph_operators(self.pairs, self.kernel, self.ps.volume, self.neumann_rows, "difference")
        return ops.consistent_laplacian(self.pairs, self.kernel, self.ps.volume, second.grad, self.neumann_rows,
                                        second.grad_g)

    def normal_form(self) -> bnd.NormalForm:
        return LaplacianFormSolver.normal_form(self)  # type: ignore[arg-type]

    def _plain_form(self) -> ops.LaplacianForm:
        return LaplacianFormSolver._plain_form(self)  # type: ignore[arg-type]

    def _method(self) -> type[ParticleSolver]:
        return SplitSolver if self.params["stabilisation"] == "none" else LaplacianFormSolver

    def release_unit_operator(self) -> bool:
        # (the consistent Laplacian's unit operator is its form's own matrix, which conduction() uses)
        return self._method() is SplitSolver and super().release_unit_operator()

    def discretise(self) -> None:
        self._method().discretise(self)  # type: ignore[arg-type]

    def operator(self, k: float | FloatArray) -> sparse.csr_matrix:
        return self._method().operator(self, k)  # type: ignore[arg-type]

    def flux_matrix(self, k: float | FloatArray) -> sparse.csr_matrix:
        return self._method().flux_matrix(self, k)  # type: ignore[arg-type]

    def conduction(self, T: FloatArray, q: FloatArray) -> FloatArray:
        return self._method().conduction(self, T, q)  # type: ignore[arg-type]


@register_solver
class SPH(SplitSolver):
    """Conventional SPH (spec 3.1 primary): the same split with the uncorrected gradient."""

    name = "sph"
    description = "conventional SPH: the FO-SSPH split with the uncorrected kernel gradient"

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if irregular_multid(self.params, problem) and not self.params["allow_unstable"]:
            return False, f"{TWO_PASS_UNSTABLE}; use sph-brookshaw (allow_unstable=true runs it anyway)"
        return super().supports(problem)

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        return None  # the uncorrected gradient is inconsistent at the boundary

    def gradient(self) -> list[sparse.csr_matrix]:
        return ops.sph_gradient(self.pairs, self.kernel, self.ps.volume)


class LaplacianFormSolver(ParticleSolver):
    """``rho c dT/dt = k Lap T + grad k . grad T`` (``k'(T) |grad T|^2`` for k(T)) with a
    :class:`~.boundary.NormalForm`. A subclass gives :meth:`form` (a box's
    :class:`~.operators.LaplacianForm` on ``self.neumann_rows``) and, to take flux conditions
    along any normal, :meth:`normal_form` with ``any_normal = True``."""

    any_normal: ClassVar[bool] = False

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if problem.regions:
            return False, (f"{self.name}: regions make k jump, and the Laplacian form k Lap T + grad k . grad T needs a "
                           "smooth k (measured: msph on two regions, k 1 | 4, grows to 3e16 at N = 21); use a split "
                           "method or sph-brookshaw")
        return super().supports(problem)

    def form(self) -> ops.LaplacianForm:
        raise NotImplementedError

    def normal_form(self) -> bnd.NormalForm:
        """The form with the constraints of ``self.fb``; by default :meth:`form` where every
        normal is a box's axis."""
        if not self.fb.axis_aligned:
            raise ParameterError(f"{self.name}: flux conditions along normals other than +-e_a are not implemented")
        return bnd.from_axis_form(self.form(), self.fb, plain=self._plain_form if self.k_of_x else None)

    def _plain_form(self) -> ops.LaplacianForm:
        """:meth:`form` without flux constraints (for the gradient of a conductivity)."""
        rows = self.neumann_rows
        self.neumann_rows = [np.zeros(self.ps.n, dtype=bool) for _ in rows]
        try:
            return self.form()
        finally:
            self.neumann_rows = rows

    def discretise(self) -> None:
        F = self.normal_form()
        self.F = F
        self.counters["operator_fallbacks"] = F.fallbacks
        self.L_unit = F.lap
        self.E = self.fb.scatter()
        # the products of conduction(), which a nonlinear run calls at every step
        self._lap, self._E = Product(F.lap), Product(self.E)
        self._grad = [Product(Gb) for Gb in F.grad]
        self._plain_grad = [Product(Gb) for Gb in F.plain_grad] if self.k_of_x else []

    def operator(self, k: float | FloatArray) -> sparse.csr_matrix:
        F = self.F
        if np.isscalar(k):
            return _rows(F.lap, float(k))  # type: ignore[arg-type]
        k = np.asarray(k)
        A = _rows(F.lap, k)
        for b, Gb in enumerate(F.grad):
            A = A + _rows(Gb, F.plain_grad[b] @ k)  # grad k . grad T
        return sparse.csr_matrix(A)

    def flux_matrix(self, k: float | FloatArray) -> sparse.csr_matrix:
        F, p = self.F, self.fb.particle
        w = F.lap_g.copy()  # k lap_g g = lap_g q
        C = self.E @ sparse.diags(w)
        if not np.isscalar(k):
            k = np.asarray(k)
            for b in range(len(F.grad)):
                C = C + self.E @ sparse.diags((F.plain_grad[b] @ k)[p] * F.grad_g[b] / k[p])
        return sparse.csr_matrix(C)

    def conduction(self, T: FloatArray, q: FloatArray) -> FloatArray:
        F, E = self.F, self._E
        kT = self._k_T(T)
        g = q / kT[self.fb.particle] if q.size else np.zeros(0)
        lap = self._lap(T) + (E(F.lap_g * g) if g.size else 0.0)
        grads = [Gb(T) + (E(F.grad_g[b] * g) if g.size else 0.0) for b, Gb in enumerate(self._grad)]
        if self.k_of_x:  # grad k(x, T) by the plain gradient of its values
            return kT * lap + sum(Pb(kT) * grads[b] for b, Pb in enumerate(self._plain_grad))
        return kT * lap + self._dk_T(T) * sum(gb**2 for gb in grads)


@register_solver
class CSPM(LaplacianFormSolver):
    """CSPM (Chen, Beraun & Carney 1999), spec 3.2."""

    name = "cspm"
    description = "corrective smoothed particle method (Chen et al. 1999), diagonal second derivatives"
    any_normal = True

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if irregular_multid(self.params, problem) and not self.params["allow_unstable"]:
            return False, ("its Laplacian, the off-diagonal moments dropped, has eigenvalues with positive real part on "
                           "irregular 2D/3D particles (max Re/rho +0.04 in 2D, +0.44 in 3D at gamma 0.5, "
                           "tests/test_particles_stability.py); use msph or so-ssph (allow_unstable=true runs it anyway)")
        return super().supports(problem)

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        if problem.dim > 1:
            return None  # dropping the off-diagonal moments is not consistent in multi-D
        return super().expected_order(problem, params)

    def form(self) -> ops.LaplacianForm:
        return ops.cspm_operators(self.pairs, self.kernel, self.ps.volume, self.neumann_rows)

    def normal_form(self) -> bnd.NormalForm:
        if self.fb.axis_aligned:
            return super().normal_form()
        return bnd.cspm_form(self.pairs, self.kernel, self.ps.volume, self.fb)


@register_solver
class MSPH(LaplacianFormSolver):
    """MSPH (Zhang & Batra 2004), spec 3.3: full second-order Taylor system per particle."""

    name = "msph"
    description = "modified SPH (Zhang & Batra 2004): second-order Taylor system, exact for quadratics"
    self_pairs = True
    any_normal = True

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        """Second order on any set: the Taylor system is exact for quadratics wherever its moment matrix
        is invertible, boundary rows included (measured on the manufactured disk, jitter 0.25, median of
        3 seeds: 2.45 Dirichlet, 2.04 Neumann; Poisson-disc 1.65 / 1.98, gmsh nodes 2.22 / 1.96)."""
        return 2.0

    def form(self) -> ops.LaplacianForm:
        return ops.msph_operators(self.pairs, self.kernel, self.ps.volume, self.neumann_rows)

    def normal_form(self) -> bnd.NormalForm:
        if self.fb.axis_aligned:
            return super().normal_form()
        return bnd.msph_form(self.pairs, self.kernel, self.ps.volume, self.fb)


@register_solver
class SPHBrookshaw(ParticleSolver):
    """SPH with the Brookshaw / Cleary-Monaghan Laplacian (spec 3.1 optional)."""

    name = "sph-brookshaw"
    description = "SPH with the Brookshaw / Cleary-Monaghan Laplacian, harmonic-mean conductivity"
    parameters: ClassVar[dict[str, Any]] = {**COMMON_PARAMETERS, "eta": 0.1}

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        return None  # a kernel sum at fixed h/dx: its discrete second moment is not exactly 1

    def discretise(self) -> None:
        pairs: Pairs = self.pairs
        self.omega = omega = ops.brookshaw_weights(pairs, self.kernel, self.ps.volume, self.params["eta"])
        self.L_unit = pairs.matrix(2.0 * omega, diagonal=-pairs.row_sum(2.0 * omega))
        self.C = self.fb.scatter() @ sparse.diags(bnd.brookshaw_flux(pairs, omega, self.fb))

    def _weights(self, k: FloatArray) -> FloatArray:
        """The pair weights :math:`\\frac{4k_ik_j}{k_i+k_j}\\omega_{ij}` (harmonic mean)."""
        ki, kj = k[self.pairs.i], k[self.pairs.j]
        return (4.0 * ki * kj / (ki + kj)) * self.omega

    def operator(self, k: float | FloatArray) -> sparse.csr_matrix:
        if np.isscalar(k):
            return _rows(self.L_unit, float(k))  # type: ignore[arg-type]
        w = self._weights(np.asarray(k))
        return self.pairs.matrix(w, diagonal=-self.pairs.row_sum(w))

    def flux_matrix(self, k: float | FloatArray) -> sparse.csr_matrix:
        return sparse.csr_matrix(self.C)

    def conduction(self, T: FloatArray, q: FloatArray) -> FloatArray:
        pairs = self.pairs
        flux = self._weights(self._k_T(T)) * (T[pairs.j] - T[pairs.i])
        out = np.bincount(pairs.i, weights=flux, minlength=self.ps.n)
        return out + (self.C @ q if q.size else 0.0)
