"""Problems with convection, layers and curved domains, each with its exact solution.

- ``convection-slab-1d``: a plate cooling by convection, insulated mid-plane at x = 0,
  ``-k T_x = h (T - T_inf)`` at x = L; the series in the roots of ``lambda tan lambda = Bi``
  (Carslaw & Jaeger 1959, sec. 3.11; Incropera, eq. 5.39).
- ``composite-slab-1d``: two layers of different conductivity and capacity between two
  fixed temperatures, initially at the lower one; the steady two-slope profile plus the
  eigenfunction series of the composite medium (Mikhailov & Ozisik 1984, ch. 4;
  Hickson, Barry, Mercer 2009), with T and k T_x continuous at the interface.
- ``disk-2d``: the first radial mode of the unit disk, ``J0(j01 r) exp(-j01^2 alpha t)``, T = 0 on the rim.
- ``annulus-2d``: the steady logarithmic profile between a hot inner wall and an outer wall
  cooled by convection; the problem starts from it and must stay there.
- ``manufactured-3d``: a smooth manufactured solution on the unit cube with one convective
  side, k(x) and the rest Dirichlet (:func:`comparison.manufactured`).
- ``lshape-2d``: the L-shape heated along two edges; the re-entrant corner's ``r^(2/3)``
  singularity; a fine fem-skfem P2 run as the reference.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import optimize, special

from comparison import (
    Annulus,
    Box,
    Convection,
    Dirichlet,
    Disk,
    Material,
    Polygon,
    Problem,
    manufactured,
    register_problem,
)

#: Terms of the series: enough for 1e-12 from the earliest output time on (checked in the tests).
TERMS = 200


# -- convection-slab-1d ---------------------------------------------------------------------------
@functools.cache
def biot_roots(bi: float, terms: int = TERMS) -> np.ndarray:
    """The first ``terms`` positive roots of ``lambda tan(lambda) = Bi``, one in each ((n-1) pi, (n - 1/2) pi)."""
    f = lambda lam: lam * math.sin(lam) - bi * math.cos(lam)  # noqa: E731  (tan form without its poles)
    return np.array([optimize.brentq(f, (n - 1) * math.pi + 1e-12, (n - 0.5) * math.pi) for n in range(1, terms + 1)])


def convection_slab_T(x: np.ndarray, t: float, L: float, alpha: float, bi: float, T0: float, T_inf: float) -> np.ndarray:
    """``(T - T_inf)/(T0 - T_inf) = sum C_n exp(-lambda_n^2 Fo) cos(lambda_n x/L)``,
    ``C_n = 4 sin(lambda_n) / (2 lambda_n + sin(2 lambda_n))``, ``Fo = alpha t / L^2``."""
    lam = biot_roots(float(bi))
    C = 4 * np.sin(lam) / (2 * lam + np.sin(2 * lam))
    theta = (C[:, None] * np.exp(-lam[:, None] ** 2 * alpha * t / L**2) * np.cos(lam[:, None] * x[None, :] / L)).sum(0)
    return T_inf + (T0 - T_inf) * theta


@register_problem("convection-slab-1d")
def convection_slab(L: float = 1.0, k: float = 1.0, rho_c: float = 1.0, h: float = 2.0, T0: float = 1.0,
                    T_inf: float = 0.0) -> Problem:
    """A slab ``[0, L]`` at ``T0`` cooling through ``x = L`` into ``T_inf`` (Bi = h L / k), insulated at 0."""
    alpha, bi = k / rho_c, h * L / k
    t_unit = L**2 / alpha
    return Problem(
        name="convection-slab-1d", domain=Box((0.0,), (L,)), material=Material(k, rho_c),
        boundary={"right": Convection(h, T_inf)}, initial=T0,
        output_times=tuple(f * t_unit for f in (0.02, 0.05, 0.1, 0.5)),
        exact=lambda x, t: convection_slab_T(np.asarray(x, float)[0], t, L, alpha, bi, T0, T_inf),
        probes={"x=0": (0.0,), "x=L": (L,)}, lines={"x": ((0.0,), (L,))},
        info={"title": f"1D slab cooling by convection (Bi = {bi:g}), insulated at x = 0",
              "boundary_kinds": {"left": "neumann (insulated)", "right": "convection"}},
    )


# -- composite-slab-1d ---------------------------------------------------------------------------
@functools.cache
def _composite_modes(a: float, k1: float, k2: float, c1: float, c2: float, terms: int) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues ``lambda`` of the two-layer slab with u = 0 at 0 and 1, and the ratio ``B``:
    ``X = sin(w1 x)`` in layer 1, ``B sin(w2 (1 - x))`` in layer 2, ``w_i = lambda sqrt(c_i / k_i)``;
    continuity of X and of k X' at ``a`` gives
    ``k1 w1 cos(w1 a) sin(w2 b) + k2 w2 sin(w1 a) cos(w2 b) = 0``, ``b = 1 - a``."""
    b = 1.0 - a
    s1, s2 = math.sqrt(c1 / k1), math.sqrt(c2 / k2)

    def f(lam: float) -> float:
        w1, w2 = lam * s1, lam * s2
        return k1 * w1 * math.cos(w1 * a) * math.sin(w2 * b) + k2 * w2 * math.sin(w1 * a) * math.cos(w2 * b)

    step = math.pi / (8 * max(s1 * a, s2 * b))  # far below the spacing of the roots
    roots, lo = [], 1e-9
    while len(roots) < terms:
        hi = lo + step
        if f(lo) * f(hi) < 0:
            roots.append(optimize.brentq(f, lo, hi, xtol=1e-14))
        lo = hi
    lam = np.array(roots)
    B = np.array([math.sin(r * s1 * a) / math.sin(r * s2 * b) if abs(math.sin(r * s2 * b)) > 1e-12 else
                  -k1 * s1 * math.cos(r * s1 * a) / (k2 * s2 * math.cos(r * s2 * b)) for r in lam])
    return lam, B


def composite_slab_T(x: np.ndarray, t: float, a: float, k1: float, k2: float, c1: float, c2: float,
                     T_left: float, T_right: float, terms: int = 120) -> np.ndarray:
    """The two-layer slab from ``T = T_left`` everywhere, with ``T(0) = T_left``, ``T(1) = T_right``:
    the steady profile (slopes in the ratio ``k2 : k1``) plus ``sum c_n exp(-lambda_n^2 t) X_n(x)``,
    ``c_n`` from the orthogonality of ``X_n`` under the weight ``rho c``."""
    lam, B = _composite_modes(a, k1, k2, c1, c2, terms)
    s1, s2, b = math.sqrt(c1 / k1), math.sqrt(c2 / k2), 1.0 - a
    q = (T_right - T_left) / (a / k1 + b / k2)  # the steady flux through both layers
    steady = lambda x: np.where(x <= a, T_left + q * x / k1, T_right - q * (1 - x) / k2)  # noqa: E731
    coeffs = _composite_coefficients(a, k1, k2, c1, c2, T_left, T_right, terms)
    X = np.where(x[None, :] <= a, np.sin(lam[:, None] * s1 * x[None, :]),
                 B[:, None] * np.sin(lam[:, None] * s2 * (1 - x[None, :])))
    return steady(x) + (coeffs[:, None] * np.exp(-lam[:, None] ** 2 * t) * X).sum(0)


@functools.cache
def _composite_coefficients(a: float, k1: float, k2: float, c1: float, c2: float, T_left: float, T_right: float,
                            terms: int, nodes: int = 600) -> np.ndarray:
    """``c_n = (rho c u0, X_n) / (rho c X_n, X_n)`` by Gauss-Legendre in each layer (``nodes`` points:
    exact to round-off for the ~40 oscillations of the last mode kept)."""
    lam, B = _composite_modes(a, k1, k2, c1, c2, terms)
    s1, s2, b = math.sqrt(c1 / k1), math.sqrt(c2 / k2), 1.0 - a
    q = (T_right - T_left) / (a / k1 + b / k2)
    g, w = np.polynomial.legendre.leggauss(nodes)
    x1, w1 = a * (g + 1) / 2, w * a / 2
    x2, w2 = a + b * (g + 1) / 2, w * b / 2
    X1 = np.sin(lam[:, None] * s1 * x1[None, :])
    X2 = B[:, None] * np.sin(lam[:, None] * s2 * (1 - x2[None, :]))
    u1 = -q * x1 / k1  # the initial T_left minus the steady profile
    u2 = T_left - T_right + q * (1 - x2) / k2
    num = c1 * (X1 * u1) @ w1 + c2 * (X2 * u2) @ w2
    den = c1 * X1**2 @ w1 + c2 * X2**2 @ w2
    return num / den


@register_problem("composite-slab-1d")
def composite_slab(a: float = 0.5, k1: float = 1.0, k2: float = 4.0, c1: float = 1.0, c2: float = 2.0,
                   T_left: float = 0.0, T_right: float = 1.0) -> Problem:
    """Two layers on [0, 1] (interface at ``a``: ``k1, rho c1`` left, ``k2, rho c2`` right)."""
    left, right = Material(k1, c1), Material(k2, c2)
    return Problem(
        name="composite-slab-1d", domain=Box((0.0,), (1.0,)), material=left,
        boundary={"left": Dirichlet(T_left), "right": Dirichlet(T_right)}, initial=T_left,
        output_times=(0.02, 0.05, 0.1, 0.5),
        exact=lambda x, t: composite_slab_T(np.asarray(x, float)[0], t, a, k1, k2, c1, c2, T_left, T_right),
        probes={"interface": (a,)}, lines={"x": ((0.0,), (1.0,))},
        regions={"right layer": (lambda x: x[0] > a, right)},
        info={"title": f"two-layer slab, k = {k1:g} | {k2:g}, rho c = {c1:g} | {c2:g}, interface at x = {a:g}",
              "boundary_kinds": {"left": "dirichlet", "right": "dirichlet"}},
    )


# -- curved domains ------------------------------------------------------------------------------
J01 = float(special.jn_zeros(0, 1)[0])


@register_problem("disk-2d")
def disk_2d(radius: float = 1.0, alpha: float = 1.0) -> Problem:
    """``T = J0(j01 r / R) exp(-alpha j01^2 t / R^2)`` on the disk, T = 0 on its rim."""
    R = float(radius)

    def mode(x: np.ndarray, t: float) -> np.ndarray:
        r = np.hypot(*np.asarray(x, float)[:2])
        return special.j0(J01 * r / R) * math.exp(-alpha * J01**2 * t / R**2)

    t_unit = R**2 / (alpha * J01**2)
    return Problem(
        name="disk-2d", domain=Disk((0.0, 0.0), R), material=Material(alpha, 1.0),
        boundary={"boundary": Dirichlet(0.0)}, initial=lambda x, t: mode(x, 0.0),
        output_times=tuple(f * t_unit for f in (0.1, 0.5, 1.0)), exact=mode,
        probes={"center": (0.0, 0.0), "r=R/2": (R / 2, 0.0)}, lines={"y=0": ((-R, 0.0), (R, 0.0))},
        info={"title": "first radial mode of the disk (a Bessel function), T = 0 on the rim",
              "boundary_kinds": {"boundary": "dirichlet"}},
    )


@register_problem("annulus-2d")
def annulus_2d(inner: float = 0.5, outer: float = 1.0, k: float = 1.0, h: float = 2.0, T_inner: float = 1.0,
               T_inf: float = 0.0) -> Problem:
    """The steady ``T = A + B ln r`` with ``T(inner) = T_inner`` and ``-k T_r = h (T - T_inf)`` at ``outer``."""
    B = -h * (T_inner - T_inf) / (k / outer + h * math.log(outer / inner))
    A = T_inner - B * math.log(inner)
    steady = lambda x, t: A + B * np.log(np.hypot(*np.asarray(x, float)[:2]))  # noqa: E731
    mid = 0.5 * (inner + outer)
    return Problem(
        name="annulus-2d", domain=Annulus((0.0, 0.0), inner, outer), material=Material(k, 1.0),
        boundary={"inner": Dirichlet(T_inner), "outer": Convection(h, T_inf)}, initial=steady,
        output_times=(0.05, 0.2), exact=steady,
        probes={"r=mid": (mid, 0.0), "r=outer": (outer, 0.0)}, lines={"y=0": ((inner, 0.0), (outer, 0.0))},
        info={"title": "steady logarithmic profile in an annulus, hot inner wall, convective outer wall",
              "boundary_kinds": {"inner": "dirichlet", "outer": "convection"}},
    )


@register_problem("manufactured-3d")
def manufactured_3d() -> Problem:
    """``T = exp(-t) sin(pi x/2) cos(y) (1 + z)`` on the unit cube with k = 1 + x, convection on top."""
    kinds = {s: "dirichlet" for s in Box((0, 0, 0), (1, 1, 1)).sides}
    kinds["top"] = ("convection", {"h": 3.0})
    kinds["front"] = "neumann"
    return manufactured("exp(-t) * sin(pi*x/2) * cos(y) * (1 + z)", Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), kinds,
                        k="1 + x", name="manufactured-3d", output_times=(0.05, 0.1))



@register_problem("lshape-2d")
def lshape_2d() -> Problem:
    """The L-shape ``[0, 1]^2`` minus ``[0.5, 1]^2`` from T = 0, heated to T = 1 along its two long
    outer edges (x = 0 and y = 0), the rest insulated: the re-entrant corner at (0.5, 0.5) makes
    the gradient singular, ``T ~ r^(2/3)``, so no method reaches its smooth order there. No closed
    form: a fine fem-skfem P2 run is the reference."""
    domain = Polygon([(0.0, 0.0), (1.0, 0.0), (1.0, 0.5), (0.5, 0.5), (0.5, 1.0), (0.0, 1.0)])
    return Problem(
        name="lshape-2d", domain=domain, material=Material(1.0, 1.0),
        boundary={"edge0": Dirichlet(1.0), "edge5": Dirichlet(1.0)}, initial=0.0, output_times=(0.05, 0.2),
        reference="skfem", probes={"corner": (0.5, 0.5), "inner": (0.25, 0.25)},
        lines={"diagonal": ((0.0, 0.0), (0.5, 0.5))},
        # T - T_corner ~ r^(2/3) sin(2 theta / 3): max-norm errors fall as h^(2/3) on uniform meshes
        info={"title": "L-shape heated along two edges: a re-entrant corner singularity (r^(2/3))", "max_order": 2 / 3},
    )
