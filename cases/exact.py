"""Exact solutions of the paper's linear problems: pure array functions.

Every function takes coordinates as arrays of any (broadcastable) shape and a scalar time,
and returns an array of the broadcast shape. Series are truncated from ``t`` so that the
neglected tail is below a stated bound; at small ``t``, where a Fourier series needs many
terms, the method of images (a rapidly converging erfc series) is used instead. The
formulas follow ``method-spec.md`` sections 4 and 5 (Jiang et al. 2011, eqs 21-25) and
Carslaw & Jaeger, *Conduction of Heat in Solids*, 2nd ed. (1959), sections 3.3-3.4.

All functions are written for the unit interval / unit square in scaled variables; the
problem modules scale lengths and diffusivity.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.special import erfc

FloatArray = npt.NDArray[np.float64]

#: Below this diffusion time ``alpha t / L**2`` the erfc (image) series is used, above it the
#: Fourier series; both are exact to the tolerances below, this only picks the cheaper one.
IMAGE_SERIES_BELOW = 0.02


# -- 1D building blocks ------------------------------------------------------------------
def _fourier_terms(tau: float, tol: float, step: int = 1, minimum: int = 1) -> int:
    r"""Smallest J with :math:`\sum_{j>J} \frac{2}{j\pi} e^{-j^2\pi^2\tau} < tol` (every ``step``-th j).

    The tail is bounded by its first term over ``1 - q`` with ``q = exp(-(2J+step) step pi^2 tau)``,
    the ratio bound of the next terms.
    """
    J = max(int(minimum), 1)
    while True:
        j = J + step
        q = math.exp(-(2 * j + step) * step * math.pi**2 * tau) if tau > 0 else 1.0
        bound = 2.0 / (j * math.pi) * math.exp(-(j**2) * math.pi**2 * tau) / max(1.0 - q, 1e-300)
        if bound < tol:
            return J
        J += step


def slab_step(xi: npt.ArrayLike, tau: float, tol: float = 1e-13) -> FloatArray:
    r"""Unit-step response of the slab: :math:`u_t = u_{\xi\xi}` on [0, 1], u(ξ,0) = 0, u(0) = 0, u(1) = 1.

    Fourier form (eq. 21 of Jiang et al. 2011 with :math:`T_0 = 0, T_L = 1`):

    .. math:: u = \xi + 2\sum_{j\ge1}\frac{(-1)^j}{j\pi}e^{-j^2\pi^2\tau}\sin j\pi\xi,

    and for :math:`\tau <` :data:`IMAGE_SERIES_BELOW` the image form (Carslaw & Jaeger 3.3)

    .. math:: u = \sum_{n\ge0}\Big[\operatorname{erfc}\frac{2n+1-\xi}{2\sqrt\tau}
              - \operatorname{erfc}\frac{2n+1+\xi}{2\sqrt\tau}\Big].

    Both are truncated for an absolute error below ``tol``. At ``tau <= 0`` it returns the
    initial data 0 (the boundary value 1 holds only for ``tau > 0``).
    """
    xi = np.asarray(xi, dtype=float)
    if tau <= 0:
        return np.zeros_like(xi)
    if tau < IMAGE_SERIES_BELOW:
        s = 2.0 * math.sqrt(tau)
        # term n is below erfc(n / sqrt(tau)); erfc(6) ~ 2e-17
        N = int(math.ceil(3.0 * s)) + 1
        n = np.arange(N + 1).reshape((-1,) + (1,) * xi.ndim)
        u = np.sum(erfc((2 * n + 1 - xi) / s) - erfc((2 * n + 1 + xi) / s), axis=0)
    else:
        J = _fourier_terms(tau, tol)
        j = np.arange(1, J + 1).reshape((-1,) + (1,) * xi.ndim)
        terms = (-1.0) ** j / (j * math.pi) * np.exp(-(j**2) * math.pi**2 * tau) * np.sin(j * math.pi * xi)
        u = xi + 2.0 * np.sum(terms, axis=0)
    return np.where(xi <= 0.0, 0.0, np.where(xi >= 1.0, 1.0, u))  # the boundary data, exactly


def slab(
    x: npt.ArrayLike, t: float, T0: float = 0.0, TL: float = 1.0, alpha: float = 1.0, L: float = 1.0
) -> FloatArray:
    r"""Slab of eq. (20)-(21): :math:`T_t = \alpha T_{xx}` on [0, L], T(x,0) = T(0,t) = T0, T(L,t) = TL.

    .. math:: T = T_0 + (T_L - T_0)\,u(x/L,\ \alpha t/L^2)

    with ``u`` the unit-step response :func:`slab_step`.
    """
    x = np.asarray(x, dtype=float)
    return T0 + (TL - T0) * slab_step(x / L, alpha * t / L**2)


def v_dirichlet(s: npt.ArrayLike, tau: float, tol: float = 1e-13) -> FloatArray:
    r"""Decay of unit initial data between two cold ends: :math:`v_\tau = v_{ss}`, v(s,0) = 1, v(0) = v(1) = 0.

    Fourier form (spec 5.2): :math:`v_D = \sum_{n\ \mathrm{odd}}\frac{4}{n\pi}\sin(n\pi s)e^{-n^2\pi^2\tau}`;
    for small ``tau`` the image form (Carslaw & Jaeger 3.3, slab with both faces at 1)

    .. math:: v_D = 1 - \sum_{n\ge0}(-1)^n\Big[\operatorname{erfc}\frac{n+s}{2\sqrt\tau}
              + \operatorname{erfc}\frac{n+1-s}{2\sqrt\tau}\Big].

    Returns 1 (the initial data) at ``tau <= 0``.
    """
    s = np.asarray(s, dtype=float)
    if tau <= 0:
        return np.ones_like(s)
    if tau < IMAGE_SERIES_BELOW:
        w = 2.0 * math.sqrt(tau)
        N = int(math.ceil(6.0 * w)) + 2  # term n is below erfc(n / w), erfc(6) ~ 2e-17
        n = np.arange(N + 1).reshape((-1,) + (1,) * s.ndim)
        sign = (-1.0) ** n
        v = 1.0 - np.sum(sign * (erfc((n + s) / w) + erfc((n + 1 - s) / w)), axis=0)
    else:
        # odd terms: the factor 4/(n pi) is twice the 2/(j pi) of _fourier_terms
        J = _fourier_terms(tau, tol / 2.0, step=2)
        n = np.arange(1, J + 1, 2).reshape((-1,) + (1,) * s.ndim)
        v = np.sum(4.0 / (n * math.pi) * np.sin(n * math.pi * s) * np.exp(-(n**2) * math.pi**2 * tau), axis=0)
    return np.where((s <= 0.0) | (s >= 1.0), 0.0, v)  # the boundary data, exactly


def v_neumann(s: npt.ArrayLike, tau: float, tol: float = 1e-13) -> FloatArray:
    r"""Decay of unit initial data, cold at s = 0, insulated at s = 1 (spec 5.2).

    .. math:: v_N = \sum_{k\ge0}\frac{2}{\mu_k}\sin(\mu_k s)e^{-\mu_k^2\tau},\quad\mu_k=(k+\tfrac12)\pi .

    By symmetry about s = 1 this is the two-cold-ends decay on [0, 2]:
    :math:`v_N(s,\tau) = v_D(s/2,\ \tau/4)`.
    """
    return v_dirichlet(np.asarray(s, dtype=float) / 2.0, tau / 4.0, tol)


# -- plate (eq 25 and spec 5.3-5.4) ---------------------------------------------------------
def plate_theta(x: npt.ArrayLike, y: npt.ArrayLike, tol: float = 1e-11, max_terms: int = 1 << 17) -> FloatArray:
    r"""Steady unit-square temperature with 1 on the top side y = 1 and 0 on the others (eq. 25).

    .. math:: \theta = \sum_{n\ \mathrm{odd}}\frac{4}{n\pi}\sin n\pi x\,\frac{\sinh n\pi y}{\sinh n\pi},
              \qquad \frac{\sinh n\pi y}{\sinh n\pi} = e^{n\pi(y-1)}\frac{1-e^{-2n\pi y}}{1-e^{-2n\pi}}

    (the right-hand form cannot overflow). The number of odd terms is chosen per point from
    its distance ``d = 1 - y`` to the top, for the tail bound
    :math:`\frac{4}{N\pi}e^{-N\pi d}/(1-e^{-2\pi d}) <` ``tol``, at least 8 and at most
    ``max_terms`` (points closer than about ``30 / (2 pi max_terms)`` to the top lose accuracy).
    Points are grouped by the term count they need, so the cost follows the points.
    On the top side (``y >= 1``) the value is the boundary data 1, on the other sides 0.
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    shape = x.shape
    x, y = x.ravel(), y.ravel()
    out = np.zeros(x.size)
    top = y >= 1.0 - 1e-14
    side = (x <= 0.0) | (x >= 1.0) | (y <= 0.0)
    out[top & ~side] = 1.0
    inner = np.flatnonzero(~top & ~side)
    if inner.size:
        d = 1.0 - y[inner]
        # N pi d >= log(4 / (pi tol (1 - exp(-2 pi d)))), ignoring the helpful 1/N factor
        need = np.log(4.0 / (math.pi * tol * -np.expm1(-2.0 * math.pi * d))) / (math.pi * d)
        K = np.clip(np.ceil((need + 1.0) / 2.0), 8, max_terms)  # odd terms n = 1, 3, ..., 2K-1
        bins = 2 ** np.ceil(np.log2(K)).astype(int)
        for kb in np.unique(bins):
            idx = inner[bins == kb]
            n = 2.0 * np.arange(int(kb)) + 1.0
            chunk = max(1, (1 << 22) // int(kb))
            for start in range(0, idx.size, chunk):
                i = idx[start : start + chunk]
                a = np.outer(y[i] - 1.0, n * math.pi)  # n pi (y - 1) <= 0
                ratio = np.exp(a) * -np.expm1(-2.0 * math.pi * np.outer(y[i], n)) / -np.expm1(-2.0 * math.pi * n)
                out[i] = (np.sin(math.pi * np.outer(x[i], n)) * ratio) @ (4.0 / (n * math.pi))
    return out.reshape(shape)


def plate_transient_coefficients(M: int, T_side: float = 100.0, T_top: float = 500.0) -> FloatArray:
    r"""Coefficients :math:`c_{mn}`, m, n = 1..M, of the plate's decaying part (spec 5.4).

    With initial data 0, :math:`T = T_s + (T_t - T_s)\theta + u` and u starts at
    :math:`-T_s - (T_t-T_s)\theta`:

    .. math:: c_{mn} = -T_s\frac{16\,[m,n\ \mathrm{odd}]}{mn\pi^2}
              - (T_t-T_s)\frac{8\,[m\ \mathrm{odd}](-1)^{n+1}n}{m\pi^2(m^2+n^2)} .
    """
    m = np.arange(1, M + 1, dtype=float)[:, None]
    n = np.arange(1, M + 1, dtype=float)[None, :]
    m_odd = (m % 2 == 1).astype(float)
    n_odd = (n % 2 == 1).astype(float)
    c_side = -T_side * 16.0 * m_odd * n_odd / (m * n * math.pi**2)
    c_top = -(T_top - T_side) * 8.0 * m_odd * (-1.0) ** (n + 1) * n / (m * math.pi**2 * (m**2 + n**2))
    return c_side + c_top


def plate_transient_terms(tau: float, exponent: float = 40.0) -> int:
    r"""Modes per axis M for the double series at ``tau``: :math:`\pi^2 M^2\tau \ge` ``exponent``.

    The neglected modes then carry a factor below :math:`e^{-40}\approx 4\cdot10^{-18}` (spec 5.4
    asks for :math:`\gtrsim 30`).
    """
    if tau <= 0:
        raise ValueError(f"the plate series needs t > 0, got {tau}")
    return max(2, int(math.ceil(math.sqrt(exponent / (math.pi**2 * tau)))))


def plate_decay(
    x: npt.ArrayLike, y: npt.ArrayLike, tau: float, T_side: float = 100.0, T_top: float = 500.0
) -> FloatArray:
    r"""The decaying part :math:`u = \sum_{m,n\le M} c_{mn}\sin m\pi x\,\sin n\pi y\,e^{-\pi^2(m^2+n^2)\tau}`.

    Evaluated as ``sum((X @ C) * Y, axis=1)`` with ``X[p, m] = sin(m pi x_p) exp(-m^2 pi^2 tau)``,
    so the cost is O(points M^2) with M from :func:`plate_transient_terms`.
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    shape = x.shape
    x, y = x.ravel(), y.ravel()
    M = plate_transient_terms(tau)
    C = plate_transient_coefficients(M, T_side, T_top)
    k = np.arange(1, M + 1, dtype=float)
    decay = np.exp(-(k**2) * math.pi**2 * tau)
    out = np.empty(x.size)
    chunk = max(1, (1 << 22) // M)
    for start in range(0, x.size, chunk):
        sl = slice(start, start + chunk)
        X = np.sin(math.pi * np.outer(x[sl], k)) * decay
        Y = np.sin(math.pi * np.outer(y[sl], k)) * decay
        out[sl] = np.einsum("pm,pm->p", X @ C, Y)
    return out.reshape(shape)


# -- separable decay modes ----------------------------------------------------------------
def sine_mode(x: FloatArray, t: float, lower: tuple[float, ...], lengths: tuple[float, ...],
              modes: tuple[int, ...], alpha: float = 1.0) -> FloatArray:
    r"""A decaying eigenmode of the box with zero Dirichlet data on every side.

    .. math:: T = e^{-\alpha\pi^2\sum_i (m_i/L_i)^2 t}\prod_i\sin\frac{m_i\pi(x_i-a_i)}{L_i}

    ``x`` has shape ``(dim, n)``.
    """
    x = np.asarray(x, dtype=float)
    rate = alpha * math.pi**2 * sum((m / L) ** 2 for m, L in zip(modes, lengths))
    prod = np.ones(x.shape[1:])
    for xi, a, L, m in zip(x, lower, lengths, modes):
        prod = prod * np.sin(m * math.pi * (xi - a) / L)
    return math.exp(-rate * t) * prod
