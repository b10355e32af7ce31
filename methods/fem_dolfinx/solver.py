"""The solver ``fem-dolfinx``: DOLFINx 0.11 Lagrange P1/P2 with the theta scheme.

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

On the meshes of :func:`~methods.fem_dolfinx.mesh.structured_mesh` ``fem-dolfinx`` and
``fem-skfem`` solve the same discrete system on intervals, quadrilaterals and triangles.
(``fem-skfem`` integrates the source and the fluxes at quadrature points instead of
interpolating them; for data in the FE space, constants for instance, the loads agree exactly,
otherwise they differ by the interpolation error, :math:`O(h^{p+1})`.)

The initial state is the interpolant of the initial field at every DOF, Dirichlet DOFs
included (as in ``fem-skfem``); the Dirichlet values enter from the first step on.

MPI: everything works on a distributed mesh (``mpiexec -n P``); the :class:`~comparison.Solution`
holds the owned DOFs of all ranks gathered in global DOF order, identical on every rank, and
:meth:`~comparison.Solution.evaluate` is a collective point evaluation whose result is returned
on every rank.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from comparison.problem import Dirichlet, Problem
from comparison.registry import register_solver
from comparison.solution import Solution
from comparison.solver import ParameterError

from ..fem_common import CELL_CHOICES, CELLS, LagrangeFem
from ..schedule import rannacher_steps, time_steps
from .mesh import DIAGONALS, PointEvaluator, structured_mesh

FloatArray = npt.NDArray[np.float64]

#: Options prefix of the PETSc objects of this solver.
_PREFIX = "heatbench_fem_dolfinx_"


class ConvergenceError(RuntimeError):
    """A nonlinear time step did not converge."""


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
        Who factorises: ``"auto"`` is PETSc's own sparse LU (nested-dissection ordering) on one
        process and MUMPS on several (``benchmarks/bench_fem_dolfinx.py --lu-package`` compares them).
    linear_tol : float
        Relative residual tolerance of CG.
    nonlinear_tol : float
        A Newton step has converged when the max-norm of its update is at most
        ``nonlinear_tol * max(1, |T|_max)`` (the criterion of ``fem-skfem``).
    max_iterations : int
        Newton iterations allowed per time step; a step that needs more raises
        :class:`ConvergenceError`.

    Counters (:data:`comparison.records.COUNTERS`): ``steps``, ``dofs``, ``nnz`` (of the system
    matrix), ``factorizations``, ``nonlinear_iterations`` (Newton's, summed over the steps) and,
    for k(T), ``nonlinear_solver`` (``"newton"``); besides them ``cells`` and ``mpi_size``.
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

    def dof_points(self) -> FloatArray:
        """The coordinates of the owned DOFs of all ranks in global DOF order, shape ``(dim, n_dofs)``."""
        return self._gather(self.x_local[:, : self.n_owned])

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
        counters: dict[str, Any] = {
            "steps": steps,
            "dofs": int(self.n_dofs),
            "cells": int(self.msh.topology.index_map(self.msh.topology.dim).size_global),
            "nnz": nnz,
            "nonlinear_iterations": iterations,
            "factorizations": len(self._systems) if linear else iterations,
            "mpi_size": int(self.comm.size),
        }
        if not linear:
            counters["nonlinear_solver"] = "newton"
        return Solution(
            points=self.dof_points(),
            times=np.asarray(problem.output_times),
            values=values,
            counters=counters,
            interpolator=PointEvaluator(self.V, problem.domain),
        )

