"""Lagrange finite elements with DOLFINx 0.11: the anchor of heatbench.

The weak form of :math:`\\rho c\\,T_t = \\nabla\\cdot(k(T)\\nabla T) + s` with Dirichlet data
:math:`T = g` on :math:`\\Gamma_D` and outward flux :math:`k\\,\\partial_n T = q` on the
Neumann sides :math:`\\Gamma_N` is: find :math:`T_h(t) \\in V_h` (Lagrange P1/P2),
:math:`T_h = g_h` on :math:`\\Gamma_D`, with

.. math::  \\int_\\Omega \\rho c\\,\\dot T_h v + \\int_\\Omega k(T_h)\\nabla T_h\\cdot\\nabla v
           = \\int_\\Omega s_h v + \\sum_{\\Gamma_N}\\int_{\\Gamma_N} q_h v\\,ds
           \\qquad \\forall v \\in V_h^0 ,

where :math:`g_h, s_h, q_h` are the Lagrange interpolants of the problem's fields (the DOLFINx
idiom for Python data: nodal values at the DOF coordinates; :math:`q_h` of each side lives on
that side's DOFs only). The theta scheme (``theta = 1`` backward Euler, ``0.5`` Crank-Nicolson)
with :math:`M = \\int \\rho c\\,\\phi_j\\phi_i`, :math:`K = \\int k\\nabla\\phi_j\\cdot\\nabla\\phi_i`
and the load :math:`F(t)` reads

.. math::  (M + \\theta h K)\\,T^{n+1} = (M - (1-\\theta) h K)\\,T^n
           + h\\,[\\theta F(t^{n+1}) + (1-\\theta) F(t^n)],

with the Dirichlet rows replaced by :math:`T^{n+1} = g_h(t^{n+1})` and the known columns
lifted to the right-hand side (``apply_lifting`` / ``set_bc``). For constant :math:`k` the
matrices :math:`A = M + \\theta hK` and :math:`B = M - (1-\\theta)hK` are assembled and
:math:`A` factorised once per step size; a step is then one product :math:`BT^n`, the lifting
(a cached vector while :math:`g_h` does not change) and one solve. The load is assembled again
only when the interpolated source or flux changes. For :math:`k(T)` every step is a
nonlinear problem solved by Newton's method (PETSc SNES through
``dolfinx.fem.petsc.NonlinearProblem``, exact Jacobian from UFL).

Meshes are ``dolfinx.mesh.create_interval / create_rectangle / create_box`` with
``problem.domain.grid_shape(N) - 1`` cells per axis. Triangles use ``diagonal="right"``: the
"/" diagonal from each square's lower-left to its upper-right corner, the same split as
scikit-fem's ``MeshTri.init_tensor``, so ``fem-dolfinx`` and ``fem-skfem`` solve the same
discrete system on intervals, quadrilaterals and triangles. (``fem-skfem`` integrates the source
and the fluxes at quadrature points instead of interpolating them; for data in the FE space,
constants for instance, the loads agree exactly, otherwise they differ by the interpolation
error, :math:`O(h^{p+1})`.)

The initial state is the interpolant of the initial field at every DOF, Dirichlet DOFs
included (as in ``fem-skfem``); the Dirichlet values enter from the first step on.

MPI: everything works on a distributed mesh (``mpiexec -n P``); the :class:`~comparison.Solution`
holds the owned DOFs of all ranks gathered in global DOF order, identical on every rank, and
:meth:`~comparison.Solution.evaluate` is a collective point evaluation whose result is returned
on every rank.

The reference ``"dolfinx"`` (:func:`dolfinx_reference`) is a fine P2 run with its own error
estimate from a check run with half the points and half the steps, cached in memory and on disk.
For k(T) it steps by variable-step BDF4 (:class:`_GradedBdf`, a separate code path: the solver
``fem-dolfinx`` is unchanged) on steps graded geometrically from a tiny first step after the jump
of the data at ``t = 0`` (:func:`graded_times`); for constant k by the solver's own
Crank-Nicolson with a uniform step.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from comparison.problem import Box, Dirichlet, Problem
from comparison.registry import register_reference, register_solver
from comparison.solution import Solution
from comparison.solver import ParameterError

from .fem_common import CELL_CHOICES, CELLS, LagrangeFem
from .schedule import rannacher_steps, time_steps

FloatArray = npt.NDArray[np.float64]


#: How triangles split the squares of the grid (``dolfinx.mesh.DiagonalType``).
DIAGONALS: tuple[str, ...] = ("right", "left", "crossed", "left_right", "right_left")

#: Options prefix of the PETSc objects of this solver.
_PREFIX = "heatbench_fem_dolfinx_"


class ConvergenceError(RuntimeError):
    """A nonlinear time step did not converge."""


# -- pure helpers ----------------------------------------------------------------------------
def q2_grid_weights(x: FloatArray, lower: float, h: float, n_cells: int) -> tuple[npt.NDArray[np.intp], FloatArray]:
    """Piecewise-quadratic Lagrange interpolation on a uniform grid, one axis.

    The nodes are ``lower + j h/2``, ``j = 0 .. 2 n_cells``; the cell of ``x`` is
    :math:`e = \\lfloor (x - x_0)/h \\rfloor` (clipped), its local coordinate :math:`\\xi \\in [0, 1]`, and
    the weights of nodes :math:`2e, 2e+1, 2e+2` are the P2 shape functions
    :math:`(1-\\xi)(1-2\\xi),\\ 4\\xi(1-\\xi),\\ \\xi(2\\xi-1)`.

    Returns ``(index (3, n), weight (3, n))``.
    """
    s = (np.asarray(x, dtype=float) - lower) / h
    e = np.clip(np.floor(s).astype(np.intp), 0, n_cells - 1)
    xi = s - e
    w = np.stack([(1 - xi) * (1 - 2 * xi), 4 * xi * (1 - xi), xi * (2 * xi - 1)])
    idx = np.stack([2 * e, 2 * e + 1, 2 * e + 2])
    return idx, w


def q2_grid_evaluate(table: FloatArray, lower: tuple[float, ...], h: tuple[float, ...], x: FloatArray) -> FloatArray:
    """Evaluate the tensor-product P2 (Q2) field with nodal ``table`` (shape ``(2n_d+1, ...)``) at ``x``.

    ``h`` is the node spacing per axis (cells of size ``2 h``).

    :math:`T(x) = \\sum_{a,b,\\dots} w^{(0)}_a(x_0) w^{(1)}_b(x_1)\\cdots\\,T_{i_a j_b \\dots}`, with the
    one-axis weights of :func:`q2_grid_weights`. This is exactly the DOLFINx Lagrange P2
    function on a structured interval / quadrilateral / hexahedron mesh.
    """
    x = np.asarray(x, dtype=float).reshape(len(lower), -1)
    dim = len(lower)
    per_axis = [q2_grid_weights(x[d], lower[d], 2.0 * h[d], (table.shape[d] - 1) // 2) for d in range(dim)]
    out = np.zeros(x.shape[1])
    for combo in np.ndindex(*(3,) * dim):
        idx = tuple(per_axis[d][0][combo[d]] for d in range(dim))
        w = np.prod([per_axis[d][1][combo[d]] for d in range(dim)], axis=0)
        out += w * table[idx]
    return out


# -- mesh and UFL checks -----------------------------------------------------------------------
def structured_mesh(comm: Any, domain: Box, resolution: int, cell: str, diagonal: str = "right") -> Any:
    """The DOLFINx mesh of ``domain`` with ``domain.grid_shape(resolution) - 1`` cells per axis.

    ``create_interval`` / ``create_rectangle`` (``diagonal`` splits the squares into triangles)
    / ``create_box``, distributed over ``comm``.
    """
    from dolfinx import mesh

    n = [s - 1 for s in domain.grid_shape(resolution)]
    if domain.dim == 1:
        return mesh.create_interval(comm, n[0], [domain.lower[0], domain.upper[0]])
    cell_type = getattr(mesh.CellType, cell)
    corners = [np.asarray(domain.lower), np.asarray(domain.upper)]
    if domain.dim == 2:
        return mesh.create_rectangle(comm, corners, n, cell_type, diagonal=getattr(mesh.DiagonalType, diagonal))
    return mesh.create_box(comm, corners, n, cell_type)


def _ufl_conductivity_problem(problem: Problem) -> str | None:
    """None when ``k(T)`` applied to a UFL coefficient gives a UFL expression, else the reason."""
    try:
        import basix.ufl
        import dolfinx_solver  # noqa: F401
        import ufl

        cell = CELLS[problem.dim][0]
        domain = ufl.Mesh(basix.ufl.element("Lagrange", cell, 1, shape=(problem.dim,)))
        T = ufl.Coefficient(ufl.FunctionSpace(domain, basix.ufl.element("Lagrange", cell, 1)))
        k = problem.material.conductivity(T)
    except Exception as exc:
        return (f"k(T) cannot be written in UFL ({type(exc).__name__}: {exc}); fem-dolfinx needs a conductivity "
                "built from arithmetic on T (e.g. 1 + b*T + g*T**2)")
    if isinstance(k, (int, float)) or isinstance(k, ufl.core.expr.Expr):
        return None
    return f"k(T) applied to a UFL coefficient returned {type(k).__name__}, not a UFL expression"


# -- point evaluation --------------------------------------------------------------------------
class PointEvaluator:
    """``interpolator(x, nodal)`` for :class:`~comparison.Solution`: DOLFINx point evaluation.

    ``nodal`` holds the values of all global DOFs in global order (the Solution's ordering).
    Each rank copies its owned and ghost entries into a Function, finds the cells of the
    points it holds (bounding-box tree, ``compute_collisions_points``,
    ``compute_colliding_cells``), evaluates with ``Function.eval``, and the values are gathered
    so that every rank returns all of them; a point found on several ranks takes the value of
    the lowest rank. Points are clipped into the box first (the field lives only there).
    Collective: call it on every rank in the same order.
    """

    def __init__(self, V: Any, domain: Box, cache_size: int = 8) -> None:
        self._V = V
        self._domain = domain
        imap = V.dofmap.index_map
        n_local = imap.size_local + imap.num_ghosts
        self._local_to_global = imap.local_to_global(np.arange(n_local, dtype=np.int32))
        self._cache: dict[tuple[tuple[int, ...], int], tuple[FloatArray, npt.NDArray[np.int32], npt.NDArray[np.intp]]]
        self._cache = {}
        self._cache_size = cache_size
        self._tree = None
        self._u = None

    def _locate(self, x: FloatArray) -> tuple[FloatArray, npt.NDArray[np.int32], npt.NDArray[np.intp]]:
        from dolfinx import geometry

        key = (x.shape, hash(x.tobytes()))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        msh = self._V.mesh
        if self._tree is None:
            self._tree = geometry.bb_tree(msh, msh.topology.dim)
        lo = np.asarray(self._domain.lower)[:, None]
        up = np.asarray(self._domain.upper)[:, None]
        pts = np.zeros((x.shape[1], 3))
        pts[:, : x.shape[0]] = np.clip(x, lo, up).T
        candidates = geometry.compute_collisions_points(self._tree, pts)
        colliding = geometry.compute_colliding_cells(msh, candidates, pts)
        offsets = np.asarray(colliding.offsets)
        found = np.flatnonzero(offsets[1:] > offsets[:-1])
        cells = np.asarray(colliding.array)[offsets[found]].astype(np.int32)
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = hit = (pts[found], cells, found)
        return hit

    def __call__(self, x: FloatArray, nodal: FloatArray) -> FloatArray:
        from dolfinx import fem

        x = np.ascontiguousarray(np.asarray(x, dtype=float).reshape(self._domain.dim, -1))
        if self._u is None:
            self._u = fem.Function(self._V)
        self._u.x.array[:] = np.asarray(nodal, dtype=float)[self._local_to_global]
        pts, cells, found = self._locate(x)
        local = self._u.eval(pts, cells, tol=1e-13).reshape(-1) if found.size else np.zeros(0)
        comm = self._V.mesh.comm
        parts = comm.allgather((found, local)) if comm.size > 1 else [(found, local)]
        out = np.full(x.shape[1], np.nan)
        for idx, vals in reversed(parts):  # the lowest rank writes last and wins
            out[idx] = vals
        return out


# -- the solver ------------------------------------------------------------------------------
@dataclass
class _ThetaSystem:
    """The factorised linear theta step for one step size ``h`` and one ``theta``."""

    h: float
    theta: float
    A: Any  # PETSc Mat: M + theta h K, Dirichlet rows and columns replaced by the identity
    B: Any  # PETSc Mat: M - (1 - theta) h K
    ksp: Any  # PETSc KSP on A
    lift: Any  # PETSc Vec: -A_{:,D} g for g = lift_g
    lift_g: FloatArray | None = None
    nnz: int = 0


@register_solver
class FemDolfinx(LagrangeFem):
    """DOLFINx 0.11 Lagrange P1/P2 with the theta scheme; Newton (SNES) for k(T); MPI-parallel.

    Parameters
    ----------
    degree : 1 | 2
        Polynomial degree of the Lagrange element.
    cell : "auto" | "interval" | "triangle" | "quadrilateral" | "tetrahedron" | "hexahedron"
        Cell type; ``"auto"`` is interval / quadrilateral / hexahedron in 1D / 2D / 3D.
    diagonal : "right" | "left" | "crossed" | "left_right" | "right_left"
        How triangles split the grid's squares (``dolfinx.mesh.DiagonalType``); ``"right"``
        ("/") is scikit-fem's ``MeshTri.init_tensor``. Tetrahedra use DOLFINx's own split of
        each cube into six (not scikit-fem's).
    theta : float in [0, 1]
        1 backward Euler, 0.5 Crank-Nicolson.
    dt : float
        Time step; the last step before each output time is shortened to land on it.
    startup_steps : int
        Rannacher start-up: the first ``startup_steps`` steps are each taken as two backward
        Euler half steps (0: none). Keeps Crank-Nicolson second order after rough data.
    linear_solver : "lu" | "cg"
        ``"lu"``: PETSc ``preonly`` + LU, factorised once per step size. ``"cg"``: CG
        preconditioned by algebraic multigrid, hypre BoomerAMG when this PETSc has hypre, else
        PETSc's GAMG (the PyPI ``dolfinx-solver-real`` wheel has no hypre, so GAMG), to the
        relative residual ``linear_tol``, started from the previous state.
    lu_package : "auto" | "petsc" | "mumps" | "superlu_dist"
        Who factorises: ``"auto"`` is PETSc's own sparse LU (nested-dissection ordering, the
        fastest for these sizes) on one process and MUMPS on several.
    linear_tol : float
        Relative residual tolerance of CG.
    nonlinear_tol : float
        A Newton step has converged when the max-norm of its update is at most
        ``nonlinear_tol * max(1, |T|_max)`` (the criterion of ``fem-skfem``).
    max_iterations : int
        Newton iterations allowed per time step; a step that needs more raises
        :class:`ConvergenceError`.

    Counters: ``steps``, ``dofs``, ``cells``, ``nnz`` (of the system matrix),
    ``newton_iterations`` (summed over the steps), ``factorizations``, ``mpi_size``.
    """

    name = "fem-dolfinx"
    positive = ("dt", "linear_tol", "nonlinear_tol")
    description = "DOLFINx 0.11 Lagrange P1/P2 FEM, theta scheme, Newton (SNES) for k(T), MPI"
    requires = ("dolfinx", "petsc4py", "mpi4py", "ufl")
    parameters = {
        "degree": 1,
        "cell": "auto",
        "diagonal": "right",
        "theta": 1.0,
        "dt": 1e-4,
        "startup_steps": 0,
        "linear_solver": "lu",
        "lu_package": "auto",
        "linear_tol": 1e-12,
        "nonlinear_tol": 1e-10,
        "max_iterations": 50,
    }
    choices = {
        "degree": (1, 2),
        "cell": CELL_CHOICES,
        "diagonal": DIAGONALS,
        "linear_solver": ("lu", "cg"),
        "lu_package": ("auto", "petsc", "mumps", "superlu_dist"),
    }

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        """Any 1D-3D box problem with a fitting ``cell``; k(T) must be expressible in UFL (arithmetic on T)."""
        ok, reason = super().supports(problem)
        if not ok:
            return ok, reason
        if not problem.is_linear:
            reason = _ufl_conductivity_problem(problem)
            if reason:
                return False, reason
        return True, None

    # -- setup ---------------------------------------------------------------------------
    def setup(self, problem: Problem, resolution: int, **params: Any) -> None:
        p = self.begin_setup(problem, resolution, params)
        import dolfinx_solver  # noqa: F401  (orders MPI ahead of the bindings)
        from dolfinx import fem
        from mpi4py import MPI

        self.comm = MPI.COMM_WORLD
        package = p["lu_package"]
        self.lu_package = package if package != "auto" else ("petsc" if self.comm.size == 1 else "mumps")
        if self.lu_package == "petsc" and self.comm.size > 1:
            raise ParameterError(f"{self.name}: lu_package='petsc' is serial; use 'mumps' or 'superlu_dist' with MPI")
        self.msh = structured_mesh(self.comm, problem.domain, int(resolution), self.cell, p["diagonal"])
        self.V = fem.functionspace(self.msh, ("Lagrange", p["degree"]))
        imap = self.V.dofmap.index_map
        self.n_owned, self.n_dofs = imap.size_local, imap.size_global
        self.x_local = self.V.tabulate_dof_coordinates()[:, : problem.dim].T.copy()  # (dim, owned + ghosts)
        self._locate_sides()
        self._setup_dirichlet()
        self._setup_loads()
        self.u = fem.Function(self.V, name="T")  # T^n, overwritten by T^{n+1}
        self._systems: dict[tuple[float, float], _ThetaSystem] = {}
        with self.jit():
            residual = self._compile_linear() if problem.is_linear else self._compile_nonlinear()
        if residual is not None:
            self.newton = self._newton_solver(residual)  # finds the compiled forms in the JIT cache

    def _locate_sides(self) -> None:
        """Boundary facets per side, facet tags (side i has tag i + 1) and the measures."""
        import ufl
        from dolfinx import mesh

        msh, domain = self.msh, self.problem.domain
        fdim = msh.topology.dim - 1
        msh.topology.create_connectivity(fdim, msh.topology.dim)
        self.side_facets = {
            s: mesh.locate_entities_boundary(msh, fdim, lambda x, s=s: domain.side_mask(s, x[: domain.dim]))
            for s in domain.sides
        }
        self.side_ids = {s: i + 1 for i, s in enumerate(domain.sides)}
        facets = np.concatenate([self.side_facets[s] for s in domain.sides]).astype(np.int32)
        tags = np.concatenate([np.full(self.side_facets[s].size, self.side_ids[s], np.int32) for s in domain.sides])
        order = np.argsort(facets, kind="stable")
        tagged = mesh.meshtags(msh, fdim, facets[order], tags[order])
        self.ds = ufl.Measure("ds", domain=msh, subdomain_data=tagged)
        self.dx = ufl.Measure("dx", domain=msh)

    def _side_dofs(self, side: str) -> npt.NDArray[np.int32]:
        from dolfinx import fem

        fdim = self.msh.topology.dim - 1
        return np.asarray(fem.locate_dofs_topological(self.V, fdim, self.side_facets[side].astype(np.int32)),
                          dtype=np.int32)

    def _setup_dirichlet(self) -> None:
        """The DOFs of the Dirichlet sides and, per side in mapping order, where its values go.

        Later sides overwrite earlier ones at shared corners, as in :meth:`Problem.dirichlet`;
        consecutive sides with the same condition object are evaluated in one call.
        """
        from dolfinx import fem

        problem = self.problem
        sides = [(s, c) for s, c in problem.boundary.items() if isinstance(c, Dirichlet)]
        dofs = np.unique(np.concatenate([self._side_dofs(s) for s, _ in sides])) if sides else np.zeros(0, np.int32)
        self.dirichlet_dofs = dofs.astype(np.int32)
        groups: list[tuple[Dirichlet, npt.NDArray[np.int32]]] = []  # consecutive sides of one condition merged
        for side, cond in sides:
            d = self._side_dofs(side)
            if groups and groups[-1][0] is cond:
                groups[-1] = (cond, np.union1d(groups[-1][1], d))
            else:
                groups.append((cond, d))
        # (condition, positions in dirichlet_dofs, coordinates): one call of each condition per step
        self.dirichlet_parts = [(cond, np.searchsorted(self.dirichlet_dofs, d), self.x_local[:, d].copy())
                                for cond, d in groups]
        self._g_values = np.zeros(self.dirichlet_dofs.size)
        self.g = fem.Function(self.V, name="g")
        self.bcs = [fem.dirichletbc(self.g, self.dirichlet_dofs)] if self.dirichlet_dofs.size else []

    def _setup_loads(self) -> None:
        """Functions for the interpolated source and side fluxes at the old and new time."""
        from dolfinx import fem

        problem = self.problem
        self.flux_sides = [s for s in problem.neumann_sides
                           if callable(problem.condition(s).flux) or float(problem.condition(s).flux) != 0.0]
        self.flux_dofs = {s: self._side_dofs(s) for s in self.flux_sides}
        self.has_load = problem.has_source or bool(self.flux_sides)
        self.f_new, self.f_old = fem.Function(self.V), fem.Function(self.V)
        self.q_new = {s: fem.Function(self.V) for s in self.flux_sides}
        self.q_old = {s: fem.Function(self.V) for s in self.flux_sides}
        self._load_values: FloatArray | None = None

    def _load(self, f: Any, q: Mapping[str, Any], v: Any) -> Any:
        """The UFL load :math:`\\int s_h v + \\sum_{\\Gamma_N} \\int q_h v\\,ds` (None without one)."""
        terms = [f * v * self.dx] if self.problem.has_source else []
        terms += [q[s] * v * self.ds(self.side_ids[s]) for s in self.flux_sides]
        return sum(terms[1:], terms[0]) if terms else None

    def _compile_linear(self) -> None:
        """One bilinear form :math:`a_\\beta(T, v) = \\int c\\,Tv + \\beta\\int k\\nabla T\\cdot\\nabla v`:
        ``A`` is :math:`a_{\\theta h}`, ``B`` is :math:`a_{-(1-\\theta)h}`; and the load form."""
        import ufl
        from dolfinx import fem
        from dolfinx.fem import petsc as fem_petsc
        from petsc4py import PETSc

        msh, V, dx = self.msh, self.V, self.dx
        T, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        c = fem.Constant(msh, PETSc.ScalarType(self.problem.material.heat_capacity))
        k = fem.Constant(msh, PETSc.ScalarType(self.problem.material.conductivity))
        self.beta = fem.Constant(msh, PETSc.ScalarType(0.0))
        self.a_form = fem.form(c * T * v * dx + self.beta * k * ufl.inner(ufl.grad(T), ufl.grad(v)) * dx)
        load = self._load(self.f_new, self.q_new, v)
        self.load_form = fem.form(load) if load is not None else None
        self.load_vecs = [fem_petsc.create_vector(V), fem_petsc.create_vector(V)] if load is not None else None
        return None

    def _compile_nonlinear(self) -> Any:
        """The theta-scheme residual with k(T) in UFL (returned; its form and Jacobian are compiled).

        .. math:: R(T; v) = \\int c\\,(T - T^n) v + h\\int [\\theta k(T)\\nabla T
                  + (1-\\theta) k(T^n)\\nabla T^n]\\cdot\\nabla v - h[\\theta L^{n+1}(v) + (1-\\theta) L^n(v)]

        The Jacobian is UFL's Gateaux derivative of R (exact Newton).
        """
        import ufl
        from dolfinx import fem
        from petsc4py import PETSc

        msh, V, dx = self.msh, self.V, self.dx
        v = ufl.TestFunction(V)
        c = fem.Constant(msh, PETSc.ScalarType(self.problem.material.heat_capacity))
        self.h_c = fem.Constant(msh, PETSc.ScalarType(self.params["dt"]))
        self.theta_c = fem.Constant(msh, PETSc.ScalarType(self.params["theta"]))
        self.u_old = fem.Function(V, name="T_old")
        k = self.problem.material.conductivity
        u, u0, h, th = self.u, self.u_old, self.h_c, self.theta_c
        R = (c * (u - u0) * v * dx
             + h * th * k(u) * ufl.inner(ufl.grad(u), ufl.grad(v)) * dx
             + h * (1 - th) * k(u0) * ufl.inner(ufl.grad(u0), ufl.grad(v)) * dx)
        if self.has_load:
            load_new, load_old = self._load(self.f_new, self.q_new, v), self._load(self.f_old, self.q_old, v)
            R = R - h * th * load_new - h * (1 - th) * load_old
        fem.form(R)
        fem.form(ufl.derivative(R, u))
        return R

    def _newton_solver(self, R: Any) -> Any:
        """``NonlinearProblem`` (SNES ``newtonls``, no line search, LU) with the max-norm update test."""
        from dolfinx.fem.petsc import NonlinearProblem
        from petsc4py import PETSc

        options = {
            "snes_type": "newtonls",
            "snes_linesearch_type": "basic",
            "snes_max_it": self.params["max_iterations"],
            "ksp_type": "preonly",
            "pc_type": "lu",
            "pc_factor_mat_solver_type": self.lu_package,
        }
        if self.lu_package == "petsc":
            options["pc_factor_mat_ordering_type"] = "nd"
        problem = NonlinearProblem(R, self.u, bcs=self.bcs, petsc_options_prefix=_PREFIX + "newton_",
                                   petsc_options=options)
        tol, max_it = self.params["nonlinear_tol"], self.params["max_iterations"]
        reasons = PETSc.SNES.ConvergedReason

        def converged(snes: Any, it: int, norms: tuple[float, float, float]) -> int:
            if it == 0:
                return reasons.CONVERGED_FNORM_ABS if norms[2] == 0.0 else reasons.ITERATING
            update = snes.getSolutionUpdate().norm(PETSc.NormType.NORM_INFINITY)
            if not math.isfinite(update):
                return reasons.DIVERGED_FNORM_NAN
            if update <= tol * max(1.0, snes.getSolution().norm(PETSc.NormType.NORM_INFINITY)):
                return reasons.CONVERGED_SNORM_RELATIVE
            return reasons.DIVERGED_MAX_IT if it >= max_it else reasons.ITERATING

        problem.solver.setConvergenceTest(converged)
        return problem

    # -- pieces of the step ----------------------------------------------------------------
    def _set_dirichlet(self, t: float) -> FloatArray:
        """Interpolate the Dirichlet data at ``t`` into ``g`` on the Dirichlet DOFs (owned and ghost)."""
        values = self._g_values
        for cond, pos, x in self.dirichlet_parts:
            values[pos] = cond(x, t)
        self.g.x.array[self.dirichlet_dofs] = values
        return values

    def _set_loads(self, t: float, f: Any, q: Mapping[str, Any]) -> bool:
        """Interpolate the source and the fluxes at ``t`` into ``f`` and ``q``; True if they changed."""
        parts = []
        if self.problem.has_source:
            f.x.array[:] = self.problem.source_values(self.x_local, t)
            parts.append(f.x.array)
        for s in self.flux_sides:
            d = self.flux_dofs[s]
            q[s].x.array[d] = self.problem.condition(s)(self.x_local[:, d], t)
            parts.append(q[s].x.array[d])
        values = np.concatenate(parts) if parts else np.zeros(0)
        changed = self._load_values is None or not np.array_equal(values, self._load_values)
        self._load_values = values.copy()
        return changed

    def _assemble_load(self, vec: Any) -> None:
        from dolfinx.fem import petsc as fem_petsc
        from petsc4py import PETSc

        with vec.localForm() as loc:
            loc.set(0.0)
        fem_petsc.assemble_vector(vec, self.load_form)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def system(self, h: float, theta: float) -> _ThetaSystem:
        """Assemble :math:`A = M + \\theta hK` (Dirichlet rows of the identity), :math:`B = M - (1-\\theta)hK`,
        and factorise A (or set up CG + AMG); cached per ``(h, theta)``."""
        key = (float(f"{h:.12g}"), float(theta))
        found = self._systems.get(key)
        if found is not None:
            return found
        from dolfinx.fem import petsc as fem_petsc
        from petsc4py import PETSc

        self.beta.value = theta * h
        A = fem_petsc.assemble_matrix(self.a_form, bcs=self.bcs)
        A.assemble()
        self.beta.value = -(1.0 - theta) * h
        B = fem_petsc.assemble_matrix(self.a_form)
        B.assemble()
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(f"{_PREFIX}{len(self._systems)}_")
        ksp.setOperators(A)
        pc = ksp.getPC()
        if self.params["linear_solver"] == "lu":
            ksp.setType(PETSc.KSP.Type.PREONLY)
            pc.setType(PETSc.PC.Type.LU)
            pc.setFactorSolverType(self.lu_package)
            if self.lu_package == "petsc":
                pc.setFactorOrdering("nd")
        else:
            ksp.setType(PETSc.KSP.Type.CG)
            ksp.setTolerances(rtol=self.params["linear_tol"], atol=1e-300, max_it=10_000)
            ksp.setInitialGuessNonzero(True)
            if PETSc.Sys.hasExternalPackage("hypre"):
                pc.setType(PETSc.PC.Type.HYPRE)
                pc.setHYPREType("boomeramg")
            else:
                pc.setType(PETSc.PC.Type.GAMG)
        ksp.setUp()
        nnz = int(A.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_used"])
        self._systems[key] = found = _ThetaSystem(h, theta, A, B, ksp, fem_petsc.create_vector(self.V), nnz=nnz)
        return found

    def _lifting(self, s: _ThetaSystem, g: FloatArray) -> Any:
        """:math:`-A_{:,D}\\,g` by ``apply_lifting``, recomputed only when ``g`` changes."""
        if s.lift_g is not None and np.array_equal(s.lift_g, g):
            return s.lift
        from dolfinx.fem import petsc as fem_petsc
        from petsc4py import PETSc

        self.beta.value = s.theta * s.h
        with s.lift.localForm() as loc:
            loc.set(0.0)
        fem_petsc.apply_lifting(s.lift, [self.a_form], bcs=[self.bcs])
        s.lift.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        s.lift_g = g.copy()
        return s.lift

    def linear_step(self, h: float, theta: float, t: float, rhs: Any) -> None:
        """One linear theta step to ``t``: ``rhs = B T^n + h F_theta - A_{:,D} g``, ``rhs_D = g``, solve."""
        from dolfinx.fem import petsc as fem_petsc

        s = self.system(h, theta)
        x = self.u.x.petsc_vec
        s.B.mult(x, rhs)
        if self.load_vecs is not None:
            new, old = self.load_vecs
            rhs.axpy(h * theta, new)
            if theta < 1.0:
                rhs.axpy(h * (1.0 - theta), old)
        if self.bcs:
            rhs.axpy(1.0, self._lifting(s, self._set_dirichlet(t)))
            fem_petsc.set_bc(rhs, self.bcs)
        s.ksp.solve(rhs, x)
        self.u.x.scatter_forward()

    def nonlinear_step(self, h: float, theta: float, t: float) -> int:
        """One theta step to ``t`` with k(T) by Newton's method; returns the iterations."""
        self.h_c.value, self.theta_c.value = h, theta
        self.u_old.x.array[:] = self.u.x.array
        if self.bcs:
            self._set_dirichlet(t)
            self.u.x.array[self.dirichlet_dofs] = self.g.x.array[self.dirichlet_dofs]
        self.newton.solve()
        snes = self.newton.solver
        reason, its = snes.getConvergedReason(), snes.getIterationNumber()
        if reason <= 0:
            raise ConvergenceError(
                f"{self.name}: Newton did not converge in the step to t={t:g} (dt={h:g}) after {its} "
                f"iterations (SNES reason {reason}); tolerance nonlinear_tol={self.params['nonlinear_tol']:g}; "
                "try a smaller dt or more max_iterations"
            )
        return its

    def _gather(self, local: FloatArray) -> FloatArray:
        """Owned entries of all ranks, concatenated in rank order (which is global DOF order)."""
        if self.comm.size == 1:
            return np.array(local, dtype=float, copy=True)
        return np.concatenate(self.comm.allgather(np.asarray(local, dtype=float)), axis=-1)

    # -- march -----------------------------------------------------------------------------
    def solve(self) -> Solution:
        from dolfinx.fem import petsc as fem_petsc
        from petsc4py import PETSc

        problem, p = self.problem, self.params
        linear = problem.is_linear
        self.u.x.array[:] = problem.initial_values(self.x_local)
        values = np.empty((len(problem.output_times), self.n_dofs))
        rhs = fem_petsc.create_vector(self.V) if linear else None
        if linear and self.load_vecs is not None:  # F(0) into the "old" slot
            self._set_loads(0.0, self.f_new, self.q_new)
            self._assemble_load(self.load_vecs[1])
        elif not linear and self.has_load:
            self._set_loads(0.0, self.f_old, self.q_old)
        steps = iterations = 0
        march = rannacher_steps(time_steps(problem.output_times, p["dt"]), p["startup_steps"], p["theta"])
        for t, h, theta, out in march:
            if linear:
                if self.load_vecs is not None:
                    new, old = self.load_vecs
                    if self._set_loads(t, self.f_new, self.q_new):
                        self._assemble_load(new)
                    else:
                        old.copy(new)
                self.linear_step(h, theta, t, rhs)
                if self.load_vecs is not None:
                    self.load_vecs.reverse()  # F(t) is the old load of the next step
            else:
                if self.has_load:
                    self._set_loads(t, self.f_new, self.q_new)
                iterations += self.nonlinear_step(h, theta, t)
                if self.has_load:
                    self.f_old.x.array[:] = self.f_new.x.array
                    for s in self.flux_sides:
                        self.q_old[s].x.array[:] = self.q_new[s].x.array
            steps += 1
            if out is not None:
                values[out] = self._gather(self.u.x.array[: self.n_owned])
        if linear:
            nnz = max((s.nnz for s in self._systems.values()), default=0)
        else:
            nnz = int(self.newton.A.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_used"])
        counters = {
            "steps": steps,
            "dofs": int(self.n_dofs),
            "cells": int(self.msh.topology.index_map(self.msh.topology.dim).size_global),
            "nnz": nnz,
            "newton_iterations": iterations,
            "factorizations": len(self._systems) if linear else iterations,
            "mpi_size": int(self.comm.size),
        }
        return Solution(
            points=self._gather(self.x_local[:, : self.n_owned]),
            times=np.asarray(problem.output_times),
            values=values,
            counters=counters,
            interpolator=PointEvaluator(self.V, problem.domain),
        )


# -- graded variable-step BDF for the reference ------------------------------------------------
def graded_times(output_times: tuple[float, ...], ratio: float, first_step: float) -> FloatArray:
    """Step ends graded geometrically from ``t = 0``: the step size follows :math:`h(t) = h_0 + r t`.

    With the step density :math:`1/h(t)` the step counter is
    :math:`\\sigma(t) = \\int_0^t ds/h(s) = \\ln(1 + r t/h_0)/r`; each output interval
    :math:`[t_a, t_b]` gets an even number :math:`n \\ge \\sigma(t_b) - \\sigma(t_a)` of steps, uniform
    in :math:`\\sigma`, :math:`t_j = \\sigma^{-1}(\\sigma_a + j(\\sigma_b - \\sigma_a)/n)` with
    :math:`\\sigma^{-1}(s) = h_0(e^{rs} - 1)/r`. So the steps start at about ``first_step`` after the
    jump at ``t = 0``, grow by the factor :math:`e^{r\\,\\Delta\\sigma} \\le e^r \\approx 1 + r` per step
    (:math:`\\Delta\\sigma \\le 1`: the counts are rounded up), land on every output time, and
    every other step end (``times[1::2]``) is the same grading with twice the steps: the check run.
    Returns the step ends, ``t = 0`` excluded.
    """
    r, h0 = float(ratio), float(first_step)
    if not r > 0 or not h0 > 0:
        raise ValueError(f"graded steps need ratio > 0 and first_step > 0, got ratio={ratio!r}, first_step={first_step!r}")
    sigma = lambda t: np.log1p(r * np.asarray(t, dtype=float) / h0) / r  # noqa: E731
    ends, t_a = [], 0.0
    for t_b in output_times:
        s_a, s_b = float(sigma(t_a)), float(sigma(t_b))
        n = 2 * max(1, math.ceil((s_b - s_a) / 2 - 1e-9))
        s = s_a + (s_b - s_a) * np.arange(1, n + 1) / n
        t = h0 * np.expm1(r * s) / r
        t[-1] = t_b
        ends.append(t)
        t_a = t_b
    return np.concatenate(ends)


def bdf_coefficients(times: FloatArray) -> FloatArray:
    """Variable-step BDF weights: :math:`\\dot T(t_0) \\approx \\sum_j \\alpha_j T(t_j)` for ``times`` ``t_0 > t_1 > ...``.

    :math:`\\alpha_j = \\ell_j'(t_0)`, the derivatives of the Lagrange basis on the ``q + 1`` points
    (Hairer, Norsett & Wanner, *Solving ODEs I*, III.5): :math:`\\alpha_0 = \\sum_{m>0} 1/(t_0 - t_m)`
    and, for :math:`j > 0`, :math:`\\alpha_j = \\prod_{m \\ne 0, j}(t_0 - t_m) / \\prod_{m \\ne j}(t_j - t_m)`.
    Exact for polynomials of degree ``q``: the BDF of order ``q``.
    """
    t = np.asarray(times, dtype=float)
    q = t.size - 1
    alpha = np.empty(q + 1)
    alpha[0] = np.sum(1.0 / (t[0] - t[1:]))
    for j in range(1, q + 1):
        others = np.delete(np.arange(q + 1), [0, j])
        alpha[j] = np.prod(t[0] - t[others]) / np.prod(t[j] - np.delete(t, j))
    return alpha


def extrapolate(times: FloatArray, states: list[FloatArray], t: float) -> FloatArray:
    """The polynomial through ``(times[i], states[i])`` at ``t``: the Newton predictor."""
    w = np.array([np.prod([(t - times[m]) / (times[j] - times[m]) for m in range(len(times)) if m != j])
                  for j in range(len(times))])
    return np.tensordot(w, np.asarray(states), axes=1)


class _GradedBdf(FemDolfinx):
    """``fem-dolfinx``'s mesh, space, data and Newton solver with variable-step BDF on given step ends.

    Only for :func:`dolfinx_reference`; not registered. The residual of a step to :math:`t_{n+1}` is

    .. math:: R(T; v) = \\int c\\,\\Big(\\sum_{j=0}^{q}\\alpha_j T^{n+1-j}\\Big) v
              + \\int k(T)\\nabla T\\cdot\\nabla v - L^{n+1}(v), \\qquad T^{n+1} = T,

    with :func:`bdf_coefficients` on the last ``q + 1`` step ends; the order rises from 1 (backward
    Euler: L-stable right after the jump at ``t = 0``) by one per step up to ``order``. Every
    step, linear problems included, is a Newton solve (PETSc SNES) started from the extrapolated
    history. The solver ``fem-dolfinx`` itself is unchanged.
    """

    MAX_ORDER = 5

    def setup(self, problem: Problem, resolution: int, order: int = 3, **params: Any) -> None:
        if not 1 <= int(order) <= self.MAX_ORDER:
            raise ValueError(f"BDF order={order!r} must be 1..{self.MAX_ORDER}")
        self.order = int(order)
        super().setup(problem, resolution, **params)

    def _compile_linear(self) -> Any:  # every problem takes the Newton path here
        return self._compile_nonlinear()

    def _compile_nonlinear(self) -> Any:
        import ufl
        from dolfinx import fem
        from petsc4py import PETSc

        msh, V, dx = self.msh, self.V, self.dx
        v = ufl.TestFunction(V)
        c = fem.Constant(msh, PETSc.ScalarType(self.problem.material.heat_capacity))
        conductivity = self.problem.material.conductivity
        k = conductivity if callable(conductivity) else (lambda T: fem.Constant(msh, PETSc.ScalarType(conductivity)))
        self.alpha = [fem.Constant(msh, PETSc.ScalarType(0.0)) for _ in range(self.order + 1)]
        self.history = [fem.Function(V, name=f"T_{j}") for j in range(1, self.order + 1)]
        u = self.u
        rate = self.alpha[0] * u + sum(a * w for a, w in zip(self.alpha[1:], self.history))
        R = c * rate * v * dx + k(u) * ufl.inner(ufl.grad(u), ufl.grad(v)) * dx
        if self.has_load:
            R = R - self._load(self.f_new, self.q_new, v)
        fem.form(R)
        fem.form(ufl.derivative(R, u))
        return R

    def solve_at(self, ends: FloatArray) -> tuple[FloatArray, dict[str, int]]:
        """March through the step ends ``ends``; the owned DOF values at the output times and counters."""
        problem = self.problem
        out_index = {float(t): i for i, t in enumerate(problem.output_times)}
        self.u.x.array[:] = problem.initial_values(self.x_local)
        times, states = [0.0], [self.u.x.array.copy()]
        values = np.empty((len(problem.output_times), self.n_dofs))
        iterations = 0
        for n, t in enumerate(np.asarray(ends, dtype=float)):
            q = min(self.order, n + 1)
            past = np.array(times[-q:][::-1])
            alpha = bdf_coefficients(np.concatenate(([t], past)))
            for j, a in enumerate(self.alpha):
                a.value = alpha[j] if j <= q else 0.0
            for j, w in enumerate(self.history):
                w.x.array[:] = states[-1 - j] if j < q else 0.0
            if self.has_load:
                self._set_loads(float(t), self.f_new, self.q_new)
            self.u.x.array[:] = extrapolate(past, states[-q:][::-1], t) if n > 0 else states[-1]
            if self.bcs:
                self._set_dirichlet(float(t))
                self.u.x.array[self.dirichlet_dofs] = self.g.x.array[self.dirichlet_dofs]
            self.newton.solve()
            snes = self.newton.solver
            reason, its = snes.getConvergedReason(), snes.getIterationNumber()
            if reason <= 0:
                raise ConvergenceError(f"dolfinx reference: Newton did not converge in the BDF{q} step to t={t:g} "
                                       f"(step {t - past[0]:g}) after {its} iterations (SNES reason {reason})")
            iterations += its
            times.append(float(t))
            states.append(self.u.x.array.copy())
            del times[: -self.order], states[: -self.order]
            i = out_index.get(float(t))
            if i is not None:
                values[i] = self._gather(self.u.x.array[: self.n_owned])
        counters = {"steps": len(ends), "dofs": int(self.n_dofs), "newton_iterations": iterations}
        return values, counters


# -- DOLFINx as the reference ----------------------------------------------------------------------
#: Bump when the reference computation changes, so that cached references are recomputed.
REFERENCE_VERSION = "3"
#: Default reference resolution (points along the shortest edge) per dimension, before the refinement.
REFERENCE_RESOLUTION: dict[int, int] = {1: 401, 2: 81, 3: 21}
REFERENCE_DT = 1e-4
#: Graded stepping (nonlinear problems): BDF order, growth of the step per step, first step / h^2.
REFERENCE_BDF_ORDER = 4
REFERENCE_RATIO = 0.0125
REFERENCE_FIRST_STEP_FACTOR = 1e-3
STEPPINGS = ("auto", "graded", "uniform")
_reference_memory: dict[str, ReferenceField] = {}


def reference_cache_dir() -> Path:
    """``$HEATBENCH_CACHE`` or ``~/.cache/heatbench``: where references are kept as ``.npz``."""
    return Path(os.environ.get("HEATBENCH_CACHE") or Path.home() / ".cache" / "heatbench")


@dataclass(frozen=True, eq=False)
class ReferenceField:
    """A fine DOLFINx run as a field ``(x, t) -> values`` at the problem's output times.

    The nodal values of the Lagrange ``degree`` field on the structured grid of interval,
    quadrilateral or hexahedron cells (nodes every ``h`` per axis from ``lower``, cells of size
    ``degree * h``), evaluated by :func:`q_grid_evaluate`: exactly the DOLFINx function, with
    numpy only.

    Attributes
    ----------
    resolution, degree, dt, theta
        The settings of the run that gives the values (``dt`` is the largest step; ``theta``
        is NaN for graded BDF stepping).
    stepping, bdf_order, ratio, first_step, steps
        ``"uniform"`` (theta scheme with step ``dt``) or ``"graded"`` (variable-step BDF of
        ``bdf_order`` on :func:`graded_times` with ``ratio`` and ``first_step``); ``steps`` taken.
    estimated_error
        Max-norm difference, over the output times and the nodes of this run (:func:`_difference`),
        between this run and the check run with ``(resolution + 1) / 2`` points and half the steps
        (twice ``dt``, or every other graded step end): a conservative estimate of the error
        of this field (it is about that of the check run).
    estimated_errors
        The same per output time.
    """

    times: FloatArray
    tables: FloatArray  # (len(times), *nodes per axis)
    lower: tuple[float, ...]
    h: tuple[float, ...]
    resolution: int
    degree: int
    dt: float
    theta: float
    estimated_error: float
    estimated_errors: FloatArray = field(default_factory=lambda: np.zeros(0))
    stepping: str = "uniform"
    bdf_order: int = 0
    ratio: float = 0.0
    first_step: float = 0.0
    steps: int = 0

    @property
    def description(self) -> str:
        nodes = "x".join(str((n - 1) // self.degree + 1) for n in self.tables.shape[1:])
        if self.stepping == "graded":
            dt = (f"graded dt (BDF{self.bdf_order}, {self.first_step:.2g} after t = 0 growing by "
                  f"{100 * self.ratio:.3g}% a step to {self.dt:.2g}, {self.steps} steps)")
        else:
            scheme = "Crank-Nicolson" if self.theta == 0.5 else f"theta={self.theta:g}"
            dt = f"dt={self.dt:g}, {scheme}"
        return (f"DOLFINx P{self.degree} reference, {nodes} nodes, {dt}, "
                f"estimated error {self.estimated_error:.2g}")

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        x = np.asarray(x, dtype=float).reshape(len(self.lower), -1)
        i = int(np.argmin(np.abs(self.times - t)))
        if abs(self.times[i] - t) > 1e-9 * max(1.0, abs(t)):
            if t == 0.0:
                raise ValueError("the DOLFINx reference is not stored at t = 0; use the problem's initial data")
            raise ValueError(f"the DOLFINx reference has no output time {t} (it has {', '.join(map(str, self.times))})")
        return q_grid_evaluate(self.tables[i], self.lower, self.h, x, self.degree)


def q_grid_evaluate(
    table: FloatArray, lower: tuple[float, ...], h: tuple[float, ...], x: FloatArray, degree: int = 2
) -> FloatArray:
    """Evaluate the tensor-product Lagrange field of ``degree`` 1 or 2 with nodal ``table`` at ``x``.

    Degree 2 is :func:`q2_grid_evaluate`; degree 1 is multilinear interpolation with weights
    :math:`1-\\xi,\\ \\xi` on the nodes :math:`e, e+1`.
    """
    if degree == 2:
        return q2_grid_evaluate(table, lower, h, x)
    x = np.asarray(x, dtype=float).reshape(len(lower), -1)
    from scipy.interpolate import RegularGridInterpolator

    axes = [lo + hd * np.arange(n) for lo, hd, n in zip(lower, h, table.shape)]
    lo, up = np.array([a[0] for a in axes])[:, None], np.array([a[-1] for a in axes])[:, None]
    return RegularGridInterpolator(axes, table)(np.clip(x, lo, up).T)


def _grid_table(
    points: FloatArray, values: FloatArray, domain: Box, resolution: int, degree: int
) -> tuple[FloatArray, tuple[float, ...]]:
    """Nodal ``values`` (m, DOFs) at ``points`` on the structured node grid: ``(tables (m, *shape), spacing)``."""
    cells = [s - 1 for s in domain.grid_shape(resolution)]
    spacing = tuple(length / (n * degree) for length, n in zip(domain.lengths, cells))
    shape = tuple(n * degree + 1 for n in cells)
    idx = tuple(np.rint((points[d] - domain.lower[d]) / spacing[d]).astype(np.intp) for d in range(domain.dim))
    flat = np.ravel_multi_index(idx, shape)
    if np.unique(flat).size != int(np.prod(shape)) or flat.size != int(np.prod(shape)):
        raise RuntimeError("the reference DOFs do not fill the structured node grid")
    tables = np.empty((values.shape[0], int(np.prod(shape))))
    tables[:, flat] = values
    return tables.reshape((-1, *shape)), spacing


def _difference(
    fine: FloatArray, h_fine: tuple[float, ...], coarse: FloatArray, lower: tuple[float, ...], degree: int
) -> FloatArray:
    """Max-norm difference per output time of two grid fields, at the nodes of the finer one.

    The coarser field (twice the node spacing) is evaluated by :func:`q_grid_evaluate` at every
    node of the finer one: its nodes, and in between them where its interpolation error is
    largest (for P2 a quarter and three quarters into each cell), so that the nodal
    superconvergence of Lagrange elements does not hide the error between the nodes.
    """
    axes = [lo + hd * np.arange(n) for lo, hd, n in zip(lower, h_fine, fine.shape[1:])]
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")])
    h_coarse = tuple(2.0 * hd for hd in h_fine)
    return np.array([np.max(np.abs(f.ravel() - q_grid_evaluate(c, lower, h_coarse, x, degree)))
                     for f, c in zip(fine, coarse)])


def _reference_run(problem: Problem, resolution: int, **params: Any) -> tuple[FloatArray, tuple[float, ...]]:
    """Run :class:`FemDolfinx` (default cells) and return its values on the structured node grid."""
    solver = FemDolfinx()
    solver.setup(problem, resolution, cell="auto", **params)
    sol = solver.solve()
    return _grid_table(sol.points, sol.values, problem.domain, resolution, params.get("degree", 1))


def _graded_run(
    problem: Problem, resolution: int, ends: FloatArray, order: int, degree: int
) -> tuple[FloatArray, tuple[float, ...]]:
    """Run :class:`_GradedBdf` on the step ends ``ends``; its values on the structured node grid."""
    solver = _GradedBdf()
    solver.setup(problem, resolution, order=order, cell="auto", degree=degree)
    values, _ = solver.solve_at(ends)
    points = solver._gather(solver.x_local[:, : solver.n_owned])
    return _grid_table(points, values, problem.domain, resolution, degree)


@register_reference("dolfinx")
def dolfinx_reference(
    problem: Problem,
    resolution: int | None = None,
    degree: int = 2,
    dt: float | None = None,
    theta: float = 0.5,
    startup_steps: int = 2,
    stepping: str = "auto",
    order: int = REFERENCE_BDF_ORDER,
    ratio: float = REFERENCE_RATIO,
    first_step: float | None = None,
    cache: bool = True,
) -> ReferenceField:
    """A fine DOLFINx run of ``problem`` as a reference field, with its own error estimate.

    Two runs of Lagrange ``degree`` (P2) on interval / quadrilateral / hexahedron cells: the
    field is the run with ``resolution`` points, the check run has ``(resolution + 1) / 2`` points
    and half the steps; ``estimated_error`` is their max difference at the field's nodes (the
    check run evaluated between its own nodes too, :func:`_difference`) over all output times:
    about the error of the check run, so conservative for the field (P2 in space, order >= 2 in
    time: 4-16 times smaller).

    ``stepping``:

    * ``"graded"`` (``"auto"`` for k(T)): variable-step BDF of ``order`` (:class:`_GradedBdf`,
      backward Euler first, one order more per step) on :func:`graded_times`: the first step
      ``first_step`` (default :data:`REFERENCE_FIRST_STEP_FACTOR` * (node spacing)^2, far below
      the time scale of the finest mode, so the jump of the data at ``t = 0`` is resolved), then
      steps growing by the factor ``1 + ratio``, :math:`h \\approx h_0 + r\\,t`, so that every
      step has the same relative accuracy; the check run takes every other step end. Every step
      is a Newton solve.
    * ``"uniform"`` (``"auto"`` for constant k): the theta scheme of ``fem-dolfinx``
      (``theta`` 0.5 Crank-Nicolson, Rannacher start-up of ``startup_steps`` steps) with step
      ``dt`` (default :data:`REFERENCE_DT` / 2), the check run with ``2 dt``; one factorisation.

    Defaults: ``resolution`` = 2 * :data:`REFERENCE_RESOLUTION` - 1 (801 points in 1D, 161 in 2D,
    41 in 3D). The result is cached in memory and as ``.npz`` under :func:`reference_cache_dir`
    (written by MPI rank 0), keyed by the problem's fingerprint (callables by source and closure
    values) and these settings.
    """
    from comparison.harness import problem_fingerprint

    if stepping not in STEPPINGS:
        raise ValueError(f"dolfinx reference: stepping={stepping!r} is not one of {', '.join(STEPPINGS)}")
    graded = stepping == "graded" or (stepping == "auto" and not problem.is_linear)
    fine_resolution = int(resolution) if resolution is not None else 2 * REFERENCE_RESOLUTION[problem.dim] - 1
    if fine_resolution < 3 or fine_resolution % 2 == 0:
        raise ValueError(
            f"dolfinx reference: resolution={resolution!r} must be odd and at least 3 (checked against (N + 1) / 2)"
        )
    coarse_resolution = (fine_resolution + 1) // 2
    if graded:
        spacing = min(problem.domain.lengths) / (fine_resolution - 1)
        h0 = float(first_step) if first_step is not None else REFERENCE_FIRST_STEP_FACTOR * spacing**2
        ends = graded_times(tuple(problem.output_times), float(ratio), h0)
        fine_dt = float(np.max(np.diff(np.concatenate(([0.0], ends)))))
        settings = ["graded", str(int(order)), repr(float(ratio)), repr(h0)]
    else:
        fine_dt = float(dt) if dt is not None else REFERENCE_DT / 2
        settings = ["uniform", repr(fine_dt), repr(float(theta)), str(int(startup_steps))]
    key_text = "|".join([REFERENCE_VERSION, problem_fingerprint(problem), str(fine_resolution), str(degree), *settings])
    key = hashlib.sha256(key_text.encode()).hexdigest()[:20]
    if cache and key in _reference_memory:
        return _reference_memory[key]
    stem = re.sub(r"[^\w.=,()-]+", "_", problem.name)
    path = reference_cache_dir() / "dolfinx-reference" / f"{stem}-{key}.npz"
    common: dict[str, Any] = dict(lower=tuple(problem.domain.lower), resolution=fine_resolution, degree=int(degree),
                                  dt=fine_dt)
    if graded:
        common.update(theta=math.nan, stepping="graded", bdf_order=int(order), ratio=float(ratio), first_step=h0,
                      steps=int(ends.size))
    else:
        steps = sum(1 for _ in rannacher_steps(time_steps(tuple(problem.output_times), fine_dt), int(startup_steps), theta))
        common.update(theta=float(theta), steps=steps)
    ref = None
    if cache and path.exists():
        try:
            with np.load(path) as data:
                ref = ReferenceField(times=data["times"], tables=data["tables"], h=tuple(data["h"]),
                                     estimated_error=float(data["estimated_error"]),
                                     estimated_errors=data["estimated_errors"], **common)
        except Exception:  # a damaged cache file is recomputed
            ref = None
    if ref is None:
        if graded:
            fine, h_fine = _graded_run(problem, fine_resolution, ends, int(order), int(degree))
            coarse, _ = _graded_run(problem, coarse_resolution, ends[1::2], int(order), int(degree))
        else:
            run = dict(degree=int(degree), theta=float(theta), startup_steps=int(startup_steps))
            fine, h_fine = _reference_run(problem, fine_resolution, dt=fine_dt, **run)
            coarse, _ = _reference_run(problem, coarse_resolution, dt=2 * fine_dt, **run)
        errors = _difference(fine, h_fine, coarse, tuple(problem.domain.lower), int(degree))
        times = np.asarray(problem.output_times, dtype=float)
        ref = ReferenceField(times=times, tables=fine, h=h_fine, estimated_error=float(errors.max()),
                             estimated_errors=errors, **common)
        if cache and _mpi_rank() == 0:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez_compressed(tmp, times=times, tables=fine, h=np.asarray(h_fine),
                                estimated_error=ref.estimated_error, estimated_errors=errors)
            os.replace(tmp, path)
    if cache:
        _reference_memory[key] = ref
    return ref


def _mpi_rank() -> int:
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    return MPI.COMM_WORLD.rank
