"""Time integrators shared by all particle solvers.

A solver hands over a :class:`SemiDiscrete` system on its free unknowns ``u`` (the
particles that are not Dirichlet):

.. math::  \\dot u = f(t, u),\\qquad\\text{for linear problems}\\quad f(t, u) = L u + c(t),

with ``L`` a sparse matrix and ``c`` an affine part (Dirichlet values, Neumann fluxes,
sources), constant or a function of ``t``. :func:`integrate` marches to the output times
exactly (the last step before an output time is shortened when ``dt`` does not divide
the interval) with one of

* ``euler``: explicit Euler (the paper's). For a linear system, ``backend="numba"`` (the
  default when numba is importable) runs the steps between two output times in one call
  of a compiled kernel, one pass over the operator per step, parallel over rows
  (:mod:`.kernels_numba`; with a time-dependent affine part one call per step with
  ``c(t)``); ``backend="scipy"`` makes a step one fused sparse mat-vec
  ``u <- (I + dt L) u + dt c`` into a preallocated buffer (scipy's compiled ``dia_matvec``
  or ``csr_matvec`` kernel, no temporaries; see :class:`FusedStep`).
* ``rk4``: the classical fourth-order Runge-Kutta method.
* ``theta``: the theta method (``theta = 1`` backward Euler, ``1/2`` Crank-Nicolson),
  linear only, ``I - theta dt L`` factorised once by sparse LU per step size.
* ``exponential``: ``scipy.sparse.linalg.expm_multiply`` on the system augmented by the
  affine part, exact in time for a linear system with constant ``c``; with a time-dependent
  ``c``, steps of ``dt`` with ``c`` at the step midpoint (second order).

Explicit methods check ``dt`` against the stability limit from an estimate of the
dominant eigenvalue of ``L`` (ARPACK, falling back to a Gershgorin bound); with ``dt``
unset they take ``safety`` times that limit.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import _sparsetools
from scipy.sparse import linalg as spla

from comparison.solver import ParameterError

from ..schedule import intervals

FloatArray = npt.NDArray[np.float64]

INTEGRATORS: tuple[str, ...] = ("euler", "rk4", "theta", "exponential")
EXPLICIT: tuple[str, ...] = ("euler", "rk4")
BACKENDS: tuple[str, ...] = ("numba", "scipy")


def numba_available() -> bool:
    """Whether numba can be imported (without importing it)."""
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):
        return False


#: ``"numba"`` when numba is importable, else ``"scipy"``
DEFAULT_BACKEND: str = "numba" if numba_available() else "scipy"


def check_backend(backend: str | None) -> str:
    """``backend`` resolved (None: :data:`DEFAULT_BACKEND`), or a ParameterError naming it."""
    backend = DEFAULT_BACKEND if backend is None else backend
    if backend not in BACKENDS:
        raise ParameterError(f"backend={backend!r} is not one of {', '.join(map(repr, BACKENDS))}")
    if backend == "numba" and not numba_available():
        raise ParameterError("backend='numba' needs the Python module 'numba'; use backend='scipy'")
    return backend


@dataclass(eq=False)
class SemiDiscrete:
    """``du/dt = f(t, u)`` on the free unknowns.

    Attributes
    ----------
    n
        Number of unknowns.
    rhs
        ``f(t, u)``.
    L
        The sparse operator of a linear system (``f = L u + c(t)``), else None.
    affine
        ``c``: a constant vector, or a function ``c(t)``; used with ``L``.
    affine_constant
        True when ``c`` does not depend on ``t``.
    stability_operator
        A sparse matrix whose spectrum bounds the linearised system's (``L`` itself for a
        linear system; the frozen-coefficient operator at the largest conductivity for a
        nonlinear one).
    """

    n: int
    rhs: Callable[[float, FloatArray], FloatArray]
    L: sparse.csr_matrix | None = None
    affine: FloatArray | Callable[[float], FloatArray] | None = None
    affine_constant: bool = True
    stability_operator: sparse.spmatrix | None = None
    #: the compiled explicit-Euler operator (:func:`compiled_euler`), built on first use
    compiled: Any = None

    @property
    def is_linear(self) -> bool:
        return self.L is not None

    def c(self, t: float) -> FloatArray:
        """The affine part at ``t``."""
        if self.affine is None:
            return np.zeros(self.n)
        return np.asarray(self.affine(t) if callable(self.affine) else self.affine, dtype=float)


@dataclass
class StepReport:
    """What the integrator did (goes into the Solution counters)."""

    steps: int = 0
    dt: float | None = None
    dt_stable: float | None = None
    eigenvalue: complex | None = None
    counters: dict[str, Any] = field(default_factory=dict)


# -- stability -------------------------------------------------------------------------------
def dominant_eigenvalue(A: sparse.spmatrix, max_arpack: int = 400_000, margin: float = 0.01) -> tuple[complex, str]:
    """The eigenvalue of largest modulus of ``A`` and how it was found.

    ARPACK (``eigs``, tolerance 1e-8, 40 Lanczos/Arnoldi vectors) for up to ``max_arpack``
    unknowns, scaled up by ``margin`` (a Ritz value underestimates the modulus when the
    top eigenvalues cluster, as they do for diffusion operators); beyond
    that, or if ARPACK fails, the Gershgorin bound :math:`\\max_i \\sum_j |A_{ij}|` taken as
    a negative real eigenvalue (an upper bound of the modulus, so a safe step).
    """
    A = sparse.csr_matrix(A)
    n = A.shape[0]
    if n == 0:
        return 0.0, "empty"
    if n <= 64:
        ev = np.linalg.eigvals(A.toarray())
        return complex(ev[np.argmax(np.abs(ev))]), "dense"
    if n <= max_arpack:
        try:
            v0 = np.ones(n) + 0.01 * np.cos(np.arange(n))
            lam = spla.eigs(A, k=1, which="LM", tol=1e-8, ncv=min(n - 1, 40), maxiter=max(1000, 10 * n), v0=v0,
                            return_eigenvectors=False)
            # Ritz values lie inside the spectrum: inflate by a margin for clustered top eigenvalues
            return complex(lam[0]) * (1.0 + margin), "arpack"
        except (spla.ArpackNoConvergence, spla.ArpackError, ValueError):
            pass
    bound = float(np.max(np.asarray(abs(A).sum(axis=1)).ravel()))
    return complex(-bound, 0.0), "gershgorin"


def _amplification(method: str, z: complex) -> float:
    if method == "euler":
        return abs(1.0 + z)
    return abs(1.0 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def stable_step(method: str, lam: complex) -> float:
    """Largest ``dt`` with ``|R(dt lam)| <= 1`` for the explicit ``method`` (inf if ``lam = 0``).

    Explicit Euler: :math:`\\Delta t \\le -2\\,\\mathrm{Re}\\lambda/|\\lambda|^2`; RK4: bisection on
    its stability polynomial along the ray through ``lam``.
    """
    if lam == 0:
        return math.inf
    if lam.real >= 0:
        return 0.0
    if method == "euler":
        return -2.0 * lam.real / abs(lam) ** 2
    lo, hi = 0.0, 3.0 / abs(lam)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if _amplification(method, mid * lam) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo


# -- stepping -----------------------------------------------------------------------------
def _march(step: Callable[[float, FloatArray, float], FloatArray], u: FloatArray, times: FloatArray,
           dt: float, values: FloatArray) -> tuple[FloatArray, int]:
    """``u <- step(t, u, h)`` through the output ``times`` by :func:`~methods.schedule.intervals`
    (steps of ``dt``, the last one landing on each output time), the state at each output time
    into ``values``; returns the final state and the number of steps."""
    steps = 0
    for k, (t, full, last) in enumerate(intervals(times, dt)):
        for s in range(full):
            u = step(t + s * dt, u, dt)
        u = step(t + full * dt, u, last)
        steps += full + 1
        values[k] = u
    return u, steps




class FusedStep:
    """``out <- A u + b`` with ``A = I + dt L``, into a preallocated buffer.

    ``A`` is stored as DIA (diagonals) when that stores at most ``dia_fill`` times its
    non-zeros (a particle lattice in its natural order: a regular set has a few dozen
    diagonals), otherwise as CSR with sorted indices; the kernels are scipy's compiled
    ``dia_matvec`` / ``csr_matvec``, which accumulate into ``out`` without temporaries.

    A large DIA operator (more than ``cache_bytes`` of diagonals) is applied in row blocks
    of ``block`` rows, one call per block and cluster of neighbouring diagonals, so that the
    block of ``out`` and the window of ``u`` stay in cache while the diagonals stream
    through once: the step then moves close to the minimum number of bytes.
    """

    def __init__(self, L: sparse.spmatrix, dt: float, dia_fill: float = 1.5, block: int = 8192,
                 cache_bytes: int = 8 << 20) -> None:
        A = sparse.csr_matrix(sparse.identity(L.shape[0], format="csr") + dt * sparse.csr_matrix(L))
        A.sum_duplicates()
        A.sort_indices()
        self.n = n = A.shape[0]
        self.nnz = A.nnz
        offsets = np.unique(A.indices.astype(np.int64) - np.repeat(np.arange(n), np.diff(A.indptr)))
        self.format = "dia" if offsets.size * n <= dia_fill * max(A.nnz, 1) else "csr"
        self.calls: list[tuple] = []
        if self.format == "dia":
            with warnings.catch_warnings():  # scipy warns above 100 diagonals; the fill test decides
                warnings.simplefilter("ignore", sparse.SparseEfficiencyWarning)
                D = A.todia()
            offs = np.asarray(D.offsets, dtype=np.int64)
            order = np.argsort(offs)
            offs, data = offs[order], np.ascontiguousarray(D.data[order])
            if data.nbytes <= cache_bytes:
                self.calls.append((slice(0, n), slice(0, n), n, n, offs.astype(np.int32), data))
            else:
                self.format = "dia-blocked"
                # clusters of diagonals: split where consecutive offsets are far apart
                cuts = np.flatnonzero(np.diff(offs) > 64) + 1
                groups = np.split(np.arange(offs.size), cuts)
                for r0 in range(0, n, block):
                    r1 = min(n, r0 + block)
                    for g in groups:
                        lo, hi = int(offs[g[0]]), int(offs[g[-1]])
                        c0, c1 = max(0, r0 + lo), min(n, r1 + hi)
                        if c1 <= c0:
                            continue
                        local = (offs[g] + r0 - c0).astype(np.int32)
                        self.calls.append((slice(r0, r1), slice(c0, c1), r1 - r0, c1 - c0, local,
                                           np.ascontiguousarray(data[g, c0:c1])))
        else:
            self.A = A

    @property
    def bytes_moved(self) -> int:
        """Bytes one step reads and writes at least once (matrix, ``u``, ``b``, ``out``)."""
        vectors = 4 * 8 * self.n
        if self.format.startswith("dia"):
            return int(sum(c[5].nbytes + c[4].nbytes for c in self.calls) + vectors)
        A = self.A
        return int(A.data.nbytes + A.indices.nbytes + A.indptr.nbytes + vectors)

    def __call__(self, u: FloatArray, b: FloatArray, out: FloatArray) -> FloatArray:
        np.copyto(out, b)
        if self.format == "csr":
            A = self.A
            _sparsetools.csr_matvec(self.n, self.n, A.indptr, A.indices, A.data, u, out)
            return out
        matvec = _sparsetools.dia_matvec
        for rows, cols, n_row, n_col, offsets, data in self.calls:
            matvec(n_row, n_col, offsets.size, n_col, offsets, data, u[cols], out[rows])
        return out


def compiled_euler(system: SemiDiscrete) -> Any:
    """The :class:`~.kernels_numba.CompiledEuler` of a linear ``system``'s ``L``, built once and
    kept on the system (numba is imported here, not before). Call its ``warm()`` inside a
    solver's ``with self.jit():`` so that compiling (or loading the cached machine code)
    counts as JIT time."""
    if system.L is None:
        raise ValueError("compiled_euler needs a linear system (L is None)")
    if system.compiled is None:
        from .kernels_numba import CompiledEuler

        system.compiled = CompiledEuler(system.L)
    return system.compiled


def integrate(
    system: SemiDiscrete,
    u0: FloatArray,
    times: FloatArray,
    method: str = "euler",
    dt: float | None = None,
    theta: float = 1.0,
    allow_unstable: bool = False,
    safety: float = 0.8,
    on_output: Callable[[int, float, FloatArray], None] | None = None,
    backend: str | None = None,
) -> tuple[FloatArray, StepReport]:
    """March ``system`` from ``u0`` at ``t = 0`` to every time in ``times``.

    Returns
    -------
    (values, report)
        ``values[k]`` is ``u`` at ``times[k]`` (shape ``(len(times), n)``).

    Raises
    ------
    ParameterError
        For an unknown method or backend, a non-positive ``dt``, a ``dt`` above the explicit
        stability limit (unless ``allow_unstable``), or an implicit method on a
        nonlinear system.
    """
    if method not in INTEGRATORS:
        raise ParameterError(f"time_integrator={method!r} is not one of {', '.join(map(repr, INTEGRATORS))}")
    if dt is not None and not dt > 0:
        raise ParameterError(f"dt={dt!r} must be positive")
    backend = check_backend(backend)
    if method in ("theta", "exponential") and not system.is_linear:
        raise ParameterError(f"time_integrator={method!r} needs a linear problem (constant k); use 'euler' or 'rk4'")
    if method == "theta" and not 0.0 <= theta <= 1.0:
        raise ParameterError(f"theta={theta!r} must be in [0, 1]")
    times = np.asarray(times, dtype=float)
    report = StepReport()
    u = np.array(u0, dtype=float)
    values = np.empty((times.size, u.size))
    if system.n == 0:
        return values, report

    if method in EXPLICIT:
        op = system.stability_operator if system.stability_operator is not None else system.L
        lam, how = dominant_eigenvalue(op) if op is not None else (0j, "none")
        limit = stable_step(method, lam)
        report.eigenvalue, report.dt_stable = lam, limit
        report.counters["eigenvalue_estimate"] = how
        if dt is None:
            if not math.isfinite(limit) or limit <= 0:
                raise ParameterError(f"{method}: no stable explicit step (dominant eigenvalue {lam:.4g}); set dt")
            dt = safety * limit
        elif dt > limit * (1 + 1e-6) and not allow_unstable:
            raise ParameterError(
                f"dt={dt:g} exceeds the {method} stability limit {limit:.4g} (dominant eigenvalue "
                f"{lam.real:.4g}{lam.imag:+.4g}i); lower dt, leave it unset, or set allow_unstable=true"
            )
    elif dt is None:
        spans = np.diff(np.concatenate([[0.0], times]))
        dt = float(spans.max()) if method == "exponential" else float(spans.min()) / 20.0
    report.dt = dt
    steps = 0

    if method == "euler":
        if system.is_linear and backend == "numba":
            stepper = compiled_euler(system).stepper(u)
            report.counters["backend"] = "numba-" + system.compiled.format
            c = system.c(0.0) if system.affine_constant else None
            for k, (t, full, last) in enumerate(intervals(times, dt)):
                if last == dt:  # (within schedule.SNAP of dt: taken as dt)
                    full, last = full + 1, 0.0
                if c is not None:  # all full steps of the interval in one call
                    stepper.advance(c, dt, full)
                else:
                    for s in range(full):
                        stepper.advance(system.c(t + s * dt), dt, 1)
                if last > 0.0:
                    stepper.advance(c if c is not None else system.c(t + full * dt), last, 1)
                steps += full + (last > 0.0)
                values[k] = stepper.value()
        elif system.is_linear and system.affine_constant:
            L, c = system.L, system.c(0.0)
            fused = FusedStep(L, dt)
            report.counters["backend"] = "scipy-" + fused.format
            b = dt * c
            buf = np.empty_like(u)
            for k, (_, full, last) in enumerate(intervals(times, dt)):
                for _ in range(full + (last == dt)):  # a last step of dt is a fused one too
                    fused(u, b, buf)
                    u, buf = buf, u
                if last != dt:
                    u = u + last * (L @ u + c)
                steps += full + 1
                values[k] = u
        else:
            f = system.rhs
            u, steps = _march(lambda t, u, h: u + h * f(t, u), u, times, dt, values)
    elif method == "rk4":
        f = system.rhs

        def rk4(t: float, u: FloatArray, h: float) -> FloatArray:
            k1 = f(t, u)
            k2 = f(t + h / 2, u + h / 2 * k1)
            k3 = f(t + h / 2, u + h / 2 * k2)
            k4 = f(t + h, u + h * k3)
            return u + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        u, steps = _march(rk4, u, times, dt, values)
    elif method == "theta":
        L = sparse.csc_matrix(system.L)
        eye = sparse.identity(system.n, format="csc")
        lus: dict[float, Any] = {}

        def step(t: float, u: FloatArray, h: float) -> FloatArray:
            key = round(h / dt, 9)
            if key not in lus:
                lus[key] = spla.splu(sparse.csc_matrix(eye - theta * h * L))
            rhs = u + h * (1 - theta) * (L @ u) + h * ((1 - theta) * system.c(t) + theta * system.c(t + h))
            return lus[key].solve(rhs)

        u, steps = _march(step, u, times, dt, values)
        report.counters["lu_factorisations"] = len(lus)
    else:  # exponential
        L = sparse.csr_matrix(system.L)
        n = system.n

        def expstep(t: float, u: FloatArray, h: float) -> FloatArray:
            c = system.c(t + h / 2)
            aug = sparse.bmat([[L, sparse.csr_matrix(c[:, None])], [None, sparse.csr_matrix((1, 1))]], format="csr")
            y = spla.expm_multiply(h * aug, np.concatenate([u, [1.0]]))
            return y[:n]

        if system.affine_constant:  # exact in time: one step per output interval
            starts = np.concatenate([[0.0], times[:-1]])
            for k, (t, T) in enumerate(zip(starts, times)):
                u = values[k] = expstep(t, u, T - t)
            steps = len(times)
        else:
            u, steps = _march(expstep, u, times, dt, values)
    report.steps = steps
    return values, report
