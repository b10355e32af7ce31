"""The solver ``efg``: element-free Galerkin for transient heat conduction.

:class:`EFGSolver` composes the MLS shape functions (:mod:`.mls`), the Gauss cells
(:mod:`.quadrature`) and the cell-by-cell assembly (:mod:`.assembly`): weak form
``int rho c T' v + int k grad T . grad v = int s v + int_{Gamma_q} q v``, essential
conditions by Lagrange multipliers (default) or by penalty, the theta scheme or BDF2 in time
on the FEM solvers' schedule (:func:`methods.fem_common.march`). On a box the background
cells are the nodal grid's; on any other domain (:mod:`comparison.geometry`) they are the
triangles of its gmsh mesh, the nodes by default that mesh's nodes, and the boundary terms
are integrated along its boundary facets.

Choices beyond method-spec 3.5 (each a parameter):

* multipliers integrated along the Dirichlet sides (piecewise linear per side), not
  collocated at the boundary nodes: point collocation fails the patch test by ~1e-3. At a
  corner between two Dirichlet sides the two corner hats are merged into their
  neighbours (they are nearly dependent) and the corner is collocated once where the data
  are continuous there (not at the plate's 500/100 corners);
* the linear VCI correction on top of the 4 x 4 Gauss cells, for the same reason
  (``integration="gauss"`` is the paper's plain EFG);
* on a meshed domain the multipliers are piecewise constant on the Dirichlet facets (a
  facet's normal flux of a linear field is constant there, a hat space cannot follow its
  jumps from facet to facet: the patch test needs the constants);
* convection as a boundary mass ``int h phi_I phi_J`` and load ``int h T_amb phi_I``,
  radiation by Newton on ``int eps sigma (T^4 - T_amb^4) phi_I`` along the facets;
* initial parameters from ``u^h(x_I) = T_0(x_I)`` at the nodes (``Phi a = T_0``);
* reported ``values`` are ``u^h(x_I)``, ``coefficients`` the parameters ``a_J``.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg.lapack import dgetrf, dgetrs
from scipy.spatial import cKDTree

from comparison.problem import SIDE_NAMES, Box, Dirichlet, Neumann, Problem, same_at_time_probes
from comparison.registry import register_solver
from comparison.solution import Solution
from comparison.solver import ParameterError, Solver
from comparison.timestep import fixed_step, implicit_step

from ..fem_common import TIME_INTEGRATORS, march
from ..linalg import largest_modulus
from .assembly import CellPattern, SparseSum, SumPattern, assemble_cells, cell_blocks, sum_sparse
from .mls import BASES, SUPPORTS, WEIGHTS, hat_functions, mls_shape_functions, pad_neighbours, query_neighbours, shape_matrix
from .ordering import ORDERINGS, factorize, system_order
from .quadrature import gauss_cells, gauss_grid, segment_points, triangle_cells, vci_correction

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

#: Evaluation points per batch: bounds the memory of the padded (n, K, m) arrays.
CHUNK = 8192
#: Largest system of a k(T) iteration factorised dense. Measured (LU and one solve): LAPACK 12,
#: 43 and 60 us at 43, 83 and 100 unknowns, SuperLU 60 and 71 us at 43 and 83 (its set-up and
#: ordering dominate), 103 us at 163 where LAPACK takes 0.2-0.9 ms.
DENSE_MAX = 100
#: Largest number of entries of the maps that reassemble K(a) and the Newton term from the
#: values at the Gauss points (:class:`PointMaps`, about 12 bytes an entry); above it the blocks
#: are summed cell by cell at every iteration instead.
MAP_ENTRIES = 1 << 22


def _lu(A: sp.spmatrix) -> Any:
    """SuperLU of ``A`` with the minimum-degree ordering of ``A^T A``: the nodal interpolation
    matrix ``Phi`` of the initial values, solved once (the systems of the steps take the
    ``ordering`` parameter's, :meth:`EFGSolver._factorize`)."""
    return spla.splu(sp.csc_matrix(A), permc_spec="MMD_ATA")


class DenseLU:
    """LAPACK's LU with partial pivoting of a dense matrix (overwritten), solved like SuperLU's factors."""

    def __init__(self, A: FloatArray) -> None:
        self.lu, self.piv, info = dgetrf(A, overwrite_a=True)
        if info > 0:
            raise RuntimeError("Factor is exactly singular")  # SuperLU's message

    def solve(self, b: FloatArray) -> FloatArray:
        return dgetrs(self.lu, self.piv, b)[0]


class PointMaps(NamedTuple):
    r"""The Gauss points of all cells (batch after batch, cell-major) and the linear maps that
    reassemble the k(T) matrices from values there, on the cell pattern (:class:`CellPattern`).

    With ``psi = grad phi + xi`` the (VCI-corrected) test gradients, ``u`` and ``grad u`` at
    the points from ``fields @ a`` and ``s_d = w dk/dT(x, u) d_d u`` (``s`` of shape ``(dim, n_q)``):
    ``K(a).data = conduction @ (w k(x, u))``, ``(K(a) + N(a)).data = tangent @ [w k, s.ravel()]``
    and ``N(a) a = tests_T @ (s u).ravel()``.
    """

    points: FloatArray  #: (dim, n_q)
    weights: FloatArray  #: (n_q,)
    fields: sp.csr_matrix  #: ((1 + dim) n_q, n): u_q, then d_d u_q at row (1 + d) n_q + q
    tests_T: sp.csr_matrix  #: (n, dim n_q): psi_d,I(x_q) at column d n_q + q
    conduction: sp.csr_matrix  #: (nnz, n_q): sum_d psi_d,I d_d phi_J at (IJ), q
    tangent: sp.csr_matrix  #: (nnz, (1 + dim) n_q): conduction, then psi_d,I phi_J at (IJ), (1 + d) n_q + q


@register_solver
class EFGSolver(Solver):
    """Element-free Galerkin: MLS shape functions, Gauss quadrature on background cells.

    Parameters (``self.parameters``)
    ------------------------------
    basis : "linear" | "quadratic"
        MLS polynomial basis.
    weight : "cubic" | "quartic" | "gaussian"
        Weight function (:func:`weight_function`).
    support : "rectangular" | "circular"
        Tensor-product or circular supports.
    d_max : float or None
        Support size ``d_mI = d_max c_I`` in units of the nodal spacing ``c_I`` (the grid
        spacing, also for irregular nodes). None: 2.0 for the linear basis (spec), 3.0 for
        the quadratic one (2.0 leaves only 2 x 2 nodes at a corner, too few for 6 monomials).
    quad_order : int
        Gauss points per axis and background cell (one cell per nodal cell on a box), and on a
        boundary facet. A gmsh triangle holds about half a node (0.43 dx^2): it takes the
        conical product rule with ``quad_order - 1`` points per direction (:func:`triangle_rule`,
        degree ``2 quad_order - 3``; 9 points at the default, about 21 per node against the
        box's 16). Measured on the manufactured disk (N = 9-33): the degree-7 rule (16 points)
        changes the L2 errors by less than 0.5% with VCI, and costs 1.7 times the set-up.
    integration : "vci" | "gauss"
        Gauss quadrature with the linear variationally consistent correction of the
        test-function gradients (:func:`vci_correction`, default), which makes the
        discrete divergence theorem, hence the linear patch test, exact; or plain Gauss
        quadrature (the paper's EFG). Plain 4 x 4 Gauss misses the patch test by its
        quadrature error (~3e-5 at 11 x 11 nodes) and loses the L2 order on fine node sets
        (1D: 1.7, then 1.5), because MLS integrands are rational, not polynomial.
    bc : "lagrange" | "penalty"
        Essential conditions by Lagrange multipliers or by penalty.
    multipliers : "boundary" | "nodes"
        Where the constraints act. "boundary": multipliers piecewise linear along each
        Dirichlet side (one hat per boundary node of the side; at a corner between two
        Dirichlet sides the corner's hats are merged into their neighbours' and, where the
        two sides' data are continuous, the corner is collocated once, ``u^h = g``),
        the constraint ``int_side N_b (u^h - g) ds = 0`` integrated by Gauss on the
        segments between boundary nodes; this multiplier space holds the constant flux of a
        linear field, so the patch test is passed. "nodes": ``u^h(x_b) = g(x_b)``
        collocated at the boundary nodes (Dirichlet wins at corners). On a meshed domain,
        "boundary" is one multiplier per Dirichlet facet, constant on it:
        ``int_facet (u^h - g) ds = 0``.
    penalty : float
        ``beta = penalty * max|K_ij|`` for ``bc="penalty"``: adds ``beta C^T C`` to the
        matrix and ``beta C^T g`` to the right-hand side, ``C`` the constraint rows above.
    ordering : "nested-dissection" | "mmd_ata" | "colamd"
        SuperLU's fill-reducing order of the sparse systems (:mod:`.ordering`): a geometric
        nested dissection of the nodes, the multipliers last (default; fill ``O(n log n)`` in
        2D), or SuperLU's minimum-degree orderings of ``A^T A`` or COLAMD. On the plate
        (101-201 nodes a side) nested dissection fills 20-30 % less than ``mmd_ata`` and
        solves a step 1.2-1.9 times faster (``benchmarks/bench_efg.py``).
    dt, theta
        Time step (a number, "auto" or a rule "C*dx^p") and theta-scheme weight (1 backward
        Euler, 0.5 Crank-Nicolson).
    time_integrator : "theta" | "bdf2"
        The theta scheme, or BDF2 at the constant step ``dt`` (``theta`` not used), started by
        one backward-Euler step or by the Rannacher half steps, variable-step after a step
        shortened onto an output time: the FEM solvers' schedule, :func:`methods.fem_common.march`
        (BDF2 as a backward-Euler step from a lagged state, :class:`methods.fem_common.Step`).
    rannacher_steps : int
        Rannacher start-up (Numer. Math. 43 (1984) 309): the first ``rannacher_steps`` steps
        are each taken as two backward-Euler half steps; 0: none. Keeps Crank-Nicolson second
        order after non-smooth data (initial and boundary data that disagree).
    nonlinear_solver : "newton" | "picard", nonlinear_tol, max_iterations
        Per step for ``k(T)``: stop when ``max|delta a| <= tol * max(1, max|a|)``.
    distribution, gamma, seed
        ``"auto"`` (default): the regular grid on a box, the nodes of the domain's gmsh mesh
        elsewhere. ``"regular"``, ``"irregular"`` (method-spec 4.1 on a box, ``gamma``,
        ``seed``) and, off the box, ``"poisson"``: the particle sets of
        :func:`methods.particles.particleset.particle_set` (off the box: the lattice clipped
        to the domain plus boundary particles, jittered, or blue noise), the nodes the
        particle methods use. ``"mesh"``: the gmsh mesh's nodes (on a 2D box, those of a
        gmsh mesh of the box; the background cells stay the grid's). The background
        triangles off the box are always the mesh's, whatever the nodes.

    Counters (:data:`comparison.records.COUNTERS`): ``steps``, ``dofs`` (the nodes), ``nnz`` (of
    the capacity matrix), ``factorizations`` and, for k(T), ``nonlinear_iterations`` (summed over
    the steps) and ``nonlinear_solver``; besides them ``nodes``, ``multipliers``,
    ``quadrature_points`` and ``neighbours_max``.
    """

    name = "efg"
    family = "meshless-galerkin"
    dirichlet = "weak"  # multipliers integrated along the sides (the default) meet g in the mean, not at nodes
    description = "element-free Galerkin (MLS, Gauss cells, Lagrange multipliers), Belytschko-Lu-Gu 1994"
    parameters: dict[str, Any] = {
        "basis": "linear",
        "weight": "cubic",
        "support": "rectangular",
        "d_max": None,
        "quad_order": 4,
        "integration": "vci",
        "bc": "lagrange",
        "multipliers": "boundary",
        "penalty": 1e6,
        "ordering": "nested-dissection",
        "dt": "auto",
        "theta": 1.0,
        "time_integrator": "theta",
        "rannacher_steps": 0,
        "nonlinear_solver": "newton",
        "nonlinear_tol": 1e-10,
        "max_iterations": 50,
        "distribution": "auto",
        "gamma": 0.5,
        "seed": 0,
    }
    choices = {
        "basis": BASES,
        "weight": WEIGHTS,
        "support": SUPPORTS,
        "integration": ("gauss", "vci"),
        "bc": ("lagrange", "penalty"),
        "ordering": ORDERINGS,
        "multipliers": ("boundary", "nodes"),
        "nonlinear_solver": ("newton", "picard"),
        "distribution": ("auto", "regular", "irregular", "mesh", "poisson"),
        "time_integrator": TIME_INTEGRATORS,
    }
    #: Every condition and material of the problem model, on every 2D domain (comparison.geometry).
    features = frozenset({
        "convection", "radiation", "flux-sum", "k(x)", "heat-capacity(x)", "regions",
        "domain:disk", "domain:annulus", "domain:polygon", "domain:gmshdomain",
    })

    def expected_order(self, problem: Problem, params: Mapping[str, Any] | None = None) -> float | None:
        """L2 order ``p + 1``: 2 for the linear basis, 3 for the quadratic one; 1 with regions.

        MLS functions are smooth across a material interface, where the solution's gradient
        jumps: without an enrichment of the kink (Krongauz & Belytschko, IJNME 41 (1998) 1215)
        the error there is first order (measured 1.0 on the composite slab, 1.06 on a
        disk with a core)."""
        if problem.regions:
            return 1.0
        return 3.0 if self.given(params)["basis"] == "quadratic" else 2.0

    def supports(self, problem: Problem) -> tuple[bool, str | None]:
        if problem.dim == 3:
            return False, "efg: 3D not supported (K^2 = 4096 matrix entries per Gauss point, 64 per cell)"
        if problem.dim == 1 and self.params["distribution"] == "mesh":
            return False, "efg: distribution='mesh' needs a 2D domain (gmsh meshes surfaces)"
        return True, None

    # -- set-up ----------------------------------------------------------------------
    def setup(self, problem: Problem, resolution: int, **params: Any) -> None:
        p = self.bind(params)
        self._check(p, problem, resolution)
        self.problem = problem
        #: the step: as given, or for dt = "auto" the rule of comparison.timestep (fits any units)
        dx = problem.domain.spacing(resolution)
        self.dt = fixed_step(p["dt"], dx) or implicit_step(problem, dx)
        dom = problem.domain
        self.dim = problem.dim
        self.spacing = spacing = dom.spacing(resolution)
        #: the gmsh triangulation of a domain other than a box (background cells, facets), else None
        self.mesh = None if isinstance(dom, Box) else dom.mesh(resolution)
        if self.mesh is not None:
            edge = self._mean_edge(self.mesh)
            if not spacing / 1.5 <= edge <= 1.5 * spacing:  # a mesh file used as meshed: its own spacing
                self.spacing = spacing = edge
        axes: list[FloatArray] = []
        if self.mesh is None:
            axes = [np.linspace(lo, up, n) for lo, up, n in zip(dom.lower, dom.upper, dom.grid_shape(resolution))]
        self.nodes = nodes = self._nodes(problem, resolution, axes, p)
        self.n = n = nodes.shape[1]
        d_max = p["d_max"] if p["d_max"] is not None else (2.0 if p["basis"] == "linear" else 3.0)
        self.d_support = d_max * spacing
        self.tree = cKDTree(nodes.T)

        # values at the nodes: u^h(x_I) = sum_J phi_J(x_I) a_J
        self.Phi_nodes = shape_matrix(*self.shape(nodes, gradient=False)[:3], n)

        # flux parts: Gauss points on the boundary cells (box) or facets (mesh). Per part the
        # conditions of the load F(t) (Neumann; on a linear problem also convection's h T_amb),
        # of the Robin mass H (convection, linear problems) and of the nonlinear flux B(a, t).
        self._flux: list[tuple[str, FloatArray, FloatArray, sp.csr_matrix, tuple, tuple, tuple]] = []
        for side in problem.flux_sides:
            conds = problem.flux_conditions(side)
            if all(isinstance(c, Neumann) and not callable(c.flux) and float(c.flux) == 0.0 for c in conds):
                continue  # insulated
            xb, wb = self._part_points(side, axes, p["quad_order"])
            fixed = tuple(c for c in conds if not c.depends_on_T or problem.is_linear)
            robin = tuple(c for c in conds if c.depends_on_T and problem.is_linear)
            hot = tuple(c for c in conds if c.depends_on_T and not problem.is_linear)
            Phi_b = shape_matrix(*self.shape(xb, gradient=False)[:3], n)
            self._flux.append((side, xb, wb, Phi_b, fixed, robin, hot))
        self._nonlinear_flux = any(entry[6] for entry in self._flux)
        self._robin_cache: dict[float, sp.csr_matrix | None] = {}
        self._robin_constant = self._robin_is_constant(problem)

        if self.mesh is None:
            self._constraints(problem, axes, p)
        else:
            self._mesh_constraints(problem, p)
        self._g_fixed = self._constant_g(problem.t_end)

        neighbours = self._assemble(problem, axes, p)
        self._maps = None if self._pattern is None else self._point_maps()
        if self._maps is not None:
            self._batches = []  # the maps hold what the iterations need
        self._layout = None if self._pattern is None else self._system_layout()
        self._factors: dict[tuple[float, float], Any] = {}
        self._factorizations = 0
        self._order: IntArray | None = None  # the nested-dissection order of the systems' rows, once
        self._has_load = problem.has_source or any(entry[4] for entry in self._flux)
        self.counters = {
            "dofs": n,
            "nodes": n,
            "multipliers": self.C.shape[0] if p["bc"] == "lagrange" else 0,
            "quadrature_points": int(self._cells[1].size),
            "nnz": int(self.M.nnz),
            "neighbours_max": neighbours,
        }

    def _assemble(self, problem: Problem, axes: list[FloatArray], p: dict[str, Any]) -> int:
        """Capacity ``M``, conductivity ``K`` (VCI-corrected where asked) and the source's
        ``Phi_q``, cell batch by cell batch; returns the largest neighbour count of a cell.

        A varying ``rho c(x)``, ``k(x)`` or regions enter as weights ``w_q rho c(x_q)``,
        ``w_q k(x_q)`` at the Gauss points; a k(T) is evaluated at every iteration
        (:meth:`_conductivity`)."""
        n, dim = self.n, self.dim
        # domain quadrature: one background cell per nodal cell (box) or per triangle, in batches of cells
        if self.mesh is None:
            self._cells = gauss_cells(axes, p["quad_order"])
        else:
            self._cells = triangle_cells(self.mesh.points, self.mesh.cells, max(1, p["quad_order"] - 1))
        vci = p["integration"] == "vci"
        linear = not problem.has_nonlinear_conductivity  # K(a) = K: assembled once
        varying_c = bool(problem.regions) or any(m.varying_heat_capacity for m in problem.materials)
        varying_k = linear and (bool(problem.regions) or any(callable(m.conductivity) for m in problem.materials))
        M_sum, K_sum, G_sum = SparseSum((n, n)), SparseSum((n, n)), [SparseSum((n, n)) for _ in range(dim)]
        Phi_parts = []
        self._batches = []  # k(T): the shape functions, kept for reassembly
        divergence, volume = np.zeros((dim, n)), np.zeros(n)
        neighbours = 0
        for batch in self._cell_batches():
            idx_c, in_cell, w, idx, valid, phi, dphi, x = batch
            nc, nq = w.shape
            neighbours = max(neighbours, idx_c.shape[1])
            cellwise = (phi.reshape(1, nc, nq, -1), dphi.reshape(dim, nc, nq, -1))
            wc = w * problem.heat_capacity(x).reshape(nc, nq) if varying_c else w
            wk = w * problem.conductivity(np.zeros(x.shape[1]), x).reshape(nc, nq) if varying_k else w
            M_sum.add(assemble_cells(idx_c, in_cell, cellwise[0], cellwise[0], wc, n))
            if problem.has_source:
                Phi_parts.append(shape_matrix(idx, valid, phi, n))
            if linear:
                K_sum.add(assemble_cells(idx_c, in_cell, cellwise[1], cellwise[1], wk, n))
            else:
                self._batches.append(batch)
            if vci:
                flat, wv = idx[valid], np.broadcast_to(w.reshape(-1, 1), idx.shape)[valid]
                volume += np.bincount(flat, weights=wv, minlength=n)
                chi = valid.reshape(1, nc, nq, -1).astype(float)  # q in supp I
                for k in range(dim):  # loop over space dimensions
                    divergence[k] += np.bincount(flat, weights=wv * dphi[k][valid], minlength=n)
                    if linear:  # G_k,IJ = sum_q w_q k(x_q) [q in supp I] d_k phi_J(x_q)
                        G_sum[k].add(assemble_cells(idx_c, in_cell, chi, cellwise[1][k : k + 1], wk, n))
        self.M = M_sum.total() if varying_c else problem.material.heat_capacity * M_sum.total()
        self._pattern = None
        if not linear:
            self._pattern = CellPattern([(b[0], b[1]) for b in self._batches], n)
            blocks = []
            for _, _, w, _, _, phi, _, x in self._batches:
                wc = w * problem.heat_capacity(x).reshape(w.shape) if varying_c else w
                phi = phi.reshape(1, *w.shape, -1)
                blocks.append(cell_blocks(phi, phi, wc))
            data = self._pattern.assemble(blocks)
            self._M_data = data if varying_c else problem.material.heat_capacity * data
        self.Phi_q = sum_sparse(Phi_parts, (0, n), stack=True) if Phi_parts else None

        # test-function gradients, corrected for consistent integration where asked
        self.xi = None
        if vci:
            if self.mesh is None:
                xb, wb, normals = self._boundary_quadrature(axes, p)
            else:
                xb, wb, normals = self._mesh_boundary_quadrature(p["quad_order"])
            Phi_b = shape_matrix(*self.shape(xb, gradient=False)[:3], n)
            self.xi = vci_correction(divergence, volume, Phi_b.T @ (wb * normals).T)
        self.K = None
        if linear:
            K = K_sum.total()
            if self.xi is not None:  # K_IJ += sum_k xi_k,I G_k,IJ
                for k in range(dim):
                    K = K + sp.diags(self.xi[k]) @ G_sum[k].total()
            self.K = K.tocsr() if varying_k else float(problem.material.conductivity) * K.tocsr()
        return neighbours

    @staticmethod
    def _check(p: dict[str, Any], problem: Problem, resolution: int) -> None:
        if int(resolution) < 2:
            raise ParameterError(f"efg: resolution={resolution!r} needs at least 2 nodes per edge")
        for key in ("dt", "penalty", "nonlinear_tol"):
            if key == "dt":  # checked by coerce (a number > 0, "auto" or a rule C*dx^p)
                continue
            if not p[key] > 0:
                raise ParameterError(f"efg: {key}={p[key]!r} must be positive")
        if p["d_max"] is not None and not p["d_max"] > 1.0:
            raise ParameterError(f"efg: d_max={p['d_max']!r} must exceed 1 (the support must reach a neighbour)")
        if not 0.0 <= p["theta"] <= 1.0:
            raise ParameterError(f"efg: theta={p['theta']!r} must lie in [0, 1]")
        if p["quad_order"] < 1:
            raise ParameterError(f"efg: quad_order={p['quad_order']!r} must be at least 1")
        if p["max_iterations"] < 1:
            raise ParameterError(f"efg: max_iterations={p['max_iterations']!r} must be at least 1")
        if p["rannacher_steps"] < 0:
            raise ParameterError(f"efg: rannacher_steps={p['rannacher_steps']!r} must not be negative")
        if p["distribution"] == "mesh" and problem.dim != 2:
            raise ParameterError(f"efg: distribution='mesh' needs a 2D domain, the problem is {problem.dim}D")

    def _nodes(self, problem: Problem, resolution: int, axes: list[FloatArray], p: dict[str, Any]) -> FloatArray:
        distribution = p["distribution"]
        if self.mesh is not None and distribution in ("auto", "mesh"):
            return np.array(self.mesh.points, dtype=float)
        if self.mesh is None and distribution == "mesh":  # a gmsh mesh of the 2D box: its nodes only
            from comparison.geometry import Polygon

            (x0, y0), (x1, y1) = problem.domain.lower, problem.domain.upper
            return np.array(Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]).mesh(resolution).points, dtype=float)
        if self.mesh is None and distribution in ("auto", "regular"):
            mesh = np.meshgrid(*axes, indexing="ij")
            return np.stack([m.ravel() for m in mesh])
        from methods.particles.particleset import particle_set

        try:
            ps = particle_set(problem.domain, resolution, distribution=distribution, gamma=p["gamma"], seed=p["seed"])
        except ValueError as exc:
            raise ParameterError(f"efg: {exc}") from None
        return np.asarray(ps.x, dtype=float)

    @staticmethod
    def _mean_edge(mesh: Any) -> float:
        """The mean edge length of a triangulation (gmsh's edges at size ``dx``: 0.91 to 1.0 dx)."""
        c = mesh.cells
        edges = np.unique(np.sort(np.concatenate([c[:, [0, 1]], c[:, [1, 2]], c[:, [2, 0]]]), axis=1), axis=0)
        return float(np.mean(np.linalg.norm(mesh.points[:, edges[:, 0]] - mesh.points[:, edges[:, 1]], axis=0)))

    def _mls_options(self) -> dict[str, Any]:
        """The keywords of :func:`mls_shape_functions` for this node set."""
        p = self.params
        return dict(basis=p["basis"], weight=p["weight"], shape=p["support"], tree=self.tree)

    def shape(
        self, x: FloatArray, gradient: bool = True
    ) -> tuple[IntArray, npt.NDArray[np.bool_], FloatArray, FloatArray | None]:
        """MLS shape functions of this node set at points ``x`` (batched; see
        :func:`mls_shape_functions` for the returned ``idx, valid, phi, dphi``)."""
        x = np.asarray(x, dtype=float).reshape(self.dim, -1)
        kw = self._mls_options()
        parts = [
            mls_shape_functions(x[:, s : s + CHUNK], self.nodes, self.d_support, gradient=gradient, **kw)
            for s in range(0, max(x.shape[1], 1), CHUNK)  # batches of points, each vectorised
        ]
        K = max(part[0].shape[1] for part in parts)
        parts = [pad_neighbours(q, K) for q in parts]
        idx, valid, phi = (np.concatenate([q[i] for q in parts], axis=0) for i in range(3))
        dphi = np.concatenate([q[3] for q in parts], axis=1) if gradient else None
        return idx, valid, phi, dphi

    def _cell_batches(self, cells_per_batch: int | None = None) -> Iterator[tuple[Any, ...]]:
        """Batches of background cells with the MLS functions at their Gauss points.

        Yields ``(idx_c, in_cell, w, idx, valid, phi, dphi, x)``: the candidate nodes of each
        cell ``(n_c, K)`` (nodes within the support radius of some point of the cell),
        the weights ``(n_c, n_q)``, and per Gauss point (rows ``n_c * n_q``, cell-major)
        the lists, supports, ``phi`` and ``dphi`` of :func:`mls_shape_functions` and the
        points ``x`` ``(dim, n_c * n_q)``.
        """
        points, weights, centres, halves = self._cells
        dim, n_cells, nq = points.shape
        norm = np.inf if self.params["support"] == "rectangular" else 2.0
        reach = float(np.max(halves)) if norm == np.inf else float(np.max(np.linalg.norm(halves, axis=0)))
        step = cells_per_batch or max(1, (8 * CHUNK) // nq)
        kw = self._mls_options()
        for s in range(0, n_cells, step):  # batches of cells, each vectorised
            sl = slice(s, s + step)
            # nodes within the support radius of some point of the cell (those exactly at
            # radius + reach cannot reach a Gauss point strictly inside the cell)
            radius = (self.d_support + reach) * (1 - 1e-9)
            idx_c, in_list = query_neighbours(self.tree, centres[:, sl], radius, norm)
            nc = idx_c.shape[0]
            x = points[:, sl].reshape(dim, -1)
            nb = (np.repeat(idx_c, nq, axis=0), np.repeat(in_list, nq, axis=0))
            idx, valid, phi, dphi = mls_shape_functions(x, self.nodes, self.d_support, neighbours=nb, **kw)
            in_cell = valid.reshape(nc, nq, -1).any(axis=1)
            yield idx_c, in_cell, weights[sl], idx, valid, phi, dphi, x

    def quadrature(self) -> tuple[FloatArray, FloatArray, IntArray, npt.NDArray[np.bool_], FloatArray, FloatArray]:
        """Domain Gauss points, weights and the MLS functions there: ``(xq, wq, idx, valid, phi, dphi)``.

        Recomputed on demand (the set-up does not keep them for a linear problem).
        """
        points, weights, _, _ = self._cells
        parts = [(b[3], b[4], b[5], b[6]) for b in self._cell_batches()]
        K = max(q[0].shape[1] for q in parts)
        parts = [pad_neighbours(q, K) for q in parts]
        idx, valid, phi = (np.concatenate([q[i] for q in parts], axis=0) for i in range(3))
        dphi = np.concatenate([q[3] for q in parts], axis=1)
        return points.reshape(points.shape[0], -1), weights.ravel(), idx, valid, phi, dphi

    def _face_points(self, side: str, axes: list[FloatArray], order: int) -> tuple[FloatArray, FloatArray]:
        """Gauss points on the boundary cells of ``side``."""
        axis, upper = self.problem.domain.side_axis(side)
        others = [a for i, a in enumerate(axes) if i != axis]
        xs, ws = gauss_grid(others, order)
        plane = np.full((1, ws.size), axes[axis][-1] if upper else axes[axis][0])
        return np.insert(xs, axis, plane, axis=0) if xs.size else plane, ws

    def _part_points(self, side: str, axes: list[FloatArray], order: int) -> tuple[FloatArray, FloatArray]:
        """Gauss points and weights on boundary part ``side``: its cells' faces (box) or its facets (mesh)."""
        if self.mesh is None:
            return self._face_points(side, axes, order)
        x, w = self._facet_points(self._facets(side), order)
        return x.reshape(self.dim, -1), w.ravel()

    def _facets(self, part: str) -> IntArray:
        """The facets ``(f, 2)`` (node pairs of the mesh) of boundary part ``part``."""
        assert self.mesh is not None
        m = self.mesh
        if part not in m.parts:
            raise ParameterError(f"efg: the mesh has no boundary part {part!r} (its parts: {', '.join(m.parts)})")
        return m.facets[m.facet_parts == m.parts.index(part)]

    def _facet_points(self, facets: IntArray, order: int) -> tuple[FloatArray, FloatArray]:
        """Gauss points ``(dim, f, order)`` and weights ``(f, order)`` on the mesh's ``facets``."""
        assert self.mesh is not None
        pts = self.mesh.points
        return segment_points(pts[:, facets[:, 0]], pts[:, facets[:, 1]], order)

    def _mesh_boundary_quadrature(self, order: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Gauss points, weights and outward normals on every boundary edge of the triangulation
        (the edges of one triangle only, with the triangle's counter-clockwise orientation, so
        the normal ``(dy, -dx) / |e|`` points out): the boundary of the domain that is integrated."""
        assert self.mesh is not None
        cells = self.mesh.cells
        edges = np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]])
        _, inverse, counts = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True)
        boundary = edges[counts[inverse.ravel()] == 1]
        x, w = self._facet_points(boundary, order)
        pts = self.mesh.points
        e = pts[:, boundary[:, 1]] - pts[:, boundary[:, 0]]
        normal = np.array([e[1], -e[0]]) / np.linalg.norm(e, axis=0)
        return x.reshape(2, -1), w.ravel(), np.repeat(normal, order, axis=1)

    def _mesh_constraints(self, problem: Problem, p: dict[str, Any]) -> None:
        """Constraint rows ``C a = g(t)`` on a meshed domain: per Dirichlet facet
        ``(1/|f|) int_f u^h ds = (1/|f|) int_f g ds`` ("boundary"), or ``u^h(x_b) = g(x_b)`` at
        the mesh nodes of the Dirichlet parts ("nodes", a later part winning at shared nodes)."""
        n = self.n
        self._g_quad = []
        self._g_points, self._g_blocks = np.zeros((self.dim, 0)), None
        sides = problem.dirichlet_sides
        if not sides:
            self.C = sp.csr_matrix((0, n))
            return
        if p["multipliers"] == "nodes":
            owner: dict[int, str] = {}
            for side in (s for s in problem.boundary if s in sides):  # mapping order: the later wins
                owner.update({int(i): side for i in self.mesh.boundary_nodes(side)})
            index = np.array(sorted(owner), dtype=np.intp)
            xb = self.nodes[:, index]
            self.C = shape_matrix(*self.shape(xb, gradient=False)[:3], n)
            self._g_blocks = [(side, xb[:, [owner[int(i)] == side for i in index]]) for side in sides]
            order = np.concatenate([np.flatnonzero([owner[int(i)] == side for i in index]) for side in sides])
            self._g_map = sp.csr_matrix((np.ones(order.size), (order, np.arange(order.size))), shape=(index.size,) * 2)
            return
        rows, maps = [], []
        for side in sides:
            x, w = self._facet_points(self._facets(side), p["quad_order"])
            nf, nq = w.shape
            xb, wb = x.reshape(self.dim, -1), w.ravel()
            average = sp.csr_matrix((wb / np.repeat(w.sum(axis=1), nq), (np.repeat(np.arange(nf), nq), np.arange(nf * nq))),
                                    shape=(nf, nf * nq))  # (1/|f|) sum_q w_q (.)
            rows.append(average @ shape_matrix(*self.shape(xb, gradient=False)[:3], n))
            maps.append(average)
            self._g_quad.append((side, xb, wb))
        self._g_blocks = [(side, xb) for side, xb, _ in self._g_quad]
        self.C = sp.vstack(rows).tocsr()
        self._g_map = sp.block_diag(maps).tocsr()

    def _boundary_quadrature(
        self, axes: list[FloatArray], p: dict[str, Any]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Gauss points, weights and outward normals on the whole boundary, the points where
        the boundary terms are integrated (multiplier segments on Dirichlet sides, cells else)."""
        pts, wts, nrm = [], [], []
        blocks = {side: (xb, wb) for side, xb, wb in self._g_quad}
        for side in self.problem.domain.sides:
            xb, wb = blocks.get(side) or self._face_points(side, axes, p["quad_order"])
            pts.append(xb)
            wts.append(wb)
            nrm.append(np.repeat(self.problem.domain.outward_normal(side)[:, None], wb.size, axis=1))
        return np.concatenate(pts, axis=1), np.concatenate(wts), np.concatenate(nrm, axis=1)

    def _constraints(self, problem: Problem, axes: list[FloatArray], p: dict[str, Any]) -> None:
        """Constraint rows ``C a = g(t)``: ``C`` sparse, and how to evaluate ``g`` at time t."""
        n = self.n
        self._g_quad: list[tuple[str, FloatArray, FloatArray]] = []  # (side, points, weights)
        if not problem.dirichlet_sides:
            self.C = sp.csr_matrix((0, n))
            self._g_points, self._g_blocks = np.zeros((self.dim, 0)), None
            return
        if p["multipliers"] == "nodes" or self.dim == 1:
            mask, _ = problem.dirichlet(self.nodes, 0.0)
            xb = self.nodes[:, mask]
            self.C = shape_matrix(*self.shape(xb, gradient=False)[:3], n)
            self._g_points, self._g_blocks = xb, None
            return
        # hats along each Dirichlet side, integrated on the segments between its nodes
        rows, blocks, maps = [], [], []
        for side in problem.dirichlet_sides:
            axis, _ = problem.domain.side_axis(side)
            t_axis = [i for i in range(self.dim) if i != axis][0]  # 2D: the side's tangent
            on = problem.domain.side_mask(side, self.nodes)
            knots = np.sort(self.nodes[t_axis, on])
            xs, ws = gauss_grid([knots], p["quad_order"])
            xb = np.empty((self.dim, ws.size))
            xb[t_axis] = xs[0]
            xb[axis] = self.nodes[axis, on][0]
            N = hat_functions(xs[0], knots).multiply(ws[:, None]).tocsr().T.tolil()  # (n_b, n_q)
            # A corner shared with another Dirichlet side gets no hat of its own on either
            # side: its hat is merged into the neighbour's (constant on the end segment), as
            # at mortar cross points, and the corner is collocated once instead (below). Two
            # corner hats, one per side, constrain nearly the same trace (the smallest
            # singular value of C is 2e-4 at every resolution) and blow up the parameters
            # where the two sides' values differ; the merged hats still sum to one along the
            # side, so a constant flux per side (the patch test) stays representable.
            keep = np.ones(knots.size, dtype=bool)
            for end, neighbour in ((0, 1), (-1, -2)):
                corner_side = SIDE_NAMES[t_axis][0 if end == 0 else 1]
                if knots.size > 2 and isinstance(problem.condition(corner_side), Dirichlet):
                    N[neighbour] = N[neighbour] + N[end]
                    keep[end] = False
            N = N.tocsr()[keep]
            N = sp.diags(1.0 / np.asarray(N.sum(axis=1)).ravel()) @ N  # rows: averages of u over each hat
            Phi = shape_matrix(*self.shape(xb, gradient=False)[:3], n)
            rows.append(N @ Phi)
            blocks.append((side, xb))
            self._g_quad.append((side, xb, ws))
            maps.append(N)
        # corners between two Dirichlet sides: u^h(corner) = g(corner), Dirichlet wins,
        # where the data are continuous; where they jump (the plate's 500/100 corners) the
        # MLS field cannot follow, and a point value there pollutes the neighbourhood
        # (0.12 C at the plate's centre on 41 x 41 nodes), so the merged hats alone act.
        corners = [c for c in self._dirichlet_corners(problem) if self._continuous_at(problem, c)]
        self._g_points = np.array(corners, dtype=float).T.reshape(2, -1)
        if corners:
            rows.append(shape_matrix(*self.shape(self._g_points, gradient=False)[:3], n))
        self.C = sp.vstack(rows).tocsr()
        self._g_blocks = blocks
        self._g_map = sp.block_diag(maps).tocsr()

    @staticmethod
    def _dirichlet_corners(problem: Problem) -> list[tuple[float, float]]:
        """Corners of a 2D box where two Dirichlet sides meet."""
        lo, up = problem.domain.lower, problem.domain.upper
        return [
            (x0, y0)
            for sx, x0 in zip(SIDE_NAMES[0], (lo[0], up[0]))
            for sy, y0 in zip(SIDE_NAMES[1], (lo[1], up[1]))
            if isinstance(problem.condition(sx), Dirichlet) and isinstance(problem.condition(sy), Dirichlet)
        ]

    @staticmethod
    def _continuous_at(problem: Problem, corner: tuple[float, float]) -> bool:
        """Whether the two sides' values tend to the same limit at ``corner`` (at t = 0 and
        at the last output time), each side's value taken 1e-7 L from the corner along it."""
        lo = problem.domain.lower
        eps = 1e-7 * max(problem.domain.lengths)
        x0, y0 = corner
        sx = SIDE_NAMES[0][0 if x0 == lo[0] else 1]
        sy = SIDE_NAMES[1][0 if y0 == lo[1] else 1]
        along_x_side = np.array([[x0], [y0 + (eps if y0 == lo[1] else -eps)]])  # on the x = x0 side
        along_y_side = np.array([[x0 + (eps if x0 == lo[0] else -eps)], [y0]])  # on the y = y0 side
        for t in (0.0, problem.t_end):
            a = problem.condition(sx)(along_x_side, t)[0]
            b = problem.condition(sy)(along_y_side, t)[0]
            if abs(a - b) > 1e-5 * max(1.0, abs(a), abs(b)):
                return False
        return True

    # -- time-dependent data -----------------------------------------------------------
    def _g(self, t: float) -> FloatArray:
        """Constraint right-hand side ``g(t)``: averages of each side's own value over the hats
        (evaluated once where the Dirichlet data do not change in time)."""
        return self._g_fixed if self._g_fixed is not None else self._g_at(t)

    def _constant_g(self, t_end: float) -> FloatArray | None:
        """``g`` as one read-only array if it is the same at the time probes of ``t_end`` as at 0
        (:func:`comparison.problem.same_at_time_probes`), else None."""
        if not same_at_time_probes(self._g_at, t_end):
            return None
        g0 = self._g_at(0.0)
        g0.flags.writeable = False
        return g0

    def _g_at(self, t: float) -> FloatArray:
        if self.C.shape[0] == 0:
            return np.zeros(0)
        if self._g_blocks is None:
            _, g = self.problem.dirichlet(self._g_points, t)
            return g
        vals = [self.problem.condition(side)(xb, t) for side, xb in self._g_blocks]
        corners = self.problem.dirichlet(self._g_points, t)[1] if self._g_points.size else np.zeros(0)
        return np.concatenate([self._g_map @ np.concatenate(vals), corners])

    def _load(self, t: float) -> FloatArray:
        """``F(t) = int s phi_I + int_{Gamma_q} q phi_I``: the source and the flux data that do not
        depend on T (on a linear problem also convection's ``h T_amb``, its value at T = 0)."""
        F = np.zeros(self.n)
        if self.problem.has_source:
            points, weights = self._cells[0], self._cells[1]
            F += self.Phi_q.T @ (weights.ravel() * self.problem.source_values(points.reshape(self.dim, -1), t))
        for _, xb, wb, Phi_b, fixed, _, _ in self._flux:
            if not fixed:
                continue
            zero = np.zeros(wb.size)
            q = fixed[0].inward_flux(xb, t, zero)
            for c in fixed[1:]:
                q = q + c.inward_flux(xb, t, zero)
            F += Phi_b.T @ (wb * q)
        return F

    def _robin(self, t: float) -> sp.csr_matrix | None:
        """The convection mass ``H(t)_IJ = int h phi_I phi_J ds`` of a linear problem (None: no convection)."""
        key = 0.0 if self._robin_constant else float(t)
        if key not in self._robin_cache:
            H = None
            for _, xb, wb, Phi_b, _, robin, _ in self._flux:
                if robin:
                    h = -sum(c.d_inward_flux(xb, t, np.zeros(wb.size)) for c in robin)
                    part = (Phi_b.T @ sp.diags(wb * h) @ Phi_b).tocsr()
                    H = part if H is None else H + part
            if len(self._robin_cache) > 1:  # h(x, t): keep the last two times (a step reads both ends)
                self._robin_cache.pop(next(iter(self._robin_cache)))
            self._robin_cache[key] = H
        return self._robin_cache[key]

    def _robin_is_constant(self, problem: Problem) -> bool:
        """Whether the convection coefficients are the same at every time: numbers, or fields
        that give the same values at the boundary points at t = 0, mid-way and at the end."""
        for _, xb, wb, _, _, robin, _ in self._flux:
            for c in robin:
                if callable(c.h):
                    T = np.zeros(wb.size)
                    h0 = c.d_inward_flux(xb, 0.0, T)
                    if any(not np.array_equal(c.d_inward_flux(xb, t, T), h0) for t in (problem.t_end / 2, problem.t_end)):
                        return False
        return True

    def _operator(self, t: float) -> sp.csr_matrix:
        """``A(t) = K + H(t)``: conductivity and convection of a linear problem."""
        assert self.K is not None
        H = self._robin(t)
        return self.K if H is None else (self.K + H).tocsr()

    def _boundary_flux(self, a: FloatArray, t: float) -> tuple[FloatArray, sp.csr_matrix]:
        """The T-dependent boundary flux of a nonlinear problem and its Jacobian,
        ``B(a)_I = int q(x, t, u^h) phi_I ds`` and ``dB_IJ = int dq/dT phi_I phi_J ds``
        (radiation ``q = -eps sigma (T^4 - T_amb^4)``, convection ``q = -h (T - T_amb)``)."""
        B = np.zeros(self.n)
        dB = sp.csr_matrix((self.n, self.n))
        for _, xb, wb, Phi_b, _, _, hot in self._flux:
            if not hot:
                continue
            u = Phi_b @ a
            q = sum(c.inward_flux(xb, t, u) for c in hot)
            dq = sum(c.d_inward_flux(xb, t, u) for c in hot)
            B += Phi_b.T @ (wb * q)
            dB = dB + Phi_b.T @ sp.diags(wb * dq) @ Phi_b
        return B, dB.tocsr()

    # -- operators of the nonlinear problem ----------------------------------------------
    def _test_gradients(self, idx: IntArray, valid: npt.NDArray[np.bool_], dphi: FloatArray) -> FloatArray:
        """``grad phi_I + xi_I`` on the support of ``phi_I`` (VCI), else ``grad phi_I``."""
        return dphi if self.xi is None else dphi + self.xi[:, idx] * valid

    def _point_maps(self) -> PointMaps | None:
        """The :class:`PointMaps` of the cell batches, or None where they would exceed ``MAP_ENTRIES``."""
        pattern, dim, n = self._pattern, self.dim, self.n
        if pattern.map_size([b[2].shape[1] for b in self._batches], 2 + dim) > MAP_ENTRIES:
            return None
        tests, grads, phis = [], [], []
        for _, _, w, idx, valid, phi, dphi, _ in self._batches:
            cellwise = (dim, *w.shape, -1)
            tests.append(self._test_gradients(idx, valid, dphi).reshape(cellwise))
            grads.append(dphi.reshape(cellwise))
            phis.append(phi.reshape(1, *w.shape, -1))
        width = max(b[3].shape[1] for b in self._batches)  # the points' lists padded to one width
        idx, valid, phi, dphi = (
            np.concatenate(part, axis=1 if i == 3 else 0)
            for i, part in enumerate(zip(*(pad_neighbours(b[3:7], width) for b in self._batches)))
        )
        test = self._test_gradients(idx, valid, dphi)
        conduction = (tests, grads)  # sum_d psi_d,I d_d phi_J
        newton = [([t[d : d + 1] for t in tests], phis) for d in range(dim)]  # psi_d,I phi_J
        return PointMaps(
            points=np.concatenate([b[7] for b in self._batches], axis=1),
            weights=np.concatenate([b[2].ravel() for b in self._batches]),
            fields=sp.vstack([shape_matrix(idx, valid, f, n) for f in (phi, *dphi)], format="csr"),
            tests_T=sp.vstack([shape_matrix(idx, valid, test[d], n) for d in range(dim)]).T.tocsr(),
            conduction=pattern.assembly_map([conduction]),
            tangent=pattern.assembly_map([conduction, *newton]),
        )

    def _at_points(self, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``u^h`` ``(n_q,)`` and ``grad u^h`` ``(dim, n_q)`` at the Gauss points (:class:`PointMaps`)."""
        fields = (self._maps.fields @ a).reshape(1 + self.dim, -1)
        return fields[0], fields[1:]

    def _conductivity(self, a: FloatArray) -> sp.csr_matrix:
        """``K(a)_IJ = sum_q w_q k(x_q, u^h(x_q)) grad phi_I . grad phi_J``."""
        if self.K is not None:
            return self.K
        return self._pattern.matrix(self._conductivity_data(a))

    def _conductivity_data(self, a: FloatArray) -> FloatArray:
        """The data of ``K(a)`` on the cell pattern: ``P_K (w_q k(x_q, u_q))`` (:class:`PointMaps`),
        or without the maps the blocks of the cells summed."""
        maps = self._maps
        if maps is not None:
            u, _ = self._at_points(a)
            return maps.conduction @ (maps.weights * self.problem.conductivity(u, maps.points))
        blocks = []
        for _, _, w, idx, valid, phi, dphi, x in self._batches:
            nc, nq = w.shape
            k = self.problem.conductivity(np.sum(phi * a[idx], axis=1), x).reshape(nc, nq)
            test = self._test_gradients(idx, valid, dphi).reshape(self.dim, nc, nq, -1)
            blocks.append(cell_blocks(test, dphi.reshape(self.dim, nc, nq, -1), w * k))
        return self._pattern.assemble(blocks)

    def _tangent(self, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The data of ``d(K(a) a)/da = K(a) + N(a)`` on the cell pattern, and ``N(a) a``:
        ``N(a)_IJ = sum_q w_q dk/dT(x_q, u_q) (psi_I . grad u_q) phi_J``, ``psi`` the test gradients."""
        maps = self._maps
        if maps is None:
            N, N_a = self._newton_term(a)
            return self._conductivity_data(a) + N, N_a
        u, grad_u = self._at_points(a)
        wk = maps.weights * self.problem.conductivity(u, maps.points)
        s = maps.weights * self.problem.d_conductivity(u, maps.points) * grad_u  # (dim, n_q)
        return maps.tangent @ np.concatenate([wk, s.ravel()]), maps.tests_T @ (s * u).ravel()

    def _newton_term(self, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``N(a)`` of :meth:`_tangent` (its data) and ``N(a) a``, summed cell block by cell block."""
        blocks = []
        for _, _, w, idx, valid, phi, dphi, x in self._batches:
            nc, nq = w.shape
            dk = self.problem.d_conductivity(np.sum(phi * a[idx], axis=1), x).reshape(nc, nq)
            grad_u = np.sum(dphi * a[idx], axis=2)  # (dim, n_points)
            test = self._test_gradients(idx, valid, dphi)
            left = np.einsum("dnk,dn->nk", test, grad_u).reshape(1, nc, nq, -1)
            blocks.append(cell_blocks(left, phi.reshape(1, nc, nq, -1), w * dk))
        data = self._pattern.assemble(blocks)
        return data, self._pattern.matrix(data) @ a

    # -- the saddle-point / penalty system ------------------------------------------------
    def _system(self, A: sp.spmatrix) -> tuple[sp.csc_matrix, float]:
        """Penalty ``A + beta C^T C``, or the saddle point ``[[A, s C^T], [s C, 0]]`` (rows
        scaled by ``s = max|A_ij|``); returns the matrix and ``beta`` or ``s``."""
        C = self.C
        if self.params["bc"] == "penalty":
            beta = self.params["penalty"] * self._kmax
            return (A + beta * (C.T @ C)).tocsc(), beta
        A = A.tocoo()
        Cc = C.tocoo()
        n, m = self.n, C.shape[0]
        scale = largest_modulus(A.data) or 1.0  # (1 without weights: a zero scale would drop the constraints)
        rows = np.concatenate([A.row, Cc.row + n, Cc.col])
        cols = np.concatenate([A.col, Cc.col, Cc.row + n])
        data = np.concatenate([A.data, scale * Cc.data, scale * Cc.data])
        return sp.csc_matrix((data, (rows, cols)), shape=(n + m, n + m)), scale

    def _rhs(self, b: FloatArray, g: FloatArray, factor: float) -> FloatArray:
        if self.params["bc"] == "penalty":
            return b + factor * (self.C.T @ g)
        return np.concatenate([b, factor * g])

    def _solve_system(self, A: sp.spmatrix, b: FloatArray, g: FloatArray) -> FloatArray:
        S, factor = self._system(A)
        return self._factorize(S).solve(self._rhs(b, g, factor))[: self.n]

    def _factorize(self, S: sp.spmatrix | FloatArray) -> Any:
        """The LU of a system of the nodes (then the multipliers): dense (:class:`DenseLU`) or
        SuperLU's in the ``ordering`` parameter's order (:func:`.ordering.factorize`; the
        nested dissection is computed once, from the first sparse system's node graph)."""
        if isinstance(S, np.ndarray):
            return DenseLU(S)
        ordering = self.params["ordering"]
        if ordering == "nested-dissection" and (self._order is None or self._order.size != S.shape[0]):
            self._order = system_order(S, self.nodes)
        return factorize(S, ordering, self._order)

    def _system_layout(self) -> tuple[SumPattern, FloatArray]:
        """The pattern of :meth:`_system` of a matrix ``A`` on the cell pattern, and the data of
        its fixed part: the parts ``A``, ``s C``, ``s C^T`` of the saddle point and ``C``'s data,
        or with penalty ``A``, ``beta C^T C`` and ``C^T C``'s data. Dense up to ``DENSE_MAX`` unknowns."""
        pattern, n = self._pattern, self.n
        A = (np.repeat(np.arange(n), np.diff(pattern.indptr)), pattern.indices)
        if self.params["bc"] == "penalty":
            CtC = (self.C.T @ self.C).tocoo()
            return SumPattern((n, n), [A, (CtC.row, CtC.col)], dense=n <= DENSE_MAX), CtC.data
        C = self.C.tocoo()
        size = n + C.shape[0]
        parts = [A, (C.row + n, C.col), (C.col, C.row + n)]
        return SumPattern((size, size), parts, dense=size <= DENSE_MAX), C.data

    def _patterned_system(self, A: FloatArray) -> tuple[sp.csc_matrix | FloatArray, float]:
        """:meth:`_system` of the matrix with the cell pattern's data ``A``, its parts written into
        the system's pattern (:meth:`_system_layout`)."""
        layout, fixed = self._layout
        if self.params["bc"] == "penalty":
            beta = self.params["penalty"] * self._kmax
            return layout.assemble([A, beta * fixed]), beta
        scale = largest_modulus(A) or 1.0  # (as _system's)
        return layout.assemble([A, scale * fixed, scale * fixed]), scale

    def _solve_patterned(self, A: FloatArray, b: FloatArray, g: FloatArray) -> FloatArray:
        """:meth:`_solve_system` for the matrix with the cell pattern's data ``A``."""
        S, factor = self._patterned_system(A)
        return self._factorize(S).solve(self._rhs(b, g, factor))[: self.n]

    # -- time marching -----------------------------------------------------------------
    def solve(self) -> Solution:
        problem, p = self.problem, self.params
        T0 = problem.initial_values(self.nodes)
        a = _lu(self.Phi_nodes).solve(T0)  # u^h(x_I) = T0(x_I)
        K0 = self._conductivity(a)
        self._kmax = float(abs(K0).max()) if K0.nnz else 1.0
        steps, iterations = 0, 0
        out = []
        F_old, t_old = self._load(0.0), 0.0
        a_prev = a
        for step in march(problem.output_times, self.dt, p["time_integrator"], p["theta"], p["rannacher_steps"]):
            t_new, dt, theta, at_output = step.t, step.h, step.theta, step.out
            F_new = self._load(t_new)
            g = self._g(t_new)
            # M (a' - m) / h + theta G(a') + (1 - theta) G(a) = 0, m = a + lag (a - a_prev): lag 0 for the
            # theta scheme, BDF2 as a backward-Euler step from the lagged state (methods.fem_common.Step)
            mass = a if step.lag == 0.0 else a + step.lag * (a - a_prev)
            if problem.is_linear:
                a_new = self._linear_step(a, mass, dt, theta, F_old, F_new, g, t_old, t_new)
            else:
                a_new, its = self._nonlinear_step(a, mass, dt, theta, F_old, F_new, g, t_old, t_new)
                iterations += its
            a_prev, a = a, a_new
            F_old, t_old = F_new, t_new
            steps += 1
            if at_output is not None:
                out.append(a.copy())
        coeffs = np.array(out)
        values = (self.Phi_nodes @ coeffs.T).T
        # a nonlinear step factorises its Jacobian at every iteration (as the FEM solvers count)
        factorizations = self._factorizations if problem.is_linear else iterations
        counters: dict[str, Any] = dict(self.counters, steps=steps, dt=self.dt, factorizations=factorizations)
        if not problem.is_linear:
            counters.update(nonlinear_iterations=iterations, nonlinear_solver=p["nonlinear_solver"])
        return Solution(
            points=self.nodes,
            times=np.array(problem.output_times),
            values=values,
            counters=counters,
            interpolator=self.interpolate,
            coefficients=coeffs,
        )

    def steady(self, t: float | None = None) -> FloatArray:
        """Nodal parameters of the steady state ``(K + H) a = F(t)``, ``C a = g(t)`` (linear problems).

        ``t`` is the time at which the boundary data and the source are taken (default: the
        last output time). The values at the nodes are ``self.Phi_nodes @ a``.
        """
        if self.K is None or not self.problem.is_linear:
            raise ValueError("efg: steady() needs a linear problem (a temperature-independent conductivity, no radiation)")
        t = self.problem.t_end if t is None else float(t)
        self._kmax = float(abs(self.K).max())
        return self._solve_system(self._operator(t), self._load(t), self._g(t))

    def interpolate(self, x: FloatArray, a: FloatArray) -> FloatArray:
        """The MLS approximation ``u^h(x) = sum_J phi_J(x) a_J`` at points ``x``."""
        x = np.asarray(x, dtype=float).reshape(self.dim, -1)
        idx, valid, phi, _ = self.shape(x, gradient=False)
        return np.sum(phi * np.asarray(a)[idx] * valid, axis=1)

    def _linear_step(
        self, a: FloatArray, mass: FloatArray, dt: float, theta: float,
        F_old: FloatArray, F_new: FloatArray, g: FloatArray, t_old: float, t_new: float,
    ) -> FloatArray:
        """``(M/dt + theta A') a' = (M/dt) m - (1-theta) A a + theta F' + (1-theta) F``, ``C a' = g'``.

        The theta scheme has ``m = a``; BDF2 ``theta = 1`` and ``m`` the lagged state;
        ``A(t) = K + H(t)``. Factorisations are kept per ``(dt, theta)`` where ``A`` does not
        change in time."""
        if not self._robin_constant:  # h(x, t): a new matrix at every step
            A_new = self._operator(t_new)
            S, factor = self._system(self.M / dt + theta * A_new)
            self._factorizations += 1
            b = self.M @ mass / dt - (1 - theta) * (self._operator(t_old) @ a)
            if self._has_load:
                b += theta * F_new + (1 - theta) * F_old
            return self._factorize(S).solve(self._rhs(b, g, factor))[: self.n]
        # round-off: the same dt
        key = next((k for k in self._factors if abs(k[0] - dt) <= 1e-10 * dt and k[1] == theta), (dt, theta))
        if key not in self._factors:
            A = self._operator(t_new)
            M_dt = self.M / dt
            S, factor = self._system(M_dt + theta * A)
            explicit = (M_dt - (1 - theta) * A).tocsr()
            self._factors[key] = (self._factorize(S), factor, explicit)
            self._factorizations += 1
        lu, factor, explicit = self._factors[key]
        b = explicit @ mass  # theta = 1 wherever mass is not a (BDF2): explicit = M/dt there
        if self._has_load:
            b += theta * F_new + (1 - theta) * F_old
        return lu.solve(self._rhs(b, g, factor))[: self.n]

    def _nonlinear_step(
        self, a_old: FloatArray, mass: FloatArray, dt: float, theta: float,
        F_old: FloatArray, F_new: FloatArray, g: FloatArray, t_old: float, t_new: float,
    ) -> tuple[FloatArray, int]:
        """Newton (or Picard in k, Newton in the boundary flux) on
        ``R(a) = M a/dt + theta (K(a) a - B(a, t')) - E = 0``, ``C a = g'``, with
        ``E = M m/dt + theta F' + (1-theta) (F - K(a_old) a_old + B(a_old, t))``."""
        tol = self.params["nonlinear_tol"]
        explicit = self.M @ mass / dt + theta * F_new + (1 - theta) * F_old
        if theta < 1:
            explicit -= (1 - theta) * (self._conductivity(a_old) @ a_old)
            if self._nonlinear_flux:
                explicit += (1 - theta) * self._boundary_flux(a_old, t_old)[0]
        a = a_old.copy()
        change = np.inf
        pattern = self._pattern
        M_dt = None if pattern is None else self._M_data / dt
        for it in range(1, self.params["max_iterations"] + 1):
            if pattern is None:  # k fixed, the boundary flux nonlinear
                J, rhs = self.M / dt + theta * self._conductivity(a), explicit
            elif self.params["nonlinear_solver"] == "picard":
                J, rhs = M_dt + theta * self._conductivity_data(a), explicit
            else:
                tangent, N_a = self._tangent(a)
                J = M_dt + theta * tangent
                # J delta = -R(a) and C (a + delta) = g, solved for a + delta: J a - R = theta N a + explicit
                rhs = theta * N_a + explicit
            if self._nonlinear_flux:  # J -= theta dB, J a - R gains theta (B - dB a): off the cell pattern
                B, dB = self._boundary_flux(a, t_new)
                J = (J if pattern is None else pattern.matrix(J)) - theta * dB
                rhs = rhs + theta * (B - dB @ a)
                a_new = self._solve_system(J, rhs, g)
            else:  # J's data on the cell pattern, the system on its cached pattern
                a_new = self._solve_patterned(J, rhs, g)
            change = np.max(np.abs(a_new - a))
            a = a_new
            if change <= tol * max(1.0, np.max(np.abs(a))):
                return a, it
        raise RuntimeError(
            f"efg: {self.params['nonlinear_solver']} did not converge at t={t_new:g} in {self.params['max_iterations']} "
            f"iterations (last update {change:.3e}, tolerance {tol:g}); reduce dt or raise max_iterations"
        )
