"""Time integrators shared by all particle solvers, in the shape of SciPy's ``integrate._ivp``.

A solver hands over a :class:`SemiDiscrete` system on its free unknowns ``u`` (the
particles that are not Dirichlet):

.. math::  \\dot u = f(t, u),\\qquad\\text{for linear problems}\\quad f(t, u) = L u + c(t),

with ``L`` a sparse matrix and ``c`` an affine part (Dirichlet values, Neumann fluxes,
sources), constant or a function of ``t``. Each method is one small :class:`Stepper`
class whose ``step(t, u, h)`` returns ``u`` at ``t + h``, with counters of fixed names
(``steps``, ``factorizations``, as :data:`comparison.records.COUNTERS`):

* :class:`ExplicitEuler` (``"euler"``, the paper's), with two back ends for a linear system:
  :class:`NumbaEuler` (``backend="numba"``, the default when numba is importable), whose
  :meth:`~NumbaEuler.advance` runs all the steps between two output times in one call of
  the compiled kernel of :mod:`.kernels_numba` (one call per step when ``c`` depends on
  ``t``), and :class:`FusedEuler` (``backend="scipy"``, constant ``c`` or ``affine_at``), a
  step being one fused sparse mat-vec ``u <- (I + dt L) u + dt c``
  (:class:`~.kernels_scipy.FusedStep`). A time-dependent ``c`` given at many times at once
  (``SemiDiscrete.affine_at``) is evaluated once per output interval for all its steps
  (:func:`affine_rows`), so that no step evaluates boundary data or sources in Python.
* :class:`RK4`: the classical fourth-order Runge-Kutta method, as its Butcher tableau
  (:class:`RungeKutta`).
* :class:`Theta`: the theta method (``theta = 1`` backward Euler, ``1/2`` Crank-Nicolson),
  linear only, ``I - theta h L`` factorised once by sparse LU per step size.
* :class:`Exponential`: ``scipy.sparse.linalg.expm_multiply`` on the system augmented by the
  affine part, exact in time for a linear system with constant ``c`` (one step per output
  interval); with a time-dependent ``c``, steps of ``dt`` with ``c`` at the step midpoint
  (second order).

:func:`integrate` checks the arguments and marches to the output times exactly: steps of
``dt``, the last one before an output time shortened when ``dt`` does not divide the
interval (:func:`~methods.schedule.intervals`). Explicit methods check ``dt`` against the
stability limit from a bound of the dominant eigenvalue of ``L`` (a few Lanczos steps,
:func:`dominant_eigenvalue`, found once per system by :func:`stability_estimate` and timed
as ``stability_s``); with ``dt`` unset they take ``safety`` times that limit.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
import scipy.linalg
from scipy import sparse
from scipy.sparse import linalg as spla

from comparison.solver import ParameterError

from ..linalg import factorize
from ..schedule import intervals
from .kernels_scipy import FusedStep

FloatArray = npt.NDArray[np.float64]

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
    affine_at
        ``c`` at several times at once: ``affine_at(ts)`` has shape ``(len(ts), n)``, row ``k``
        equal to ``c(ts[k])``, or None. With it the explicit Euler steppers evaluate ``c`` once
        per output interval for all the steps' start times (in chunks of at most
        :data:`AFFINE_CHUNK_BYTES`) instead of once per step.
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
    affine_at: Callable[[FloatArray], FloatArray] | None = None
    #: the compiled explicit-Euler operator (:func:`compiled_euler`), built on first use
    compiled: Any = None
    #: the dominant eigenvalue of the stability operator (:func:`stability_estimate`), found on first use
    stability: StabilityEstimate | None = None

    @property
    def is_linear(self) -> bool:
        return self.L is not None

    def c(self, t: float) -> FloatArray:
        """The affine part at ``t``."""
        if self.affine is None:
            return np.zeros(self.n)
        return np.asarray(self.affine(t) if callable(self.affine) else self.affine, dtype=float)


#: the most bytes of affine rows (``c`` at the steps' times) evaluated at once: cache-sized, so that
#: the steps read the rows from cache (81 x 81 plate, 10^4 steps: time-dependent over constant 1.35
#: with 1 MiB, 1.72 with 32 MiB)
AFFINE_CHUNK_BYTES: int = 2 * 2**20


def affine_rows(system: SemiDiscrete, t0: float, h: float, count: int) -> Iterator[tuple[int, FloatArray]]:
    """``c`` at the step times ``t0 + s h``, ``s = 0 .. count - 1``, by ``system.affine_at`` in
    chunks of at most :data:`AFFINE_CHUNK_BYTES`: pairs ``(s0, C)`` with ``C[j] = c(t0 + (s0 + j) h)``
    (the times are formed as the per-step path forms them, so the rows are the same numbers)."""
    if system.affine_at is None:
        raise ValueError("affine_rows needs a system with affine_at")
    per = max(1, AFFINE_CHUNK_BYTES // (8 * max(system.n, 1)))
    for s0 in range(0, count, per):
        m = min(per, count - s0)
        ts = t0 + np.arange(s0, s0 + m) * h
        C = np.ascontiguousarray(system.affine_at(ts), dtype=np.float64)
        if C.shape != (m, system.n):
            raise ValueError(f"affine_at returned shape {C.shape}, expected (len(ts), n) = ({m}, {system.n})")
        yield s0, C


@dataclass
class StepReport:
    """What the integrator did (goes into the Solution counters)."""

    steps: int = 0
    dt: float | None = None
    dt_stable: float | None = None
    eigenvalue: complex | None = None
    counters: dict[str, Any] = field(default_factory=dict)


# -- the steppers -------------------------------------------------------------------------
class Stepper(ABC):
    """One time integration method on a :class:`SemiDiscrete` system, as SciPy's ``OdeSolver``:
    ``step(t, u, h)`` is ``u`` at ``t + h`` (a new array; ``u`` is left as it is), and
    :attr:`steps` counts the steps taken.

    Class attributes
    ----------------
    explicit
        Whether the method is explicit (``dt`` is then checked against :meth:`stability_function`).
    linear_only
        Whether the method needs a linear system (``L`` set).
    """

    explicit: ClassVar[bool] = False
    linear_only: ClassVar[bool] = False

    def __init__(self, system: SemiDiscrete, dt: float) -> None:
        self.system, self.dt = system, dt
        self.steps = 0

    @abstractmethod
    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        """``u`` at ``t + h`` from ``u`` at ``t``."""

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        """``u`` at ``t1`` from ``u`` at ``t0``: steps of ``h``, the last one landing on ``t1``."""
        ((_, full, last),) = intervals((t1,), h, t0)
        for s in range(full):
            u = self.step(t0 + s * h, u, h)
        return self.step(t0 + full * h, u, last)

    @property
    def counters(self) -> dict[str, Any]:
        """What the method counts or chose beyond :attr:`steps`, for the Solution counters."""
        return {}

    @staticmethod
    def stability_function(z: complex) -> complex:
        """``R(z)``, with ``u_{n+1} = R(h lambda) u_n`` on ``du/dt = lambda u`` (explicit methods)."""
        raise NotImplementedError


class ExplicitEuler(Stepper):
    """Explicit Euler, :math:`u_{n+1} = u_n + h\\,f(t_n, u_n)`, on any system's right-hand side."""

    explicit = True

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        self.steps += 1
        return u + h * self.system.rhs(t, u)

    @staticmethod
    def stability_function(z: complex) -> complex:
        return 1.0 + z


class FusedEuler(ExplicitEuler):
    """Explicit Euler on ``du/dt = L u + c`` with ``c`` constant or given at many times at once
    (``affine_at``): a step of ``dt`` is the fused mat-vec ``u <- (I + dt L) u + dt c`` of
    :class:`~.kernels_scipy.FusedStep` (a last step shorter than ``dt`` is ``u + h (L u + c)``).
    With ``affine_at`` the rows ``c(t_s)`` of an output interval's steps are evaluated together
    (:func:`affine_rows`) and the steps march through them."""

    def __init__(self, system: SemiDiscrete, dt: float) -> None:
        super().__init__(system, dt)
        self.L = system.L
        self.c = system.c(0.0) if system.affine_constant else None
        self.fused = FusedStep(self.L, dt)
        self.b = None if self.c is None else dt * self.c

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        self.steps += 1
        c = self.system.c(t) if self.c is None else self.c
        if h == self.dt:
            return self.fused(u, self.dt * c if self.b is None else self.b, np.empty_like(u))
        return u + h * (self.L @ u + c)

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        """As :meth:`Stepper.advance`, the steps of ``dt`` alternating between two buffers."""
        if h != self.dt:
            return super().advance(u, t0, t1, h)
        ((_, full, last),) = intervals((t1,), h, t0)
        if last == h:  # (within schedule.SNAP of h: taken as h) a last step of dt is a fused one too
            full, last = full + 1, 0.0
        u, buf = np.array(u, dtype=float), np.empty_like(u)
        if self.b is not None:
            for _ in range(full):
                self.fused(u, self.b, buf)
                u, buf = buf, u
            if last > 0.0:
                u = u + last * (self.L @ u + self.c)
        else:
            for s0, C in affine_rows(self.system, t0, h, full + (last > 0.0)):
                for j in range(C.shape[0]):
                    if s0 + j < full:
                        C[j] *= self.dt
                        self.fused(u, C[j], buf)
                        u, buf = buf, u
                    else:
                        u = u + last * (self.L @ u + C[j])
        self.steps += full + (last > 0.0)
        return u

    @property
    def counters(self) -> dict[str, Any]:
        return {"backend": "scipy-" + self.fused.format}


class NumbaEuler(ExplicitEuler):
    """Explicit Euler on ``du/dt = L u + c`` by the compiled kernel of :mod:`.kernels_numba`
    (:func:`compiled_euler`): :meth:`advance` takes all the steps between two output times in
    one call when ``c`` is constant; with ``affine_at``, the rows ``c(t_s)`` of the interval's
    steps are evaluated together (:func:`affine_rows`) and each step is one call of the
    compiled kernel on its row (no Python evaluation of ``c`` per step); with only ``c(t)``,
    ``c`` is evaluated before each step."""

    def __init__(self, system: SemiDiscrete, dt: float) -> None:
        super().__init__(system, dt)
        self.kernel = compiled_euler(system)
        self.c = system.c(0.0) if system.affine_constant else None

    def _run(self, state: Any, t: float, h: float, steps: int) -> None:
        """``steps`` steps of ``h`` from ``t`` on the kernel's ``state``."""
        if self.c is not None:
            state.advance(self.c, h, steps)
        else:
            for s in range(steps):
                state.advance(self.system.c(t + s * h), h, 1)
        self.steps += steps

    def _run_rows(self, state: Any, C: FloatArray, h: float) -> None:
        """One step of ``h`` per row of ``C`` (the affine part of each step), in chunks of about
        10 ms, each with the thread count the kernel's :class:`~.kernels_numba.ThreadChooser` picks."""
        import numba

        op, chooser = self.kernel, self.kernel.threads
        previous, done = numba.get_num_threads(), 0
        try:
            while done < C.shape[0]:
                nt = chooser.pick()
                k = min(chooser.chunk(nt), C.shape[0] - done)
                numba.set_num_threads(nt)
                start = time.perf_counter()
                op._call(state.u, state.buf, C[done:done + k], h, k)  # one compiled call, a row per step
                chooser.record(nt, (time.perf_counter() - start) / k)
                done += k
        finally:
            numba.set_num_threads(previous)
        self.steps += C.shape[0]

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        state = self.kernel.stepper(u)
        self._run(state, t, h, 1)
        return state.value()

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        ((_, full, last),) = intervals((t1,), h, t0)
        if last == h:  # (within schedule.SNAP of h: taken as h) one more full step
            full, last = full + 1, 0.0
        state = self.kernel.stepper(u)
        if self.c is None and self.system.affine_at is not None:
            for s0, C in affine_rows(self.system, t0, h, full + (last > 0.0)):
                k = max(0, min(C.shape[0], full - s0))  # the rows of full steps; a last short one after
                self._run_rows(state, C[:k], h)
                if k < C.shape[0]:
                    self._run_rows(state, C[k:], last)
            return state.value()
        self._run(state, t0, h, full)
        if last > 0.0:
            self._run(state, t0 + full * h, last, 1)
        return state.value()

    @property
    def counters(self) -> dict[str, Any]:
        return {"backend": "numba-" + self.kernel.format}


class RungeKutta(Stepper):
    """An explicit Runge-Kutta method from its Butcher tableau ``C``, ``A``, ``B / B_DENOMINATOR``
    (as SciPy's ``integrate._ivp.rk.RungeKutta``; Hairer, Norsett & Wanner, *Solving Ordinary
    Differential Equations I*, II.1):

    .. math::  k_i = f\\Big(t + c_i h,\\; u + h \\sum_{j<i} a_{ij} k_j\\Big),\\qquad
               u_{n+1} = u_n + h \\sum_i b_i k_i.

    The weights are stored as integers over a common denominator, so that the sum is formed
    as it is written on paper.
    """

    explicit = True
    C: ClassVar[tuple[float, ...]]
    A: ClassVar[tuple[tuple[float, ...], ...]]
    B: ClassVar[tuple[int, ...]]
    B_DENOMINATOR: ClassVar[int] = 1

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        k: list[FloatArray] = []
        for c_i, a_i in zip(self.C, self.A):
            y = u
            for a_ij, k_j in zip(a_i, k):
                if a_ij:
                    y = y + (h * a_ij) * k_j
            k.append(self.system.rhs(t + c_i * h, y))
        weighted = self.B[0] * k[0]
        for b_i, k_i in zip(self.B[1:], k[1:]):
            weighted = weighted + b_i * k_i
        self.steps += 1
        return u + h / self.B_DENOMINATOR * weighted


class RK4(RungeKutta):
    """The classical fourth-order Runge-Kutta method (Kutta 1901)."""

    C = (0.0, 0.5, 0.5, 1.0)
    A = ((),
         (0.5,),
         (0.0, 0.5),
         (0.0, 0.0, 1.0))
    B = (1, 2, 2, 1)
    B_DENOMINATOR = 6

    @staticmethod
    def stability_function(z: complex) -> complex:
        """The degree-4 Taylor polynomial of :math:`e^z`, that of every explicit four-stage
        method of order 4 (Hairer & Wanner, *Solving ODEs II*, IV.2)."""
        return 1.0 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


class Theta(Stepper):
    """The theta method on ``du/dt = L u + c(t)``:

    .. math::  (I - \\theta h L)\\,u_{n+1} = u_n + (1 - \\theta) h L u_n
               + h\\big((1 - \\theta)\\,c(t_n) + \\theta\\,c(t_n + h)\\big),

    with ``I - theta h L`` factorised by sparse LU once per step size (:attr:`factorizations`),
    in the minimum-degree order of its pattern (:func:`methods.linalg.factorize`).
    """

    linear_only = True

    def __init__(self, system: SemiDiscrete, dt: float, theta: float = 1.0) -> None:
        super().__init__(system, dt)
        self.theta = theta
        self.L = sparse.csc_matrix(system.L)
        self.eye = sparse.identity(system.n, format="csc")
        self.lus: dict[float, Any] = {}

    def _lu(self, h: float) -> Any:
        key = round(h / self.dt, 9)
        if key not in self.lus:
            self.lus[key] = factorize(self.eye - self.theta * h * self.L)
        return self.lus[key]

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        theta, c = self.theta, self.system.c
        explicit = u + h * (1 - theta) * (self.L @ u) if theta != 1.0 else u
        rhs = explicit + h * ((1 - theta) * c(t) + theta * c(t + h))
        self.steps += 1
        return self._lu(h).solve(rhs)

    @property
    def factorizations(self) -> int:
        return len(self.lus)

    @property
    def counters(self) -> dict[str, Any]:
        return {"factorizations": self.factorizations}


class Exponential(Stepper):
    """Exponential integration of ``du/dt = L u + c`` (Al-Mohy & Higham, SIAM J. Sci. Comput.
    33 (2011) 488, ``expm_multiply``), ``c`` frozen at the step midpoint:

    .. math::  \\begin{pmatrix} u_{n+1} \\\\ 1 \\end{pmatrix} = \\exp\\left(h \\begin{pmatrix} L & c(t_n + h/2) \\\\
               0 & 0 \\end{pmatrix}\\right) \\begin{pmatrix} u_n \\\\ 1 \\end{pmatrix}.

    Exact in time for a constant ``c``, which :meth:`advance` then takes in one step.

    Where it costs less (:meth:`dense_is_cheaper`: small systems, long steps), the exponential is
    the dense ``scipy.linalg.expm`` (Al-Mohy & Higham 2009, scaling and squaring) instead of the
    action ``expm_multiply``, whose products grow with ``h ||L||_1``: on the 1D slab
    (n = 80, ``h ||L||_1`` = 2600) 1 ms against 100 ms, the two agreeing to 1e-13.
    """

    linear_only = True
    #: Flop rate and time of one sparse product (its Python overhead included) for the cost
    #: model of :meth:`dense_is_cheaper`; the largest system the dense path takes (8 n^2 bytes).
    DENSE_FLOPS = 5e9
    PRODUCT_S = 10e-6
    DENSE_MAX = 2000

    def __init__(self, system: SemiDiscrete, dt: float) -> None:
        super().__init__(system, dt)
        self.L = sparse.csr_matrix(system.L)
        self.norm_1 = float(abs(self.L).sum(axis=0).max()) if self.L.nnz else 0.0
        self._dense: FloatArray | None = None

    def dense_is_cheaper(self, h: float) -> bool:
        """Whether the dense exponential of the ``(n+1)^2`` augmented matrix is estimated to cost
        less than ``expm_multiply``: about ``2 n^3 (log2(h ||L||_1) + 10)`` flops (squarings and a
        degree-13 Pade approximant) against about ``1.3 h ||L||_1`` sparse products (measured)."""
        n = self.system.n + 1
        if n > self.DENSE_MAX:
            return False
        hn = h * self.norm_1
        dense = 2.0 * n**3 * (math.log2(max(hn, 1.0)) + 10.0) / self.DENSE_FLOPS
        action = max(1.3 * hn, 10.0) * (self.PRODUCT_S + 2e-9 * (self.L.nnz + n))
        return dense < action

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        c = self.system.c(t + h / 2)
        self.steps += 1
        v = np.concatenate([u, [1.0]])
        n = self.system.n
        if self.dense_is_cheaper(h):
            if self._dense is None:
                self._dense = np.zeros((n + 1, n + 1))
                self._dense[:n, :n] = self.L.toarray()
            self._dense[:n, n] = c
            return (scipy.linalg.expm(h * self._dense) @ v)[:n]
        aug = sparse.bmat([[self.L, sparse.csr_matrix(c[:, None])], [None, sparse.csr_matrix((1, 1))]], format="csr")
        return spla.expm_multiply(h * aug, v)[:n]

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        if self.system.affine_constant:  # exact in time: one step per output interval
            return self.step(t0, u, t1 - t0)
        return super().advance(u, t0, t1, h)


#: steps per shortest output interval of the exponential integrator with time-dependent data (``dt``
#: unset): its midpoint rule's error ~ (h/T)^2 of the data's change, 1e-4 of it here
EXPONENTIAL_STEPS = 100

#: the method of each ``time_integrator`` name
METHODS: dict[str, type[Stepper]] = {"euler": ExplicitEuler, "rk4": RK4, "theta": Theta, "exponential": Exponential}
INTEGRATORS: tuple[str, ...] = tuple(METHODS)
EXPLICIT: tuple[str, ...] = tuple(name for name, cls in METHODS.items() if cls.explicit)


def compiled_euler(system: SemiDiscrete) -> Any:
    """The :class:`~.kernels_numba.CompiledEuler` of a linear ``system``'s ``L``, built once and
    kept on the system (numba is imported here, not before). Call its ``warm()`` inside a
    solver's ``with self.jit():`` so that compiling (or loading the cached machine code)
    counts as JIT time."""
    if system.L is None:
        raise ValueError("compiled_euler needs a linear system (L is None)")
    if system.compiled is None:
        from . import kernels_numba

        system.compiled = kernels_numba.CompiledEuler(system.L)
    return system.compiled


def make_stepper(system: SemiDiscrete, method: str, dt: float, theta: float = 1.0, backend: str = "scipy") -> Stepper:
    """The :class:`Stepper` of ``method`` for ``system``; explicit Euler on a linear system by
    the ``backend``'s kernel."""
    if method == "euler" and system.is_linear:
        if backend == "numba":
            return NumbaEuler(system, dt)
        if system.affine_constant or system.affine_at is not None:
            return FusedEuler(system, dt)
    if method == "theta":
        return Theta(system, dt, theta)
    return METHODS[method](system, dt)


# -- stability -------------------------------------------------------------------------------
@dataclass(frozen=True)
class StabilityEstimate:
    """The dominant eigenvalue of a system's stability operator, as :func:`stability_estimate` found it.

    Attributes
    ----------
    eigenvalue
        The estimate (from beyond the true dominant eigenvalue in modulus, with a margin; see
        :func:`dominant_eigenvalue`).
    how
        ``"lanczos"`` (a symmetric operator), ``"lanczos-symmetric-part"``, ``"dense"``,
        ``"empty"`` or ``"none"`` (no operator).
    iterations
        Lanczos iterations (operator products) taken.
    seconds
        Wall time of the estimate (the counter ``stability_s``).
    """

    eigenvalue: complex
    how: str
    iterations: int = 0
    seconds: float = 0.0


def _lanczos_update_py(w: FloatArray, v: FloatArray, v_prev: FloatArray, b: float) -> tuple[float, float]:
    """The Lanczos three-term update in place, in two passes over the vectors:
    ``w <- w - b v_prev``, ``a = w . v``, ``w <- w - a v``; returns ``(a, |w|^2)``."""
    a = 0.0
    for i in range(w.size):
        w[i] -= b * v_prev[i]
        a += w[i] * v[i]
    ww = 0.0
    for i in range(w.size):
        w[i] -= a * v[i]
        ww += w[i] * w[i]
    return a, ww


def _lanczos_update_numpy(w: FloatArray, v: FloatArray, v_prev: FloatArray, b: float) -> tuple[float, float]:
    """:func:`_lanczos_update_py` by numpy, one thread (ufuncs; BLAS level 1 may start its threads,
    which on a loaded machine wait for a free core at every call)."""
    if b:
        w -= b * v_prev
    a = float(np.add.reduce(w * v))
    w -= a * v
    return a, float(np.add.reduce(w * w))


@functools.cache
def _lanczos_update() -> Callable[[FloatArray, FloatArray, FloatArray, float], tuple[float, float]]:
    """:func:`_lanczos_update_py` compiled by numba (cached on disk) when numba is importable, else
    the numpy form."""
    if not numba_available():
        return _lanczos_update_numpy
    import numba

    return numba.njit(cache=True, nogil=True, fastmath={"contract"})(_lanczos_update_py)  # type: ignore[no-any-return]


def start_vector(n: int, seed: int = 0) -> FloatArray:
    """The Lanczos start: a random sign times a magnitude uniform in ``[1/2, 1]``, ``u_i - 1`` where
    ``u_i < 1/2`` and ``u_i`` elsewhere, ``u_i`` uniform in ``[0, 1)`` from splitmix64 of ``(seed, i)``
    (Steele, Lea & Flood 2014), compiled when numba is importable
    (:func:`~.kernels_numba.start_vector`, which :class:`~.kernels_numba.KernelLanczos` calls), else
    by numpy; the same numbers either way.

    No entry is near zero: the extreme mode of a jittered set lives on a few rows (a close pair, a
    boundary row), and a start small on all of them lets Lanczos stop before it sees that mode. Over
    the survey's estimates (``benchmarks/survey_stability_estimate.py``) a start uniform in
    ``[-1/2, 1/2)`` left the step limit up to 3.6 % too long, a normal one 3.6 %, random signs alone
    (``+-1``) 2.7 %, this one 1.4 % (``LANCZOS_MARGIN``'s notes)."""
    if numba_available():
        from .kernels_numba import start_vector as compiled

        v = np.empty(n)
        compiled(v, 0, n, seed)
        return v
    with np.errstate(over="ignore"):
        z = np.uint64(seed) * np.uint64(0x94D049BB133111EB) + np.arange(1, n + 1, dtype=np.uint64) * np.uint64(
            0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
    u = (z >> np.uint64(11)).astype(np.float64) * 2.0**-53
    return np.where(u < 0.5, u - 1.0, u)


def start_weights(diagonal: FloatArray, scale: float) -> FloatArray:
    """The Lanczos start's weights from the operator's diagonal and its largest weight in modulus ``scale``,
    ``(max(round(levels |d_i| / scale), 1) / levels) ** power`` (:data:`~.lanczos.START_POWER`: the extreme mode
    lives near the rows of large diagonal; the level rounded, so that diagonals equal to round-off weigh the same,
    as the compiled layout's pattern classes store one of them), the numbers of
    :func:`~.kernels_numba.segment_start`. Ones where ``scale`` is zero."""
    from .lanczos import START_LEVELS, START_POWER

    d = np.abs(np.asarray(diagonal, dtype=np.float64))
    if not scale > 0.0:
        return np.ones(d.size)
    q = np.maximum(np.floor(float(START_LEVELS) * (d * (1.0 / scale)) + 0.5), 1.0) * (1.0 / float(START_LEVELS))
    w = np.ones(d.size)
    for _ in range(START_POWER):  # (products, as the compiled weights take them)
        w *= q
    return w


class _ProductLanczos:
    """Lanczos steps on a symmetric ``product`` (``v -> A v``) from a random start (:func:`start_vector`, seeded),
    the vector updates one compiled pass pair (:func:`_lanczos_update`) on one thread. :meth:`step`
    returns ``(alpha, beta, orth)`` as :class:`~.kernels_numba.KernelLanczos` does (``orth`` at the
    second step only, else 0)."""

    def __init__(self, product: Callable[[FloatArray], FloatArray], n: int, seed: int = 0,
                 products_per_step: int = 1, weights: FloatArray | None = None) -> None:
        self.product, self.update = product, _lanczos_update()
        v = start_vector(n, seed)
        if weights is not None:  # (start_weights of the operator's diagonal)
            v *= weights
        v *= 1.0 / math.sqrt(float(np.add.reduce(v * v)))  # no BLAS: its threads wait for a core on a busy machine
        self.v, self.v_prev, self.b, self.k = v, np.zeros(n), 0.0, 0
        self.products_per_step = products_per_step

    def step(self) -> tuple[float, float, float]:
        self.k += 1
        w = self.product(self.v)
        orth = float(np.add.reduce(self.v_prev * w)) - self.b if self.k == 2 else 0.0
        a, ww = self.update(w, self.v, self.v_prev, self.b)
        self.b = b = math.sqrt(ww)
        if b > 0.0:
            w *= 1.0 / b
        self.v_prev, self.v = self.v, w
        return a, b, orth

    def estimate(self, k_min: int, k_max: int, rtol: float, check: bool) -> tuple[float, float, float, float, int, bool]:
        """The steps from the first until :func:`~.lanczos.lanczos_status` stops them (at most ``k_max``), as
        :meth:`~.kernels_numba.KernelLanczos.estimate` takes them in one compiled call."""
        from .lanczos import lanczos_status  # (imports numba where it is importable: not at this module's import)

        ab, ends, work = np.zeros((k_max, 3)), np.zeros(4), np.empty(2 * k_max)
        for k in range(1, k_max + 1):
            ab[k - 1] = self.step()
            status = lanczos_status(ab, k, k_min, rtol, check, ends, work)
            if status:
                return float(ends[0]), float(ends[1]), float(ends[2]), float(ends[3]), k, status != 2
        raise AssertionError("lanczos_status stops at k_max")  # pragma: no cover


#: the Lanczos estimate of :func:`dominant_eigenvalue`: at least ``LANCZOS_K_MIN`` steps, stopped when the lower
#: end's residual is ``LANCZOS_RTOL`` of the Ritz values' spread. Looser is not safe: on the jittered plate at
#: 81 x 81 (sph-brookshaw), 5 % stops after 9 steps 2 % inside the extreme eigenvalue (a mode Lanczos finds late),
#: 3 % after 19, 2 % beyond it. The end widened by its residual is not a proof (Lanczos may stop with a Ritz value
#: near another eigenvalue before its space holds the extreme mode), so the estimate is widened by
#: ``LANCZOS_MARGIN`` of itself as well. Measured 2026-12-22 (``benchmarks/survey_stability_estimate.py``) over
#: every particle method on ten problems (plate, composite and convection slabs, manufactured 3D, annulus, disk,
#: L-shape, mixed Neumann, step, cube; the lattice, jittered, and jittered with each particle's own volume), the
#: step limit of the estimate without the margin against the true one (the operator's own eigenvalues, ARPACK),
#: with the start of :func:`start_vector` weighted by :func:`start_weights`: at most 1.37 % too long over 5616
#: estimates (48 seeds a case; 4 beyond 1 %), 2.08 % at twice the particles a side in 1D and 2D, sqrt(2) times
#: in 3D (``--scale 2``; 2856, 24 seeds: sph-brookshaw on the jittered manufactured cube). The margin was 2 %
#: from six seeds a case (at most 1.1 %); 48 seeds of the start used then (uniform in ``[-1/2, 1/2)``) found
#: 3.57 % (so-ssph on the jittered disk, whose extreme eigenvalue Lanczos saw at the 15th step of that seed's
#: start, after the rule had stopped at the 12th).
LANCZOS_K_MIN, LANCZOS_RTOL, LANCZOS_MARGIN = 8, 0.03, 0.03


def _lanczos(steps: Any, *, symmetric_check: bool, k_min: int = LANCZOS_K_MIN, k_max: int = 40,
             rtol: float = LANCZOS_RTOL) -> tuple[float, float, float, float, int, bool]:
    """The extreme Ritz values of a symmetric operator after ``k`` Lanczos steps (Golub & Van Loan,
    *Matrix Computations*, 4th ed., 10.1), with their residual norms ``|beta_k s_k|`` (Parlett,
    *The Symmetric Eigenvalue Problem*, 13.2: an eigenvalue lies within it of the Ritz value), by
    ``steps.estimate`` (:class:`_ProductLanczos`, or :class:`~.kernels_numba.KernelLanczos` on a
    compiled operator, whose whole estimate is one compiled call), both stopped by
    :func:`~.lanczos.lanczos_status`, the ends of the tridiagonal matrix by
    :func:`~.lanczos.tridiagonal_ends`.

    Steps until ``k >= k_min`` and the lower end's residual is at most ``rtol`` times the spread
    of the Ritz values (or ``k_max``, or an invariant subspace). With ``symmetric_check``, the
    second step tests the symmetry of the operator for free: ``v_0^T (A v_1) = beta_1`` holds
    for a symmetric ``A`` (to round-off; ``orth`` is the difference), and differs for random
    ``v_0, v_1`` when ``A`` is not.

    Returns ``(theta_min, r_min, theta_max, r_max, k, symmetric)`` (``symmetric`` False: the
    check failed and the values are meaningless).
    """
    return steps.estimate(k_min, k_max, rtol, symmetric_check)  # type: ignore[no-any-return]


def warm_stability(compiled: bool = True) -> None:
    """Compile (or load from numba's cache) the Lanczos update of :func:`dominant_eigenvalue` and, with
    ``compiled``, its steps on the compiled kernels' layouts (about 0.3 s to load, once a process);
    call it inside a solver's ``with self.jit():`` so that this counts as JIT time, not as
    ``stability_s``."""
    from .lanczos import lanczos_status

    _lanczos_update()(np.zeros(1), np.zeros(1), np.zeros(1), 0.0)
    lanczos_status(np.ones((2, 3)), 2, 1, 0.0, False, np.zeros(4), np.zeros(4))
    if compiled and numba_available():
        from .kernels_numba import warm_lanczos

        warm_lanczos()


def dominant_eigenvalue(A: sparse.spmatrix, kernel: Any = None) -> tuple[complex, str, int]:
    r"""The dominant eigenvalue of ``A`` (largest modulus), estimated from beyond, and how.

    A few Lanczos steps (:func:`_lanczos`; 8 to 40 products, stopped when the residual is 3 %
    of the Ritz values' spread) on ``A`` when it is symmetric, else on its symmetric part
    :math:`H = (A + A^T)/2`, whose smallest eigenvalue bounds the real parts of ``A``'s
    eigenvalues from below (Bendixson 1902: :math:`\lambda(A)` lies in the numerical range,
    whose real parts are :math:`[\lambda_{min}(H), \lambda_{max}(H)]`), from a start weighted
    toward the rows of large diagonal (:func:`start_vector`, :func:`start_weights`). The estimate is the end of the
    Ritz values farthest from zero widened by its residual norm,
    :math:`\theta_{min} - |\beta_k s_k|`, and by 3 % of itself (``LANCZOS_MARGIN``), taken as a
    real eigenvalue. It is not a proof (Lanczos may stop near another eigenvalue before it sees
    the extreme mode): over every particle method on ten problems, the lattice, jittered, and
    jittered with each particle's own volume, 48 seeds each, its Euler step limit without the margin
    was at most 1.4 % beyond the true one (2.1 % on larger sets), and so within it with the margin
    (``LANCZOS_MARGIN``'s notes); a given step is first checked against Gershgorin's bound, which
    is one (:func:`stability_estimate`). The spectra of these diffusion
    operators are real or nearly so (imaginary parts at most 3 % of the dominant eigenvalue on
    jittered sets, where a real estimate ``x`` in place of ``x + iy`` changes the Euler limit
    :math:`-2x / (x^2 + y^2)` by 0.1 %).

    With ``kernel`` (the system's :class:`~.kernels_numba.CompiledEuler` of ``A``), the whole
    estimate is one compiled call on the kernel's own layout (:class:`~.kernels_numba.KernelLanczos`,
    on ``I + h A``, ``h`` its largest weight's inverse; the stopping rule and the tridiagonal
    matrix's ends compiled, :mod:`.lanczos`): a step is one compiled pass of the product with the
    step's two dot products and one orthogonalisation pass, about the cost of an Euler step. A
    sample of mirror weights (:meth:`~.kernels_numba.CompiledEuler.asymmetric`) tells most
    non-symmetric layouts apart before any product; the others by the symmetry test of the first
    two steps. On a non-symmetric ``A`` in row segments the symmetric part is laid out once
    (:meth:`~.kernels_numba.CompiledEuler.symmetric_part`: its shared rows' patterns symmetrised,
    the rows near other patterns with weights of their own, in float32, its Lanczos vectors float32 too),
    so that its steps cost what ``A``'s do or less; where that layout would take too much memory, scipy's
    products. A CSR step adds ``A^T v`` instead, scattered by each of two shares of rows into a vector
    of its own (1.15-1.27 Euler steps a Lanczos step, no build). Without a kernel, products by scipy
    (``A^T``: the CSC view of ``A``, no transpose built). Small operators (``n <= 64``): dense
    eigenvalues.

    Returns ``(eigenvalue, how, products)`` (products by ``A`` or ``A^T``).
    """
    n = A.shape[0]
    if n == 0:
        return 0j, "empty", 0
    if n <= 64:
        ev = np.linalg.eigvals(sparse.csr_matrix(A).toarray())
        return complex(ev[np.argmax(np.abs(ev))]), "dense", 0
    if getattr(A, "format", None) != "csr":  # (a CSR operator as it is: scipy's constructor checks its indices)
        A = sparse.csr_matrix(A)
    scale = kernel.scale if kernel is not None else 0.0

    kept: list[FloatArray] = []  # (not functools.cache: its wrapper, made at every call, took 3 us, a quarter step at 81 x 81)

    def weights() -> FloatArray:  # the start's weights for scipy's products (once, where they are used)
        if not kept:
            from .lanczos import largest_weight

            kept.append(start_weights(A.diagonal(), largest_weight(A)))
        return kept[0]

    def product_h(v: FloatArray) -> FloatArray:  # scipy's product by the symmetric part (A^T: A's CSC view)
        w = A @ v
        w += A.T @ v
        w *= 0.5
        return w
    threads: contextlib.AbstractContextManager[Any]
    if scale > 0.0:  # the steps on the kernel's layout, of I + h A (h A of order one)
        from .kernels_numba import KernelLanczos

        h, shift = 1.0 / scale, 1.0

        def steps(symmetric_part: bool, before: Any = None) -> Any:
            try:
                return KernelLanczos(kernel, h, symmetric_part=symmetric_part, work=getattr(before, "work", None))
            except ValueError:  # a symmetric part too large to lay out: products by scipy, of I + h H
                return _ProductLanczos(lambda v: v + h * product_h(v), n, products_per_step=2, weights=weights())
        threads = _threads(kernel)
    else:  # products by scipy, of A
        h, shift = 1.0, 0.0

        def product(v: FloatArray) -> FloatArray:
            return A @ v

        def steps(symmetric_part: bool, before: Any = None) -> Any:
            return _ProductLanczos(product_h if symmetric_part else product, n, products_per_step=1 + symmetric_part,
                                   weights=weights())
        threads = contextlib.nullcontext()
    how, products, first = "lanczos", 0, None
    with threads:
        symmetric = not (scale > 0.0 and kernel.asymmetric())  # a sample of mirror weights that differ: no test
        if symmetric:
            first = steps(False)
            lo, r_lo, hi, r_hi, k, symmetric = _lanczos(first, symmetric_check=True)
            products = k
        if not symmetric:  # the symmetric part H = (A + A^T) / 2 (its vectors where the first run's were)
            how = "lanczos-symmetric-part"
            sym = steps(True, first)
            lo, r_lo, hi, r_hi, k, _ = _lanczos(sym, symmetric_check=False)
            products += k * sym.products_per_step
    lo, r_lo, hi, r_hi = (lo - shift) / h, r_lo / h, (hi - shift) / h, r_hi / h
    return _farther(lo - r_lo, hi + r_hi) * (1.0 + LANCZOS_MARGIN), how, products


class _threads:  # noqa: N801 - used as a function: ``with _threads(kernel):``
    """numba's thread count set, for the block, to the one ``kernel``'s steps run fastest with (its
    :class:`~.kernels_numba.ThreadChooser`: on a shared machine one thread may beat two). A class, not a
    ``contextlib`` generator, whose machinery took 2 of its 5.7 us (a step at 81 x 81 is 12)."""

    __slots__ = ("previous", "wanted")

    def __init__(self, kernel: Any) -> None:
        import numba

        chooser = kernel.threads
        self.previous = numba.get_num_threads()
        self.wanted = chooser.best() if len(chooser.per_step) == len(chooser.options) else chooser.options[0]

    def __enter__(self) -> None:
        if self.wanted != self.previous:  # (set only then: each call costs a few microseconds)
            import numba

            numba.set_num_threads(self.wanted)

    def __exit__(self, *exc: object) -> None:
        if self.wanted != self.previous:
            import numba

            numba.set_num_threads(self.previous)


def gershgorin_bounds(A: sparse.spmatrix, kernel: Any = None) -> tuple[float, float]:
    r"""``(low, high)``: the ends of the Gershgorin discs of the symmetric part
    :math:`H = (A + A^T)/2`, centres :math:`A_{ii}`, radii
    :math:`\tfrac12\sum_{j \ne i} (|A_{ij}| + |A_{ji}|)`. Every eigenvalue of ``A`` has its real
    part in ``[low, high]`` (the numerical range, Bendixson 1902, lies over
    :math:`[\lambda_{min}(H), \lambda_{max}(H)]`, and Gershgorin's discs hold :math:`H`'s
    eigenvalues): a bound that costs one pass over the operator. On the particle operators of
    the plate it is 1.2 to 2.2 times the dominant eigenvalue (Lanczos: 1.004 to 1.02).

    With ``kernel`` (the system's :class:`~.kernels_numba.CompiledEuler` of ``A``), from the
    kernel's own layout (a lattice operator: a pass over ``n``, less than a step).
    """
    if kernel is not None:
        return kernel.gershgorin()  # type: ignore[no-any-return]
    A = sparse.csr_matrix(A)
    n = A.shape[0]
    d, own, mirror = np.zeros(n), np.zeros(n), np.zeros(n)  # the diagonal, the half radii of A and of A^T
    for r0, r1 in _row_chunks(A.indptr, GERSHGORIN_CHUNK):  # the temporaries a chunk's size, not the operator's
        s, e = A.indptr[r0], A.indptr[r1]
        rows = np.repeat(np.arange(r0, r1), np.diff(A.indptr[r0:r1 + 1]))
        cols, a = A.indices[s:e], A.data[s:e]
        on = cols == rows
        d[r0:r1] += np.bincount(rows[on] - r0, weights=a[on], minlength=r1 - r0)
        a = 0.5 * np.abs(a)
        a[on] = 0.0
        own[r0:r1] += np.bincount(rows - r0, weights=a, minlength=r1 - r0)
        mirror += np.bincount(cols, weights=a, minlength=n)
    radius = own + mirror
    return float(np.min(d - radius)), float(np.max(d + radius))


#: stored entries of the operator a chunk of :func:`gershgorin_bounds` takes at most (beyond one row's): its
#: temporaries about 25 bytes an entry (3.1 times the weights' bytes measured), 26 MB a chunk, where the whole
#: operator's took about 3.5 GiB at 10^6 particles in 3D
GERSHGORIN_CHUNK = 1 << 20


def _row_chunks(indptr: npt.NDArray[np.integer], entries: int) -> Iterator[tuple[int, int]]:
    """Consecutive row ranges ``[r0, r1)`` covering every row, each of at most ``entries`` stored entries
    (or one row, where a row has more)."""
    n = indptr.size - 1
    r0 = 0
    while r0 < n:
        r1 = int(np.searchsorted(indptr, indptr[r0] + entries, side="right")) - 1
        r1 = min(n, max(r1, r0 + 1))
        yield r0, r1
        r0 = r1


def stability_estimate(system: SemiDiscrete, dt: float | None = None, method: str = "euler") -> StabilityEstimate:
    """The dominant eigenvalue of ``system``'s stability operator, found once and kept on the
    system (``system.stability``), timed as ``stability_s``.

    With a step ``dt`` of the explicit ``method`` to check, the Gershgorin bound of the real parts
    (:func:`gershgorin_bounds`, one pass over the operator) is tried first: where ``dt`` is within
    the limit it gives, the check is done (``how = "gershgorin"``; the estimate is then a bound,
    20 to 55 % beyond the dominant eigenvalue on the plate's operators, and ``dt_stable`` a lower
    bound of the limit). Otherwise, or with ``dt`` unset (the step is then a fraction of the
    limit, which must be close), a few Lanczos steps (:func:`dominant_eigenvalue`).

    A solver calls it in its ``setup`` with the step it will take (after building the compiled
    kernel, whose layout and steps the bound and the Lanczos products use), so that
    :func:`integrate` finds it there and the harness counts it as set-up time, not solve time.
    """
    est = system.stability
    if est is not None and (est.how != "gershgorin" or (dt is not None and _within(dt, stable_step(method, est.eigenvalue)))):
        return est
    start = time.perf_counter()
    op = system.stability_operator if system.stability_operator is not None else system.L
    if op is None:
        system.stability = StabilityEstimate(0j, "none", 0, time.perf_counter() - start)
        return system.stability
    kernel = system.compiled if (system.compiled is not None and op is system.L) else None
    before = est.seconds if est is not None else 0.0  # a bound found before that did not suffice
    if dt is not None and est is None and op.shape[0] > 64:
        low, high = gershgorin_bounds(op, kernel)
        lam = _farther(low, high)
        if lam.real <= 0.0 and _within(dt, stable_step(method, lam)):
            system.stability = StabilityEstimate(lam, "gershgorin", 0, time.perf_counter() - start)
            return system.stability
    lam, how, k = dominant_eigenvalue(op, kernel)
    system.stability = StabilityEstimate(lam, how, k, before + time.perf_counter() - start)
    return system.stability


def _within(dt: float, limit: float) -> bool:
    """``dt`` within the stability ``limit`` (to a relative 1e-6: a step given as the limit passes)."""
    return dt <= limit * (1 + 1e-6)


def _farther(low: float, high: float) -> complex:
    """The end of a real interval of eigenvalues farthest from zero, as the dominant eigenvalue."""
    return complex(low if abs(low) >= abs(high) else high, 0.0)


def stable_step(method: str, lam: complex) -> float:
    """Largest ``dt`` with ``|R(dt lam)| <= 1`` for the explicit ``method`` (inf if ``lam = 0``).

    Explicit Euler: :math:`\\Delta t \\le -2\\,\\mathrm{Re}\\lambda/|\\lambda|^2`; other methods:
    bisection on the method's :meth:`~Stepper.stability_function` along the ray through ``lam``.
    """
    if lam == 0:
        return math.inf
    if lam.real >= 0:
        return 0.0
    if method == "euler":
        return -2.0 * lam.real / abs(lam) ** 2
    R = METHODS[method].stability_function
    lo, hi = 0.0, 3.0 / abs(lam)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if abs(R(mid * lam)) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo


def _step_size(system: SemiDiscrete, method: str, dt: float | None, times: FloatArray, allow_unstable: bool,
               safety: float, report: StepReport) -> float:
    """``dt`` checked against the explicit stability limit (noted in ``report``), or its default:
    ``safety`` times that limit; the longest output interval (exponential with constant data: exact
    in time), a hundredth of the shortest (exponential with time-dependent data, whose midpoint rule
    is second order in the step), a twentieth of the shortest (theta)."""
    if method in EXPLICIT:
        est = stability_estimate(system, dt, method)
        lam = est.eigenvalue
        limit = stable_step(method, lam)
        report.eigenvalue, report.dt_stable = lam, limit
        report.counters.update(eigenvalue_estimate=est.how, stability_s=est.seconds)
        if dt is None:
            if not math.isfinite(limit) or limit <= 0:
                raise ParameterError(f"{method}: no stable explicit step (dominant eigenvalue {lam:.4g}); set dt")
            return safety * limit
        if not _within(dt, limit) and not allow_unstable:
            raise ParameterError(
                f"dt={dt:g} exceeds the {method} stability limit {limit:.4g} (dominant eigenvalue "
                f"{lam.real:.4g}{lam.imag:+.4g}i); lower dt, leave it unset, or set allow_unstable=true"
            )
        return dt
    if dt is not None:
        return dt
    spans = np.diff(np.concatenate([[0.0], times]))
    if method == "exponential":
        return float(spans.max()) if system.affine_constant else float(spans.min()) / EXPONENTIAL_STEPS
    return float(spans.min()) / 20.0


# -- the march -----------------------------------------------------------------------------
def _march(stepper: Stepper, u: FloatArray, times: FloatArray, dt: float, values: FloatArray) -> None:
    """``u`` from ``t = 0`` through the output ``times`` by ``stepper.advance`` with steps of
    ``dt``, the state at each output time into ``values``."""
    t0 = 0.0
    for k, t1 in enumerate(times):
        u = values[k] = stepper.advance(u, t0, float(t1), dt)
        t0 = float(t1)


def integrate(
    system: SemiDiscrete,
    u0: FloatArray,
    times: FloatArray,
    method: str = "euler",
    *,
    dt: float | None = None,
    theta: float = 1.0,
    allow_unstable: bool = False,
    safety: float = 0.8,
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
    if method not in METHODS:
        raise ParameterError(f"time_integrator={method!r} is not one of {', '.join(map(repr, INTEGRATORS))}")
    if dt is not None and not dt > 0:
        raise ParameterError(f"dt={dt!r} must be positive")
    backend = check_backend(backend)
    if METHODS[method].linear_only and not system.is_linear:
        raise ParameterError(f"time_integrator={method!r} needs a linear problem (constant k); use 'euler' or 'rk4'")
    if method == "theta" and not 0.0 <= theta <= 1.0:
        raise ParameterError(f"theta={theta!r} must be in [0, 1]")
    times = np.asarray(times, dtype=float)
    report = StepReport()
    u = np.array(u0, dtype=float)
    values = np.empty((times.size, u.size))
    if system.n == 0:
        return values, report
    report.dt = dt = _step_size(system, method, dt, times, allow_unstable, safety, report)
    stepper = make_stepper(system, method, dt, theta, backend)
    _march(stepper, u, times, dt, values)
    report.steps = stepper.steps
    report.counters.update(stepper.counters)
    return values, report
