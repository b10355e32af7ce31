"""Case (d) of Jiang et al. (2011): 1D conduction with a temperature-dependent conductivity, eq (26).

:math:`T_t = \\partial_x[k(T)\\,\\partial_x T]`, :math:`k(T) = 1 + \\beta T + \\gamma T^2`, on [0, 1]
with T(x, 0) = 0, T(0, t) = 0, T(1, t) = 1 (spec 4.4). The paper's three coefficient sets
(Fig. 7) are registered as ``nonlinear-1d-a`` (beta, gamma) = (-1, 0.3), ``-b`` (1, 1) and
``-c`` (-2, 3); :func:`nonlinear_1d` builds any other.

There is no transient closed form. The steady state is closed-form (the flux is constant):
with the Kirchhoff transform :math:`F(T) = \\int_0^T k = T + \\tfrac\\beta2T^2 + \\tfrac\\gamma3T^3`,
:math:`F(T(x)) = F(1)\\,x` (:func:`steady_profile`). The transient reference is
``"mol"`` (:func:`mol_reference`): a fine conservative method of lines integrated by
:func:`scipy.integrate.solve_ivp`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from comparison import Box, Dirichlet, Material, Neumann, Problem, register_problem, register_reference
from comparison.references import cached

FloatArray = npt.NDArray[np.float64]

#: The paper's coefficient sets (Fig. 7 a, b, c).
PAPER_COEFFICIENTS: dict[str, tuple[float, float]] = {"a": (-1.0, 0.3), "b": (1.0, 1.0), "c": (-2.0, 3.0)}

#: Bump when the discretisation changes, so that cached references are recomputed.
MOL_VERSION = 1


# -- closed-form pieces -------------------------------------------------------------------
def kirchhoff(T: npt.ArrayLike, beta: float, gamma: float) -> FloatArray:
    r"""Kirchhoff transform :math:`F(T) = \int_0^T k = T + \frac\beta2T^2 + \frac\gamma3T^3`."""
    T = np.asarray(T, dtype=float)
    return T * (1.0 + T * (beta / 2.0 + T * gamma / 3.0))


def steady_profile(x: npt.ArrayLike, beta: float, gamma: float, tol: float = 1e-14) -> FloatArray:
    r"""Steady state of eq. (26): solve :math:`F(T) = F(1)\,x` for T in [0, 1] (spec 4.4).

    F is increasing where k > 0, so a safeguarded Newton iteration (bisection whenever the
    Newton step leaves the bracket) converges for every point at once.
    """
    x = np.asarray(x, dtype=float)
    target = kirchhoff(1.0, beta, gamma) * np.clip(x, 0.0, 1.0)
    lo, hi = np.zeros_like(target), np.ones_like(target)
    T = np.clip(x, 0.0, 1.0).astype(float)
    for _ in range(100):
        r = kirchhoff(T, beta, gamma) - target
        lo = np.where(r <= 0, T, lo)
        hi = np.where(r >= 0, T, hi)
        k = 1.0 + beta * T + gamma * T**2
        step = np.divide(r, k, out=np.zeros_like(r), where=k > 0)
        new = T - step
        bad = ~((new > lo) & (new < hi)) | (k <= 0)
        new = np.where(bad, 0.5 * (lo + hi), new)
        done = np.all(np.abs(new - T) <= tol)
        T = new
        if done:
            break
    return T


def _polynomial(beta: float, gamma: float) -> str:
    """``1 - T + 0.3 T^2`` for (beta, gamma) = (-1, 0.3)."""
    out = "1"
    for c, term in ((beta, "T"), (gamma, "T^2")):
        if c:
            mag = "" if abs(c) == 1 else f"{abs(c):g} "
            out += f" {'-' if c < 0 else '+'} {mag}{term}"
    return out


def nonlinear_1d(beta: float = -1.0, gamma: float = 0.3, name: str | None = None,
                 reference: str = "dolfinx") -> Problem:
    """Eq. (26) with ``k(T) = 1 + beta T + gamma T^2``; k must stay positive on [0, 1].

    The transient is judged against ``reference``: ``"dolfinx"`` (a fine DOLFINx P2 run,
    the default) or ``"mol"`` (the method of lines below).
    """
    beta, gamma = float(beta), float(gamma)
    Ts = np.linspace(0.0, 1.0, 1001)
    kmin = float(np.min(1.0 + beta * Ts + gamma * Ts**2))
    if not kmin > 0:
        raise ValueError(f"k(T) = 1 + {beta:g} T + {gamma:g} T^2 must be positive on [0, 1]; its minimum is {kmin:.4g}")

    def k(T: FloatArray) -> FloatArray:
        return 1.0 + beta * T + gamma * T**2

    def dk(T: FloatArray) -> FloatArray:
        return beta + 2.0 * gamma * T

    def steady(x: npt.ArrayLike) -> FloatArray:
        return steady_profile(np.asarray(x, dtype=float).reshape(1, -1)[0], beta, gamma)

    return Problem(
        name=name or f"nonlinear-1d(beta={beta:g},gamma={gamma:g})",
        domain=Box((0.0,), (1.0,)),
        material=Material(conductivity=k, heat_capacity=1.0, conductivity_derivative=dk),
        boundary={"left": Dirichlet(0.0), "right": Dirichlet(1.0)},
        initial=0.0,
        output_times=(0.01, 0.05, 0.1, 0.5, 2.0),
        exact=None,
        probes={"x=0.25": (0.25,), "x=0.5": (0.5,), "x=0.75": (0.75,)},
        lines={"x": ((0.0,), (1.0,))},
        reference=reference,
        info={
            "title": f"1D nonlinear conduction, k(T) = {_polynomial(beta, gamma)} (Jiang et al. 2011, case d)",
            "equation": "T_t = (k(T) T_x)_x on [0, 1]; T(x,0) = 0, T(0,t) = 0, T(1,t) = 1",
            "coefficients": {"beta": beta, "gamma": gamma},
            "kirchhoff": lambda T: kirchhoff(T, beta, gamma),
            "steady": steady,
            "k_min": kmin,
            "paper": "eq (26), Figs 6-7",
        },
    )


def _paper_case(letter: str) -> Callable[[], Problem]:
    beta, gamma = PAPER_COEFFICIENTS[letter]

    def factory() -> Problem:
        return nonlinear_1d(beta, gamma, name=f"nonlinear-1d-{letter}")

    factory.__doc__ = f"Case (d{letter}) of Fig. 7: beta = {beta:g}, gamma = {gamma:g}."
    factory.__name__ = f"nonlinear_1d_{letter}"
    return factory


nonlinear_1d_a = register_problem("nonlinear-1d-a")(_paper_case("a"))
nonlinear_1d_b = register_problem("nonlinear-1d-b")(_paper_case("b"))
nonlinear_1d_c = register_problem("nonlinear-1d-c")(_paper_case("c"))


# -- method-of-lines reference ------------------------------------------------------------
def mol_solve(
    problem: Problem, n: int = 2001, rtol: float = 1e-10, atol: float = 1e-12
) -> tuple[FloatArray, FloatArray, FloatArray]:
    r"""Conservative finite-volume method of lines for a 1D problem; returns ``(nodes, times, values)``.

    ``n`` equally spaced nodes; node i owns the cell between the face midpoints (half cells
    at the ends). The heat flux through the face between nodes i and i+1 is

    .. math:: G_{i+1/2} = \bar k_{i+1/2}\,\frac{T_{i+1}-T_i}{\Delta x},\qquad
              \bar k_{i+1/2} = \frac{F(T_{i+1}) - F(T_i)}{T_{i+1}-T_i}

    where the problem gives its Kirchhoff transform ``info["kirchhoff"]`` (F' = k; the face
    conductivity is then the exact mean of k over [T_i, T_{i+1}] and the discrete steady state
    is exact at the nodes), else :math:`\bar k = k((T_i+T_{i+1})/2)`. Then

    .. math:: \rho c\,V_i\,\dot T_i = G_{i+1/2} - G_{i-1/2} + V_i\,s_i,

    with the Neumann flux as the boundary G of a half cell and Dirichlet nodes eliminated.
    Integrated by ``solve_ivp`` (BDF, exact sparse tridiagonal Jacobian) and returned at
    ``problem.output_times``. Second order in :math:`\Delta x`.
    """
    if problem.dim != 1:
        raise ValueError(f"the MOL reference is 1D only; {problem.name!r} is {problem.dim}D")
    n = int(n)
    if n < 3:
        raise ValueError(f"the MOL reference needs n >= 3 nodes, got {n}")
    lo, hi = problem.domain.lower[0], problem.domain.upper[0]
    nodes = np.linspace(lo, hi, n)
    dx = (hi - lo) / (n - 1)
    X = nodes[None, :]
    mat = problem.material
    rho_c = mat.heat_capacity
    F = problem.info.get("kirchhoff")
    if F is None and mat.is_linear:
        kk = float(mat.conductivity)
        F = lambda T: kk * np.asarray(T, dtype=float)  # noqa: E731

    left, right = problem.condition("left"), problem.condition("right")
    fixed = np.zeros(n, dtype=bool)
    fixed[0] = isinstance(left, Dirichlet)
    fixed[-1] = isinstance(right, Dirichlet)
    free = np.flatnonzero(~fixed)
    V = np.full(n, dx)
    V[0] = V[-1] = dx / 2.0

    def full(t: float, U: FloatArray) -> FloatArray:
        T = np.empty(n)
        T[free] = U
        if fixed[0]:
            T[0] = left(X[:, :1], t)[0]
        if fixed[-1]:
            T[-1] = right(X[:, -1:], t)[0]
        return T

    def face_flux(T: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """G at the n-1 faces and its derivatives with respect to the left and right node."""
        Tl, Tr = T[:-1], T[1:]
        if F is not None:
            G = (F(Tr) - F(Tl)) / dx
            return G, -mat.k(Tl) / dx, mat.k(Tr) / dx
        m = 0.5 * (Tl + Tr)
        km, dkm = mat.k(m), mat.dk(m)
        G = km * (Tr - Tl) / dx
        return G, (0.5 * dkm * (Tr - Tl) - km) / dx, (0.5 * dkm * (Tr - Tl) + km) / dx

    def boundary_flux(t: float) -> tuple[float, float]:
        """k T_x at x = lo and x = hi from Neumann data (outward flux q = k dT/dn)."""
        gl = -float(left(X[:, :1], t)[0]) if isinstance(left, Neumann) else 0.0
        gr = float(right(X[:, -1:], t)[0]) if isinstance(right, Neumann) else 0.0
        return gl, gr

    source = problem.has_source

    def rhs(t: float, U: FloatArray) -> FloatArray:
        T = full(t, U)
        G, _, _ = face_flux(T)
        gl, gr = boundary_flux(t)
        net = np.concatenate((G, [gr])) - np.concatenate(([gl], G))  # G_{i+1/2} - G_{i-1/2}
        if source:
            net = net + V * problem.source_values(X, t)
        return (net / (rho_c * V))[free]

    def jac(t: float, U: FloatArray) -> sp.csc_matrix:
        T = full(t, U)
        _, dGl, dGr = face_flux(T)
        # d(net_i)/dT: net_i = G_{i+1/2} - G_{i-1/2}
        main = np.zeros(n)
        main[:-1] += dGl
        main[1:] -= dGr
        upper = dGr  # d net_i / d T_{i+1}
        lower = -dGl  # d net_{i+1} / d T_i
        J = sp.diags([lower, main, upper], [-1, 0, 1], shape=(n, n), format="csr")
        J = sp.diags(1.0 / (rho_c * V)) @ J
        return J[free][:, free].tocsc()

    times = np.asarray(problem.output_times, dtype=float)
    T0 = problem.initial_values(X)
    sol = solve_ivp(rhs, (0.0, times[-1]), T0[free], method="BDF", t_eval=times, jac=jac, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"MOL reference for {problem.name!r} failed: {sol.message}")
    values = np.stack([full(t, u) for t, u in zip(sol.t, sol.y.T)])
    return nodes, times, values


class MolReference:
    """A MOL solution as a field ``(x, t) -> T``: cubic spline in x at each output time.

    ``t = 0`` gives the initial data; other times must be output times of the problem.
    """

    def __init__(self, problem: Problem, nodes: FloatArray, times: FloatArray, values: FloatArray) -> None:
        self.problem = problem
        self.nodes = np.asarray(nodes, dtype=float)
        self.times = np.asarray(times, dtype=float)
        self.values = np.asarray(values, dtype=float)
        self._splines: dict[int, CubicSpline] = {}
        self.description = f"method-of-lines reference, {self.nodes.size} nodes, BDF (rtol 1e-10)"

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        x = np.asarray(x, dtype=float).reshape(1, -1)
        if t == 0:
            return self.problem.initial_values(x)
        hit = np.flatnonzero(np.isclose(self.times, t, rtol=1e-12, atol=0.0))
        if hit.size == 0:
            raise ValueError(f"the MOL reference has the output times {tuple(self.times)}, not t = {t!r}")
        i = int(hit[0])
        if i not in self._splines:
            self._splines[i] = CubicSpline(self.nodes, self.values[i])
        return self._splines[i](np.clip(x[0], self.nodes[0], self.nodes[-1]))


@register_reference("mol")
def mol_reference(problem: Problem, n: int = 2001, cache: bool = True) -> MolReference:
    """The reference field of a 1D problem by :func:`mol_solve` on ``n`` nodes.

    It goes through :func:`comparison.references.cached` as ``"mol"``: kept in memory and as
    ``.npz``, keyed by the problem's fingerprint (its material included) and ``n``;
    ``cache=False`` computes it afresh and keeps nothing.
    """
    return cached(
        "mol", str(MOL_VERSION), problem, {"n": int(n)},
        lambda: MolReference(problem, *mol_solve(problem, n)),
        to_arrays=lambda ref: {"nodes": ref.nodes, "times": ref.times, "values": ref.values},
        from_arrays=lambda data: MolReference(problem, data["nodes"], data["times"], data["values"]),
        use=cache,
    )
