"""Lagrange finite elements with scikit-fem: P1/P2 in space, the theta scheme in time.

The weak form of :math:`\\rho c\\,T_t = \\nabla\\cdot(k(T)\\nabla T) + s` with Dirichlet data
:math:`T = g` on :math:`\\Gamma_D` and outward flux :math:`k\\,\\partial_n T = q` on
:math:`\\Gamma_N` is: find :math:`T_h(t) \\in V_h`, :math:`T_h = g` on :math:`\\Gamma_D`, with

.. math::  \\int_\\Omega \\rho c\\,\\dot T_h v + \\int_\\Omega k(T_h)\\nabla T_h\\cdot\\nabla v
           = \\int_\\Omega s v + \\int_{\\Gamma_N} q v\\,ds \\qquad \\forall v \\in V_h^0 .

In matrix form :math:`M\\dot T + N(T) = F(t)` with the mass matrix :math:`M = \\int \\rho c\\,\\phi_j\\phi_i`,
the conduction term :math:`N(T) = K(T)\\,T`, :math:`K(T) = \\int k(T)\\nabla\\phi_j\\cdot\\nabla\\phi_i`, and the load
:math:`F(t)`. The theta scheme (``theta = 1`` backward Euler, ``1/2`` Crank-Nicolson) is

.. math::  M\\frac{T^{n+1}-T^n}{\\Delta t} + \\theta N(T^{n+1}) + (1-\\theta) N(T^n)
           = \\theta F(t^{n+1}) + (1-\\theta) F(t^n),

solved for the free DOFs with :math:`T^{n+1} = g(t^{n+1})` on the Dirichlet DOFs (condensation).
For constant :math:`k` the system matrix :math:`M/\\Delta t + \\theta K` is factorised once per step size;
for :math:`k(T)` every step runs Newton (or Picard) iterations.

Meshes are structured boxes with ``problem.domain.grid_shape(N)`` vertices per axis:
``MeshLine`` (interval), ``MeshTri.init_tensor`` (each square split by the diagonal from its
lower-left to its upper-right corner, "/"), ``MeshQuad.init_tensor``, ``MeshTet.init_tensor`` and
``MeshHex.init_tensor``. The DOFs are the Lagrange nodes (vertices, and for P2 edge midpoints, and
face and cell centres on quadrilaterals and hexahedra), so nodal values are the DOF values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from comparison.problem import Box, Neumann, Problem
from comparison.registry import register_solver
from comparison.solution import Solution

from .fem_common import CELL_CHOICES, LagrangeFem
from .schedule import rannacher_steps, time_steps

FloatArray = npt.NDArray[np.float64]



class ConvergenceError(RuntimeError):
    """A nonlinear time step did not converge within ``max_iterations``."""


# -- mesh and space ------------------------------------------------------------------------
def structured_mesh(domain: Box, resolution: int, cell: str) -> Any:
    """A structured scikit-fem mesh of ``domain`` with ``domain.grid_shape(resolution)`` vertices per axis.

    Triangles split each square by its "/" diagonal (lower-left to upper-right corner), the
    orientation of ``MeshTri.init_tensor``; tetrahedra follow ``MeshTet.init_tensor``.
    """
    import skfem

    axes = [np.linspace(lo, up, n) for lo, up, n in zip(domain.lower, domain.upper, domain.grid_shape(resolution))]
    mesh_type = {
        "interval": skfem.MeshLine,
        "triangle": skfem.MeshTri,
        "quadrilateral": skfem.MeshQuad,
        "tetrahedron": skfem.MeshTet,
        "hexahedron": skfem.MeshHex,
    }[cell]
    if cell == "interval":
        return mesh_type(axes[0])
    return mesh_type.init_tensor(*axes)


def lagrange_element(cell: str, degree: int) -> Any:
    """The scikit-fem Lagrange element of ``degree`` (1 or 2) on ``cell``."""
    import skfem

    names = {
        "interval": ("ElementLineP1", "ElementLineP2"),
        "triangle": ("ElementTriP1", "ElementTriP2"),
        "quadrilateral": ("ElementQuad1", "ElementQuad2"),
        "tetrahedron": ("ElementTetP1", "ElementTetP2"),
        "hexahedron": ("ElementHex1", "ElementHex2"),
    }
    return getattr(skfem, names[cell][degree - 1])()


# -- quadrature operators: the forms as sparse matrices --------------------------------------
@dataclass(frozen=True)
class QuadratureOperators:
    """Values and gradients of the basis at all quadrature points, as sparse matrices.

    With :math:`x_q` the quadrature points and :math:`w_q` their weights (Jacobian included),
    ``value[q, j] = phi_j(x_q)`` and ``grad[d][q, j] = d phi_j / d x_d (x_q)``, so that
    :math:`T_h(x_q) = (\\text{value}\\,T)_q` and any form is a weighted product, e.g.
    :math:`\\int f v \\approx \\text{value}^T (w f)`.
    """

    value: sp.csr_matrix
    grad: tuple[sp.csr_matrix, ...]
    weights: FloatArray
    points: FloatArray  # (dim, n_quadrature_points)

    def load(self, f: FloatArray) -> FloatArray:
        """:math:`\\int f\\,\\phi_i` for ``f`` given at the quadrature points."""
        return self.value.T @ (self.weights * f)

    def conduction(self, kq: FloatArray) -> sp.csr_matrix:
        """:math:`K_{ij} = \\int k\\,\\nabla\\phi_j\\cdot\\nabla\\phi_i` with ``kq`` = k at the quadrature points."""
        W = sp.diags(self.weights * kq)
        return sum((G.T @ W @ G for G in self.grad), sp.csr_matrix((self.value.shape[1],) * 2)).tocsr()

    def conduction_derivative(self, dkq: FloatArray, T: FloatArray) -> sp.csr_matrix:
        """:math:`C_{ij} = \\int k'(T)\\,\\phi_j\\,\\nabla T\\cdot\\nabla\\phi_i`: the derivative of
        :math:`K(T)T` beyond :math:`K(T)` (Newton's Jacobian is :math:`K(T) + C(T)`)."""
        out = sp.csr_matrix((self.value.shape[1],) * 2)
        for G in self.grad:
            out = out + G.T @ sp.diags(self.weights * dkq * (G @ T)) @ self.value
        return out.tocsr()


def quadrature_operators(basis: Any, gradients: bool = True) -> QuadratureOperators:
    """Build :class:`QuadratureOperators` from a scikit-fem ``Basis`` or ``FacetBasis``
    (``gradients=False``: values only, enough for loads)."""
    dofs = basis.element_dofs  # (n_basis, n_elements)
    n_basis, n_elem = dofs.shape
    n_qp = basis.dx.shape[1]
    rows = np.broadcast_to(np.arange(n_elem * n_qp).reshape(n_elem, n_qp)[None], (n_basis, n_elem, n_qp))
    cols = np.broadcast_to(dofs[:, :, None], (n_basis, n_elem, n_qp))
    shape = (n_elem * n_qp, basis.N)

    def matrix(values: FloatArray) -> sp.csr_matrix:
        return sp.coo_matrix((values.ravel(), (rows.ravel(), cols.ravel())), shape=shape).tocsr()

    phi = [basis.basis[i][0] for i in range(n_basis)]
    value = matrix(np.stack([np.asarray(f) for f in phi]))
    dim = basis.mesh.dim()
    grad: tuple[sp.csr_matrix, ...] = ()
    if gradients:
        grad = tuple(matrix(np.stack([np.asarray(f.grad)[d] for f in phi])) for d in range(dim))
    points = np.asarray(basis.global_coordinates()).reshape(dim, -1)
    return QuadratureOperators(value, grad, np.asarray(basis.dx).ravel(), points)


class ProbeInterpolator:
    """Evaluate the FE function with DOF values ``nodal`` at points ``x`` by ``basis.probes(x)``.

    The sparse probe matrix is cached per point set (the last few). Points within a round-off
    tolerance outside the box mesh are moved onto its boundary; points farther out are an error.
    """

    def __init__(self, basis: Any, cache_size: int = 8) -> None:
        self._basis = basis
        p = np.asarray(basis.mesh.p)
        self._lower, self._upper = p.min(axis=1)[:, None], p.max(axis=1)[:, None]
        self._cache: dict[tuple[tuple[int, ...], int], sp.csr_matrix] = {}
        self._cache_size = cache_size

    def __call__(self, x: FloatArray, nodal: FloatArray) -> FloatArray:
        x = np.ascontiguousarray(np.asarray(x, dtype=float).reshape(self._basis.mesh.dim(), -1))
        key = (x.shape, hash(x.tobytes()))
        P = self._cache.get(key)
        if P is None:
            tol = 1e-9 * float(np.max(self._upper - self._lower))
            outside = np.any((x < self._lower - tol) | (x > self._upper + tol), axis=0)
            if outside.any():
                raise ValueError(f"point {x[:, np.argmax(outside)].tolist()} lies outside the mesh")
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            P = self._cache[key] = self._basis.probes(np.clip(x, self._lower, self._upper)).tocsr()
        return P @ np.asarray(nodal, dtype=float)


@dataclass
class _Stepper:
    """The linear theta step for one step size ``h``, condensed and factorised."""

    h: float
    explicit: sp.csr_matrix  # (M/h - (1-theta) K)[free, :]
    coupling: sp.csr_matrix  # (M/h + theta K)[free, dirichlet]
    solve: Callable[[FloatArray], FloatArray]
    nnz: int


@register_solver
class FemSkfem(LagrangeFem):
    """scikit-fem Lagrange P1/P2 with the theta scheme; Newton or Picard for k(T).

    Parameters
    ----------
    degree : 1 | 2
        Polynomial degree of the Lagrange element.
    cell : "auto" | "interval" | "triangle" | "quadrilateral" | "tetrahedron" | "hexahedron"
        Cell type; ``"auto"`` (or None) is interval / quadrilateral / hexahedron in 1D / 2D / 3D.
    theta : float in [0, 1]
        1 backward Euler, 0.5 Crank-Nicolson.
    dt : float
        Time step; the last step before each output time is shortened to land on it.
    startup_steps : int
        Rannacher start-up: the first ``startup_steps`` steps are each taken as two backward
        Euler half steps (0: none). Keeps Crank-Nicolson second order after rough data.
    nonlinear_solver : "newton" | "picard"
    nonlinear_tol : float
        A step has converged when the max-norm of the update is below ``nonlinear_tol * max(1, |T|_max)``.
    max_iterations : int
        Iterations allowed per step before :class:`ConvergenceError`.

    Counters (:data:`comparison.records.COUNTERS`): ``steps``, ``dofs``, ``nnz`` (of the condensed
    system matrix), ``factorizations``, ``nonlinear_iterations`` (Newton or Picard, summed over the
    steps) and, for k(T), ``nonlinear_solver``; besides them ``cells``.
    """

    name = "fem-skfem"
    description = "scikit-fem Lagrange P1/P2 FEM, theta scheme (Newton/Picard for k(T))"
    requires = ("skfem",)
    parameters = {
        "degree": 1,
        "cell": "auto",
        "theta": 1.0,
        "dt": 1e-4,
        "startup_steps": 0,
        "nonlinear_solver": "newton",
        "nonlinear_tol": 1e-10,
        "max_iterations": 50,
    }
    choices = {
        "degree": (1, 2),
        "cell": CELL_CHOICES,
        "nonlinear_solver": ("newton", "picard"),
    }

    # -- setup -------------------------------------------------------------------------
    def setup(self, problem: Problem, resolution: int, **params: Any) -> None:
        p = self.begin_setup(problem, resolution, params)
        import skfem
        from skfem.models.poisson import laplace, mass

        self.mesh = structured_mesh(problem.domain, int(resolution), self.cell)
        self.basis = skfem.Basis(self.mesh, lagrange_element(self.cell, p["degree"]))
        self.doflocs = np.asarray(self.basis.doflocs, dtype=float)

        mask, _ = problem.dirichlet(self.doflocs, 0.0)
        self.dirichlet_dofs = np.flatnonzero(mask)
        self.free_dofs = np.flatnonzero(~mask)

        self.ops = quadrature_operators(self.basis, gradients=not problem.is_linear)
        self.M = (problem.material.heat_capacity * skfem.asm(mass, self.basis)).tocsr()
        self.K = None
        if problem.is_linear:
            self.K = (problem.material.conductivity * skfem.asm(laplace, self.basis)).tocsr()

        self.flux_ops: dict[str, QuadratureOperators] = {}
        for side in problem.neumann_sides:
            cond = problem.condition(side)
            if isinstance(cond, Neumann) and (callable(cond.flux) or float(cond.flux) != 0.0):
                facets = self.mesh.facets_satisfying(
                    lambda x, side=side: problem.domain.side_mask(side, x), boundaries_only=True
                )
                fb = skfem.FacetBasis(self.mesh, self.basis.elem, facets=facets)
                self.flux_ops[side] = quadrature_operators(fb, gradients=False)
        self._steady_load = not callable(problem.source) and not any(
            callable(getattr(problem.condition(s), "flux", None)) for s in self.flux_ops
        )
        self._steppers: dict[tuple[float, float], _Stepper] = {}

    # -- pieces of the step ---------------------------------------------------------------
    def load(self, t: float) -> FloatArray:
        """:math:`F(t) = \\int s(x, t)\\,v + \\sum_{\\Gamma_N} \\int q(x, t)\\,v\\,ds`."""
        F = np.zeros(self.basis.N)
        if self.problem.has_source:
            F += self.ops.load(self.problem.source_values(self.ops.points, t))
        for side, ops in self.flux_ops.items():
            F += ops.load(self.problem.condition(side)(ops.points, t))
        return F

    def stepper(self, h: float, theta: float) -> _Stepper:
        """The factorised linear step for step size ``h`` and ``theta`` (cached; one per pair)."""
        key = (float(f"{h:.12g}"), float(theta))
        if key not in self._steppers:
            I, D = self.free_dofs, self.dirichlet_dofs
            A = (self.M / h + theta * self.K).tocsr()
            E = (self.M / h - (1.0 - theta) * self.K).tocsr()
            A_II = A[I][:, I].tocsc()
            solve = spla.factorized(A_II) if I.size else (lambda b: np.zeros(0))
            self._steppers[key] = _Stepper(h, E[I], A[I][:, D], solve, A_II.nnz)
        return self._steppers[key]

    def linear_step(self, T: FloatArray, h: float, theta: float, g: FloatArray, F_theta: FloatArray) -> FloatArray:
        """One theta step of the linear system, Dirichlet values ``g`` at the new time."""
        s = self.stepper(h, theta)
        out = np.empty_like(T)
        out[self.dirichlet_dofs] = g
        out[self.free_dofs] = s.solve(s.explicit @ T + F_theta[self.free_dofs] - s.coupling @ g)
        return out

    def nonlinear_step(
        self, T_old: FloatArray, h: float, theta: float, t: float, g: FloatArray, F_theta: FloatArray
    ) -> tuple[FloatArray, int]:
        """One theta step with k(T): Newton (Jacobian M/h + theta (K(T) + C(T))) or Picard
        (M/h + theta K(T)) iterations on the residual

        .. math:: R(T) = M (T - T^n)/h + \\theta K(T) T + (1-\\theta) K(T^n) T^n - F_\\theta .

        Returns the new state and the number of iterations.
        """
        material, ops = self.problem.material, self.ops
        I, D = self.free_dofs, self.dirichlet_dofs
        tol, newton = self.params["nonlinear_tol"], self.params["nonlinear_solver"] == "newton"
        N_old = ops.conduction(material.k(ops.value @ T_old)) @ T_old if theta < 1.0 else 0.0
        T = T_old.copy()
        T[D] = g
        if I.size == 0:
            return T, 0
        for it in range(1, self.params["max_iterations"] + 1):
            Tq = ops.value @ T
            K = ops.conduction(material.k(Tq))
            R = self.M @ (T - T_old) / h + theta * (K @ T) + (1.0 - theta) * N_old - F_theta
            J = self.M / h + theta * K
            if newton:
                J = J + theta * ops.conduction_derivative(material.dk(Tq), T)
            J = J.tocsr()
            delta = spla.spsolve(J[I][:, I].tocsc(), -R[I])
            T[I] += delta
            update = float(np.max(np.abs(delta), initial=0.0))
            if not np.isfinite(update):
                break
            if update <= tol * max(1.0, float(np.max(np.abs(T)))):
                self._nnz = J[I][:, I].nnz
                return T, it
        raise ConvergenceError(
            f"{self.name}: {self.params['nonlinear_solver']} did not converge in {self.params['max_iterations']} "
            f"iterations in the step to t={t:g} (dt={h:g}); last update {update:.3g}, tolerance "
            f"{tol:g}; try a smaller dt or more max_iterations"
            + (", or nonlinear_solver='newton'" if not newton else "")
        )

    # -- march ---------------------------------------------------------------------------
    def solve(self) -> Solution:
        problem, p = self.problem, self.params
        T = problem.initial_values(self.doflocs)
        values = np.empty((len(problem.output_times), self.basis.N))
        F_old = self.load(0.0)
        steps = iterations = 0
        self._nnz = 0
        for t, h, theta, out in rannacher_steps(time_steps(problem.output_times, p["dt"]), p["startup_steps"], p["theta"]):
            F_new = F_old if self._steady_load else self.load(t)
            F_theta = theta * F_new + (1.0 - theta) * F_old
            _, g = problem.dirichlet(self.doflocs[:, self.dirichlet_dofs], t)
            if problem.is_linear:
                T = self.linear_step(T, h, theta, g, F_theta)
            else:
                T, its = self.nonlinear_step(T, h, theta, t, g, F_theta)
                iterations += its
            steps += 1
            F_old = F_new
            if out is not None:
                values[out] = T
        if problem.is_linear:
            self._nnz = max(s.nnz for s in self._steppers.values())
        counters: dict[str, Any] = {
            "steps": steps,
            "dofs": int(self.basis.N),
            "nnz": int(self._nnz),
            "nonlinear_iterations": iterations,
            "factorizations": len(self._steppers) if problem.is_linear else iterations,
            "cells": int(self.mesh.nelements),
        }
        if not problem.is_linear:
            counters["nonlinear_solver"] = p["nonlinear_solver"]
        return Solution(
            points=self.doflocs,
            times=np.asarray(problem.output_times),
            values=values,
            counters=counters,
            interpolator=ProbeInterpolator(self.basis),
        )
