"""Smoothing kernels: value, first and second radial derivative.

Every kernel is a radial function of :math:`q = r/h` with compact support :math:`\\kappa h`,

.. math::  W(r, h) = \\frac{\\sigma_d}{h^d}\\,w(q),\\qquad
           \\frac{\\partial W}{\\partial r} = \\frac{\\sigma_d}{h^{d+1}}\\,w'(q),\\qquad
           \\frac{\\partial^2 W}{\\partial r^2} = \\frac{\\sigma_d}{h^{d+2}}\\,w''(q),

normalised so that :math:`\\int_{\\mathbb R^d} W\\,dV = 1` in ``d = 1, 2, 3`` dimensions.
The functions are pure and vectorised: ``r`` and ``h`` broadcast against each other
(``h`` is per pair for irregular particle sets, :math:`h_{ij}`).

Kernels (Liu & Liu, *Smoothed Particle Hydrodynamics*, 2003, ch. 3):

* ``cubic``   Monaghan & Lattanzio (1985) cubic B-spline, support 2h (the default, spec 2.1).
* ``quintic`` Morris (1996) quintic spline, support 3h.
* ``wendland`` Wendland C2 (1995), support 2h (Dehnen & Aly 2012 normalisation).
* ``gaussian`` Gaussian ``exp(-q^2)`` truncated at 3h and renormalised over its support.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Shape = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class Kernel:
    """A radial kernel ``W(r, h)``.

    Parameters
    ----------
    name
        Registry name (``"cubic"``, ...).
    support
        Support radius in units of ``h`` (``kappa``: ``W = 0`` for ``r >= kappa h``).
    sigma
        Normalisation constants ``(sigma_1, sigma_2, sigma_3)``.
    w, dw, d2w
        The shape ``w(q)`` and its first and second derivatives in ``q``.
    """

    name: str
    support: float
    sigma: tuple[float, float, float]
    w: Shape
    dw: Shape
    d2w: Shape

    def _norm(self, h: npt.ArrayLike, dim: int, power: int) -> FloatArray:
        if dim not in (1, 2, 3):
            raise ValueError(f"kernel dimension must be 1, 2 or 3, got {dim!r}")
        inv = 1.0 / np.asarray(h, dtype=float)
        out = self.sigma[dim - 1] * inv
        for _ in range(dim + power - 1):  # repeated products: much faster than a float power
            out = out * inv
        return out

    def value(self, r: npt.ArrayLike, h: npt.ArrayLike, dim: int) -> FloatArray:
        """:math:`W(r, h) = \\sigma_d h^{-d} w(r/h)`."""
        q = np.asarray(r, dtype=float) / h
        return self._norm(h, dim, 0) * self.w(q)

    def dr(self, r: npt.ArrayLike, h: npt.ArrayLike, dim: int) -> FloatArray:
        """:math:`\\partial W/\\partial r = \\sigma_d h^{-d-1} w'(r/h)` (``<= 0``)."""
        q = np.asarray(r, dtype=float) / h
        return self._norm(h, dim, 1) * self.dw(q)

    def dr2(self, r: npt.ArrayLike, h: npt.ArrayLike, dim: int) -> FloatArray:
        """:math:`\\partial^2 W/\\partial r^2 = \\sigma_d h^{-d-2} w''(r/h)`."""
        q = np.asarray(r, dtype=float) / h
        return self._norm(h, dim, 2) * self.d2w(q)

    def dr_over_r(self, r: npt.ArrayLike, h: npt.ArrayLike, dim: int) -> FloatArray:
        """:math:`W'(r)/r`, with its limit :math:`W''(0)` at ``r = 0`` (all kernels here
        have :math:`w'(0) = 0`). The gradient is :math:`\\nabla_i W_{ij} = (W'/r)\\,\\mathbf x_{ij}`."""
        r = np.asarray(r, dtype=float)
        zero = r == 0.0
        if not zero.any():
            return self.dr(r, h, dim) / r
        h = np.broadcast_to(np.asarray(h, dtype=float), r.shape)
        out = np.empty(r.shape)
        out[~zero] = self.dr(r[~zero], h[~zero], dim) / r[~zero]
        out[zero] = self.dr2(np.zeros(int(zero.sum())), h[zero], dim)
        return out


# -- cubic B-spline (Monaghan & Lattanzio 1985), spec 2.1 ---------------------------------
# On [0, 2): w = (2-q)_+^3 / 4 - (1-q)_+^3, the same piecewise polynomial without branches.
def _cubic_w(q: FloatArray) -> FloatArray:
    a, b = np.maximum(2.0 - q, 0.0), np.maximum(1.0 - q, 0.0)
    return 0.25 * a**3 - b**3


def _cubic_dw(q: FloatArray) -> FloatArray:
    a, b = np.maximum(2.0 - q, 0.0), np.maximum(1.0 - q, 0.0)
    return -0.75 * a * a + 3.0 * b * b


def _cubic_d2w(q: FloatArray) -> FloatArray:
    a, b = np.maximum(2.0 - q, 0.0), np.maximum(1.0 - q, 0.0)
    return 1.5 * a - 6.0 * b


# -- quintic spline (Morris 1996) -----------------------------------------------------------
def _p(q: FloatArray, a: float, k: int) -> FloatArray:
    return np.where(q < a, (a - q) ** k, 0.0)


def _quintic_w(q: FloatArray) -> FloatArray:
    return _p(q, 3.0, 5) - 6.0 * _p(q, 2.0, 5) + 15.0 * _p(q, 1.0, 5)


def _quintic_dw(q: FloatArray) -> FloatArray:
    return -5.0 * (_p(q, 3.0, 4) - 6.0 * _p(q, 2.0, 4) + 15.0 * _p(q, 1.0, 4))


def _quintic_d2w(q: FloatArray) -> FloatArray:
    return 20.0 * (_p(q, 3.0, 3) - 6.0 * _p(q, 2.0, 3) + 15.0 * _p(q, 1.0, 3))


# -- Wendland C2, support 2h: w = (1 - q/2)^4 (2q + 1) in 2D/3D, (1 - q/2)^3 (1.5 q + 1) in 1D --
# The 1D kernel is a different polynomial, so the shape functions are per dimension; the
# class keeps one shape, and :func:`get_kernel` picks the 1D variant for dim = 1.
def _wendland_w(q: FloatArray) -> FloatArray:
    s = np.clip(1.0 - 0.5 * q, 0.0, None)
    return s**4 * (2.0 * q + 1.0)


def _wendland_dw(q: FloatArray) -> FloatArray:
    s = np.clip(1.0 - 0.5 * q, 0.0, None)
    return -5.0 * q * s**3


def _wendland_d2w(q: FloatArray) -> FloatArray:
    s = np.clip(1.0 - 0.5 * q, 0.0, None)
    return -5.0 * s**3 + 7.5 * q * s**2


def _wendland1_w(q: FloatArray) -> FloatArray:
    s = np.clip(1.0 - 0.5 * q, 0.0, None)
    return s**3 * (1.5 * q + 1.0)


def _wendland1_dw(q: FloatArray) -> FloatArray:
    s = np.clip(1.0 - 0.5 * q, 0.0, None)
    return -3.0 * q * s**2


def _wendland1_d2w(q: FloatArray) -> FloatArray:
    s = np.clip(1.0 - 0.5 * q, 0.0, None)
    return -3.0 * s**2 + 3.0 * q * s


# -- Gaussian exp(-q^2), truncated at q = 3 and renormalised over the support ----------------
_GAUSS_R = 3.0


def _gauss_w(q: FloatArray) -> FloatArray:
    return np.where(q < _GAUSS_R, np.exp(-(q**2)), 0.0)


def _gauss_dw(q: FloatArray) -> FloatArray:
    return np.where(q < _GAUSS_R, -2.0 * q * np.exp(-(q**2)), 0.0)


def _gauss_d2w(q: FloatArray) -> FloatArray:
    return np.where(q < _GAUSS_R, (4.0 * q**2 - 2.0) * np.exp(-(q**2)), 0.0)


def _gauss_sigma(R: float) -> tuple[float, float, float]:
    """``1 / int w dV`` over the ball of radius R, per dimension."""
    m1 = math.sqrt(math.pi) * math.erf(R)
    m2 = math.pi * (1.0 - math.exp(-(R**2)))
    m3 = 4.0 * math.pi * (math.sqrt(math.pi) / 4.0 * math.erf(R) - 0.5 * R * math.exp(-(R**2)))
    return (1.0 / m1, 1.0 / m2, 1.0 / m3)


CUBIC = Kernel("cubic", 2.0, (2.0 / 3.0, 10.0 / (7.0 * math.pi), 1.0 / math.pi), _cubic_w, _cubic_dw, _cubic_d2w)
QUINTIC = Kernel(
    "quintic", 3.0, (1.0 / 120.0, 7.0 / (478.0 * math.pi), 1.0 / (120.0 * math.pi)), _quintic_w, _quintic_dw, _quintic_d2w
)
WENDLAND = Kernel(
    "wendland", 2.0, (math.nan, 7.0 / (4.0 * math.pi), 21.0 / (16.0 * math.pi)), _wendland_w, _wendland_dw, _wendland_d2w
)
WENDLAND_1D = Kernel("wendland", 2.0, (5.0 / 8.0, math.nan, math.nan), _wendland1_w, _wendland1_dw, _wendland1_d2w)
GAUSSIAN = Kernel("gaussian", _GAUSS_R, _gauss_sigma(_GAUSS_R), _gauss_w, _gauss_dw, _gauss_d2w)

KERNELS: tuple[str, ...] = ("cubic", "quintic", "wendland", "gaussian")


def get_kernel(name: str, dim: int) -> Kernel:
    """The kernel called ``name`` for ``dim`` space dimensions.

    Raises
    ------
    ValueError
        For an unknown name, listing the known ones.
    """
    if dim not in (1, 2, 3):
        raise ValueError(f"kernel dimension must be 1, 2 or 3, got {dim!r}")
    table = {"cubic": CUBIC, "quintic": QUINTIC, "gaussian": GAUSSIAN,
             "wendland": WENDLAND_1D if dim == 1 else WENDLAND}
    if name not in table:
        raise ValueError(f"unknown kernel {name!r}; kernels are {', '.join(KERNELS)}")
    return table[name]
