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
  ``t``), and :class:`FusedEuler` (``backend="scipy"``, constant ``c``), a step being one
  fused sparse mat-vec ``u <- (I + dt L) u + dt c`` (:class:`~.kernels_scipy.FusedStep`).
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
stability limit from an estimate of the dominant eigenvalue of ``L`` (ARPACK, falling back
to a Gershgorin bound); with ``dt`` unset they take ``safety`` times that limit.
"""

from __future__ import annotations

import importlib.util
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import linalg as spla

from comparison.solver import ParameterError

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
    """Explicit Euler on ``du/dt = L u + c`` with constant ``c``: a step of ``dt`` is the fused
    mat-vec ``u <- (I + dt L) u + dt c`` of :class:`~.kernels_scipy.FusedStep` (a last step
    shorter than ``dt`` is ``u + h (L u + c)``)."""

    def __init__(self, system: SemiDiscrete, dt: float) -> None:
        super().__init__(system, dt)
        self.L, self.c = system.L, system.c(0.0)
        self.fused = FusedStep(self.L, dt)
        self.b = dt * self.c

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        self.steps += 1
        if h == self.dt:
            return self.fused(u, self.b, np.empty_like(u))
        return u + h * (self.L @ u + self.c)

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        """As :meth:`Stepper.advance`, the steps of ``dt`` alternating between two buffers."""
        if h != self.dt:
            return super().advance(u, t0, t1, h)
        ((_, full, last),) = intervals((t1,), h, t0)
        u, buf = np.array(u, dtype=float), np.empty_like(u)
        for _ in range(full + (last == h)):  # a last step of dt is a fused one too
            self.fused(u, self.b, buf)
            u, buf = buf, u
        if last != h:
            u = u + last * (self.L @ u + self.c)
        self.steps += full + 1
        return u

    @property
    def counters(self) -> dict[str, Any]:
        return {"backend": "scipy-" + self.fused.format}


class NumbaEuler(ExplicitEuler):
    """Explicit Euler on ``du/dt = L u + c`` by the compiled kernel of :mod:`.kernels_numba`
    (:func:`compiled_euler`): :meth:`advance` takes all the steps between two output times in
    one call when ``c`` is constant, one call per step with ``c(t)`` otherwise."""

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

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        state = self.kernel.stepper(u)
        self._run(state, t, h, 1)
        return state.value()

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        ((_, full, last),) = intervals((t1,), h, t0)
        if last == h:  # (within schedule.SNAP of h: taken as h) one more full step
            full, last = full + 1, 0.0
        state = self.kernel.stepper(u)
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

    with ``I - theta h L`` factorised by sparse LU once per step size (:attr:`factorizations`).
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
            self.lus[key] = spla.splu(sparse.csc_matrix(self.eye - self.theta * h * self.L))
        return self.lus[key]

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        theta, c = self.theta, self.system.c
        rhs = u + h * (1 - theta) * (self.L @ u) + h * ((1 - theta) * c(t) + theta * c(t + h))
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
    """

    linear_only = True

    def __init__(self, system: SemiDiscrete, dt: float) -> None:
        super().__init__(system, dt)
        self.L = sparse.csr_matrix(system.L)

    def step(self, t: float, u: FloatArray, h: float) -> FloatArray:
        c = self.system.c(t + h / 2)
        aug = sparse.bmat([[self.L, sparse.csr_matrix(c[:, None])], [None, sparse.csr_matrix((1, 1))]], format="csr")
        self.steps += 1
        return spla.expm_multiply(h * aug, np.concatenate([u, [1.0]]))[: self.system.n]

    def advance(self, u: FloatArray, t0: float, t1: float, h: float) -> FloatArray:
        if self.system.affine_constant:  # exact in time: one step per output interval
            return self.step(t0, u, t1 - t0)
        return super().advance(u, t0, t1, h)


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
        if system.affine_constant:
            return FusedEuler(system, dt)
    if method == "theta":
        return Theta(system, dt, theta)
    return METHODS[method](system, dt)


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
    ``safety`` times that limit; the longest output interval (exponential); a twentieth of the
    shortest (theta)."""
    if method in EXPLICIT:
        op = system.stability_operator if system.stability_operator is not None else system.L
        lam, how = dominant_eigenvalue(op) if op is not None else (0j, "none")
        limit = stable_step(method, lam)
        report.eigenvalue, report.dt_stable = lam, limit
        report.counters["eigenvalue_estimate"] = how
        if dt is None:
            if not math.isfinite(limit) or limit <= 0:
                raise ParameterError(f"{method}: no stable explicit step (dominant eigenvalue {lam:.4g}); set dt")
            return safety * limit
        if dt > limit * (1 + 1e-6) and not allow_unstable:
            raise ParameterError(
                f"dt={dt:g} exceeds the {method} stability limit {limit:.4g} (dominant eigenvalue "
                f"{lam.real:.4g}{lam.imag:+.4g}i); lower dt, leave it unset, or set allow_unstable=true"
            )
        return dt
    if dt is not None:
        return dt
    spans = np.diff(np.concatenate([[0.0], times]))
    return float(spans.max()) if method == "exponential" else float(spans.min()) / 20.0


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
