"""Particle sets on a :class:`~comparison.problem.Box`: positions, volumes, local spacings.

Two distributions (spec 4.1):

* ``regular``: the tensor grid of ``box.grid_shape(N)`` points, spacing ``dx``.
* ``irregular``: the grid perturbed per coordinate,
  :math:`x_i = (i + \\gamma(\\xi_i - \\tfrac12))\\,\\Delta x`, :math:`\\xi_i \\sim U[0, 1)`
  i.i.d. from ``numpy.random.default_rng(seed)``, so the largest shift is
  :math:`\\gamma\\Delta x/2`. A particle on a side keeps its normal coordinate (it is only
  moved tangentially, along the side), so corners do not move at all; in 1D the particle
  at the middle of the interval (``x = 0.5`` on the unit interval) is kept fixed when it
  exists, so the error there is read without interpolation.

The local spacing :math:`d_i` is the mean over the axes of
:math:`(x_{i+1} - x_{i-1})/2` along the lattice line through the particle (the one-sided
gap at the ends, spec 2.1 [A]); for the regular set it is ``dx`` everywhere.
The volume is :math:`V_i = \\Delta x^d` for every particle by default (spec 2.1 [A]), or
with ``volume="local"`` the product over the axes of the local spacings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from comparison.problem import Box

FloatArray = npt.NDArray[np.float64]

DISTRIBUTIONS: tuple[str, ...] = ("regular", "irregular")
VOLUMES: tuple[str, ...] = ("uniform", "local")


@dataclass(frozen=True, eq=False)
class ParticleSet:
    """Fixed particles of a box.

    Attributes
    ----------
    x
        Positions, shape ``(dim, n)``.
    volume
        Particle volumes :math:`V_i = m_i/\\rho_i`, shape ``(n,)``.
    spacing
        Local spacings :math:`d_i`, shape ``(n,)``.
    dx
        The nominal (grid) spacing.
    shape
        Lattice shape (particles per axis); particle ``k`` is lattice point
        ``np.unravel_index(k, shape)``.
    """

    x: FloatArray
    volume: FloatArray
    spacing: FloatArray
    dx: float
    shape: tuple[int, ...]

    @property
    def dim(self) -> int:
        """Number of space dimensions."""
        return self.x.shape[0]

    @property
    def n(self) -> int:
        """Number of particles."""
        return self.x.shape[1]


def _lattice_spacings(coords: list[FloatArray]) -> list[FloatArray]:
    """Per axis ``a``: :math:`(x_{i+1} - x_{i-1})/2` along lattice axis ``a`` (one-sided at the ends)."""
    out = []
    for a, c in enumerate(coords):
        if c.shape[a] == 1:
            out.append(np.zeros_like(c))
            continue
        g = np.gradient(c, axis=a)  # central (x_{i+1}-x_{i-1})/2 inside, one-sided gap at the ends
        out.append(g)
    return out


def particle_set(
    box: Box,
    resolution: int,
    distribution: str = "regular",
    gamma: float = 0.5,
    seed: int = 0,
    volume: str = "uniform",
) -> ParticleSet:
    """Build the particles of ``box`` with ``resolution`` points on its shortest edge.

    Parameters
    ----------
    box
        The domain.
    resolution
        ``N``; the lattice is ``box.grid_shape(N)``.
    distribution
        ``"regular"`` or ``"irregular"`` (the spec 4.1 recipe, see the module docstring).
    gamma
        Irregularity, ``0 <= gamma < 1`` (shifts up to ``gamma dx / 2``).
    seed
        Seed of ``numpy.random.default_rng``.
    volume
        ``"uniform"`` (:math:`\\Delta x^d`, spec 2.1 [A]) or ``"local"``.
    """
    if int(resolution) < 2:
        raise ValueError(f"resolution must be at least 2, got {resolution!r}")
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution {distribution!r} is not one of {', '.join(DISTRIBUTIONS)}")
    if volume not in VOLUMES:
        raise ValueError(f"volume {volume!r} is not one of {', '.join(VOLUMES)}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma!r}")
    shape = box.grid_shape(resolution)
    dx = box.spacing(resolution)
    dim = box.dim
    idx = list(np.meshgrid(*[np.arange(m, dtype=float) for m in shape], indexing="ij"))
    if distribution == "irregular" and gamma > 0:
        rng = np.random.default_rng(seed)
        xi = rng.random((dim, *shape))
        for a in range(dim):
            shift = gamma * (xi[a] - 0.5)
            # the normal coordinate of a particle on a side stays on the side
            on_side = (idx[a] == 0) | (idx[a] == shape[a] - 1)
            shift[on_side] = 0.0
            if dim == 1 and (shape[0] - 1) % 2 == 0:
                shift[(shape[0] - 1) // 2] = 0.0  # the middle particle (x = 0.5) stays
            idx[a] = idx[a] + shift
    coords = [box.lower[a] + idx[a] * dx for a in range(dim)]
    for a in range(dim):  # the upper side exactly, not lower + (n-1) dx up to round-off
        sl = [slice(None)] * dim
        sl[a] = -1
        coords[a][tuple(sl)] = box.upper[a]
    if distribution == "regular" or gamma == 0:  # exactly dx (not dx up to the round-off of the coordinates)
        spacings = [np.full(shape, dx) for _ in range(dim)]
    else:
        spacings = _lattice_spacings(coords)
    d = np.mean([s for s, m in zip(spacings, shape) if m > 1], axis=0)
    x = np.stack([c.ravel() for c in coords])
    if volume == "uniform":
        V = np.full(x.shape[1], dx**dim)
    else:
        V = np.prod([s.ravel() for s, m in zip(spacings, shape) if m > 1], axis=0)
    return ParticleSet(x=x, volume=V, spacing=d.ravel(), dx=dx, shape=tuple(shape))
