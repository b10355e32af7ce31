"""Lagrange finite elements with scikit-fem: P1/P2 in space, the theta scheme or BDF2 in time.

The weak form of :math:`\\rho c(x)\\,T_t = \\nabla\\cdot(k(x, T)\\nabla T) + s` with Dirichlet data
:math:`T = g` on :math:`\\Gamma_D` and the heat entering through the rest of the boundary,
:math:`k\\,\\partial_n T = q(x, t, T)` (a Neumann flux, convection :math:`-h (T - T_\\infty)`,
radiation :math:`-\\varepsilon\\sigma (T^4 - T_\\infty^4)`, or their sum; zero where nothing is
prescribed), is: find :math:`T_h(t) \\in V_h`, :math:`T_h = g` on :math:`\\Gamma_D`, with

.. math::  \\int_\\Omega \\rho c\\,\\dot T_h v + \\int_\\Omega k(x, T_h)\\nabla T_h\\cdot\\nabla v
           = \\int_\\Omega s v + \\int_{\\Gamma \\setminus \\Gamma_D} q(x, t, T_h)\\, v\\,ds
           \\qquad \\forall v \\in V_h^0 .

The coefficients ``problem.conductivity(T, x)`` and ``problem.heat_capacity(x)`` are evaluated at
the quadrature points, each point in its region's material, so an interface on element edges
is resolved exactly. In matrix form :math:`M\\dot T + N(T) - B(t, T) = F(t)` with the mass matrix
:math:`M = \\int \\rho c\\,\\phi_j\\phi_i`, the conduction term :math:`N(T) = K(T)\\,T`,
:math:`K(T) = \\int k(T)\\nabla\\phi_j\\cdot\\nabla\\phi_i`, the flux of the temperature-dependent
conditions :math:`B(t, T) = \\int q(x, t, T_h)\\phi_i\\,ds`, and the load :math:`F(t)` (source and
prescribed fluxes). The theta scheme (``theta = 1`` backward Euler, ``1/2`` Crank-Nicolson) is

.. math::  M\\frac{T^{n+1}-T^n}{\\Delta t} + \\theta G(t^{n+1}, T^{n+1}) + (1-\\theta) G(t^n, T^n)
           = \\theta F(t^{n+1}) + (1-\\theta) F(t^n), \\qquad G = N - B,

solved for the free DOFs with :math:`T^{n+1} = g(t^{n+1})` on the Dirichlet DOFs (condensation).
``time_integrator = "bdf2"`` takes BDF2 instead, the same step from the lagged state
:math:`T^n + \\lambda (T^n - T^{n-1})` with :math:`\\theta = 1` and a shorter ``h``
(:class:`methods.fem_common.Step`), so its system matrix is backward Euler's; ``rannacher_steps``
replaces the first steps by backward-Euler half steps (:func:`methods.fem_common.march`).

*Linear problems* (``problem.is_linear``: k independent of T, no radiation) have an affine flux,
:math:`q = q_0(x, t) - \\beta(x, t)\\,T` (convection: :math:`\\beta = h`, :math:`q_0 = h T_\\infty`),
so :math:`G = (K + R(t))\\,T` with the exchange (Robin) matrix :math:`R = \\int \\beta\\,\\phi_j\\phi_i\\,ds`
and :math:`q_0` joins the load. The system matrix :math:`M/\\Delta t + \\theta (K + R)` is factorised
once per step size, and again only when :math:`\\beta` at the facet quadrature points changes
(an ``h(x, t)`` that varies in time). *Nonlinear problems* (k(T), k(x, T), radiation) run Newton
iterations every step (Jacobian :math:`M/\\Delta t + \\theta (K(T) + C(T) - \\partial B/\\partial T)`) or
Picard (the conductivity lagged, :math:`C` left out; the boundary flux linearised by its derivative).
Their matrices are assembled element by element onto the fixed sparsity pattern of the element DOFs
(:class:`Pattern`, :class:`ElementForms`), as vectors of entries there, and each correction solves
with the free block of the Jacobian, taken by a precomputed index map (:class:`Block`, ``splu``).

Data (parameter ``data``; the same definitions as ``fem-dolfinx``'s). Every integral, over cells
and over facets, uses the quadrature rule of degree ``quadrature_degree`` (default: twice the
total degree of the basis functions, :func:`~methods.fem_common.default_quadrature_degree`):
Gauss-Legendre with ``ceil((q + 1)/2)`` points per direction on intervals, quadrilaterals,
hexahedra and on the facets of 2D cells; scikit-fem's symmetric tables on triangles and tetrahedra.

- ``"quadrature"``: the source :math:`s(x_q, t)` and every boundary datum (Neumann flux, convection
  ``h`` and ambient, radiation emissivity and ambient) are the problem's fields evaluated at the
  quadrature points :math:`x_q`; the condition's law is applied there to :math:`T_h(x_q)`.
- ``"interpolation"``: each of these fields is first replaced by its Lagrange interpolant in
  :math:`V_h`, :math:`f_h = \\sum_j f(x_j, t)\\,\\phi_j` over the DOF coordinates :math:`x_j` (the source
  on every DOF; a boundary datum on the DOFs of its side only), then integrated by the same rule
  (so :math:`\\int s_h v`, :math:`\\int -h_h (T_h - T_{\\infty,h}) v\\,ds`, ...). Numbers stay numbers.

In both, Dirichlet values and the initial state are nodal (the interpolant), and the material
(:math:`k`, :math:`\\rho c`) is evaluated at the quadrature points.

Meshes. On a box, structured with ``problem.domain.grid_shape(N)`` vertices per axis:
``MeshLine`` (interval), ``MeshTri.init_tensor`` (each square split by the diagonal from its
lower-left to its upper-right corner, "/"), ``MeshQuad.init_tensor``, ``MeshTet.init_tensor`` and
``MeshHex.init_tensor``. On a meshed domain (``Disk``, ``Annulus``, ``Polygon``, ``GmshDomain``) the
gmsh triangles of ``problem.domain.mesh(N)`` as a ``MeshTri`` (:func:`domain_mesh`), each boundary
part's facets named from ``DomainMesh.facets``/``facet_parts``: Dirichlet DOFs and the facet
integrals of a part are taken from its facets, not from a tolerance around the curve. Regions
of a ``GmshDomain`` are its physical surfaces, which the mesh follows, so an interface lies on
element edges. For P2 on a disk or an annulus the mesh is isoparametric (:func:`isoparametric_mesh`:
``MeshTri2`` with the boundary edge midpoints on the circle), so P2 keeps order 3 there; on polygons
the straight edges are exact. The DOFs are the Lagrange nodes (vertices, and for P2 edge
midpoints, and face and cell centres on quadrilaterals and hexahedra), so nodal values are the
DOF values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from comparison.problem import Box, Dirichlet, FluxCondition, Neumann, Problem, evaluate_field, varies_in_time
from comparison.registry import register_reference, register_solver
from comparison.solution import Solution
from comparison.solver import ParameterError

from .fem_common import CELL_CHOICES, DATA_CHOICES, TIME_INTEGRATORS, LagrangeFem, default_quadrature_degree
from .linalg import factorize

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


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


def domain_mesh(domain: Any, resolution: int) -> tuple[Any, dict[str, IntArray]]:
    """The scikit-fem ``MeshTri`` of a meshed domain (``domain.mesh(resolution)``, gmsh triangles) with
    its boundary parts named (``mesh.boundaries``), and the facet indices of each part.

    A part's facets are the mesh facets whose node pairs are the part's segments in
    ``DomainMesh.facets`` / ``facet_parts``, so nothing depends on a tolerance (a straight facet
    of a curved part has its midpoint off the curve).
    """
    import skfem

    dm = domain.mesh(int(resolution))
    mesh = skfem.MeshTri(np.asarray(dm.points, dtype=float), np.asarray(dm.cells, dtype=np.int64).T)
    n = mesh.nvertices
    facet_of = dict(zip((mesh.facets[0].astype(np.int64) * n + mesh.facets[1]).tolist(), range(mesh.nfacets)))
    pairs = np.sort(np.asarray(dm.facets, dtype=np.int64), axis=1)
    keys = (pairs[:, 0] * n + pairs[:, 1]).tolist()
    missing = [k for k in keys if k not in facet_of]
    if missing:
        raise ValueError(f"{len(missing)} boundary segments of the {type(domain).__name__} mesh are not edges of its triangles")
    index = np.array([facet_of[k] for k in keys], dtype=np.int64)
    parts = {name: np.unique(index[dm.facet_parts == i]) for i, name in enumerate(dm.parts)}
    return mesh.with_boundaries(parts), parts


def curve_projection(domain: Any, part: str) -> Callable[[FloatArray], FloatArray] | None:
    """The closest-point projection onto a curved boundary part, where the geometry is known exactly:
    the circles of a ``Disk`` and an ``Annulus`` (:math:`x \\mapsto c + R\\,(x - c)/|x - c|`). None for
    straight parts (``Polygon``) and for a ``GmshDomain`` (its curves are known only through the mesh)."""
    from comparison.geometry import Annulus, Disk

    if isinstance(domain, Disk):
        radius = domain.radius
    elif isinstance(domain, Annulus):
        radius = domain.inner if part == "inner" else domain.outer
    else:
        return None
    c = np.asarray(domain.center, dtype=float)[:, None]

    def project(x: FloatArray) -> FloatArray:
        d = x - c
        return c + radius * d / np.hypot(d[0], d[1])

    return project


def isoparametric_mesh(mesh: Any, domain: Any, parts: Mapping[str, IntArray]) -> Any:
    """The quadratic (isoparametric) ``MeshTri2`` of ``mesh`` with the midpoint of every facet of a curved
    part moved onto the curve (:func:`curve_projection`); ``mesh`` itself if no part is curved.

    Straight-sided P2 triangles on a curved domain make a geometry error of :math:`O(h^2)` in the
    L2 norm (the area between chord and arc); with the midpoints on the circle the boundary is
    interpolated quadratically, an error of :math:`O(h^3)`, and P2 keeps its order 3 (Ciarlet and
    Raviart 1972; Brenner and Scott, *The Mathematical Theory of Finite Element Methods*, 10.2).
    """
    import skfem

    projections = {name: curve_projection(domain, name) for name in parts}
    if all(f is None for f in projections.values()):
        return mesh
    curved = skfem.MeshTri2.from_mesh(skfem.MeshTri1(mesh.p, mesh.t))
    doflocs = curved.doflocs.copy()
    for name, facets in parts.items():
        project = projections[name]
        if project is not None and facets.size:
            on = curved.dofs.get_facet_dofs(facets).flatten()  # vertices (on the curve already) and midpoints
            doflocs[:, on] = project(doflocs[:, on])
    return dataclasses.replace(curved, doflocs=doflocs).with_boundaries(dict(parts))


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


# -- the forms (scikit-fem integrands; coefficients given at the quadrature points) ------------
def mass_integrand(u: Any, v: Any, w: Any) -> Any:
    """:math:`m(u, v) = \\int_\\Omega \\rho c\\,u\\,v`, with ``w.rho_c`` at the quadrature points."""
    return w.rho_c * u * v


def conduction_integrand(u: Any, v: Any, w: Any) -> Any:
    """:math:`a(u, v) = \\int_\\Omega k\\,\\nabla u\\cdot\\nabla v`, with ``w.k`` at the quadrature points."""
    from skfem.helpers import dot, grad

    return w.k * dot(grad(u), grad(v))


def exchange_integrand(u: Any, v: Any, w: Any) -> Any:
    """:math:`r(u, v) = \\int_\\Gamma \\beta\\,u\\,v\\,ds`, :math:`\\beta = -\\partial q/\\partial T` at the facet
    quadrature points (``h`` for convection): the Robin term of an affine flux :math:`q = q_0 - \\beta T`."""
    return w.beta * u * v


def assemble(integrand: Callable[..., Any], basis: Any, **coefficients: FloatArray) -> sp.csr_matrix:
    """``skfem.asm(BilinearForm(integrand), basis, ...)`` with each coefficient given as a flat array
    over the quadrature points of ``basis`` (in the order of :attr:`QuadratureOperators.points`)."""
    import skfem

    shaped = {name: np.asarray(c, dtype=float).reshape(np.shape(basis.dx)) for name, c in coefficients.items()}
    return skfem.asm(skfem.BilinearForm(integrand), basis, **shaped).tocsr()


# -- quadrature operators: the forms as sparse matrices --------------------------------------
@dataclass(frozen=True)
class Pattern:
    """The sparsity pattern of the matrices assembled on a Lagrange basis: every pair :math:`(i, j)` of
    DOFs of a common element, in CSR order (rows ascending, columns ascending in each row).

    M, K(T), C(T) and Newton's Jacobian all live on it, so each is the vector of its entries on
    the pattern (``entries``), and sums of them are sums of vectors. Built from the element DOFs,
    not from computed values (a gradient, or an entry, can be exactly zero).
    """

    n: int  # the number of DOFs: the matrices are n x n
    rows: IntArray  # the row of each entry
    cols: IntArray  # the column of each entry
    indptr: IntArray  # CSR row pointers

    @classmethod
    def of(cls, element_dofs: IntArray, n: int) -> Pattern:
        """The pattern of the elements' DOFs ``element_dofs`` (``(n_basis, n_elements)``) among ``n`` DOFs."""
        dofs = np.asarray(element_dofs, dtype=np.int64)
        keys = np.unique((dofs[:, None, :] * n + dofs[None, :, :]).ravel())
        rows, cols = np.divmod(keys, n)
        return cls(int(n), rows, cols, np.searchsorted(rows, np.arange(n + 1)))

    @property
    def nnz(self) -> int:
        return int(self.rows.size)

    def position(self, i: IntArray, j: IntArray) -> IntArray:
        """The index of entry :math:`(i, j)` in the entries (ValueError where it is not in the pattern)."""
        keys = self.rows * self.n + self.cols
        wanted = np.asarray(i, dtype=np.int64) * self.n + np.asarray(j, dtype=np.int64)
        at = np.minimum(np.searchsorted(keys, wanted), self.nnz - 1)
        if not np.array_equal(keys[at], wanted):
            raise ValueError("entries outside the sparsity pattern of the element DOFs")
        return at

    def entries(self, A: sp.spmatrix) -> FloatArray:
        """The entries of the sparse matrix ``A`` on the pattern (zero where ``A`` has none)."""
        coo = sp.coo_matrix(A)
        return np.bincount(self.position(coo.row, coo.col), weights=coo.data, minlength=self.nnz)

    def matrix(self, entries: FloatArray) -> sp.csr_matrix:
        """The CSR matrix with ``entries`` on the pattern."""
        return sp.csr_matrix((entries, self.cols, self.indptr), shape=(self.n, self.n))

    def matvec(self, entries: FloatArray, x: FloatArray) -> FloatArray:
        """:math:`(A x)_i = \\sum_j A_{ij} x_j` for the matrix A with ``entries``."""
        return np.bincount(self.rows, weights=entries * x[self.cols], minlength=self.n)


@dataclass(frozen=True)
class Block:
    """The square block :math:`A_{II}` (``A[I][:, I]``) of the matrices on a :class:`Pattern`, for the
    DOFs ``I``: which entries it takes, in CSC order, and a CSC matrix of that fixed structure
    whose values are replaced at each :meth:`solve` (so nothing is indexed or checked again)."""

    take: IntArray  # the pattern entries of the block, column by column
    matrix: sp.csc_matrix

    @classmethod
    def of(cls, pattern: Pattern, dofs: IntArray) -> Block:
        """The block of ``pattern`` on the rows and columns ``dofs`` (ascending)."""
        local = np.full(pattern.n, -1, dtype=np.int64)
        local[dofs] = np.arange(len(dofs))
        r, c = local[pattern.rows], local[pattern.cols]
        inside = np.flatnonzero((r >= 0) & (c >= 0))
        take = inside[np.lexsort((r[inside], c[inside]))]
        indptr = np.searchsorted(c[take], np.arange(len(dofs) + 1))
        structure = (np.zeros(take.size), r[take].astype(np.int32), indptr.astype(np.int32))
        return cls(take, sp.csc_matrix(structure, shape=(len(dofs),) * 2))

    def values(self, entries: FloatArray) -> FloatArray:
        """The block's values, column by column, from a matrix's ``entries`` on the pattern."""
        return entries[self.take]

    def solve(self, entries: FloatArray, b: FloatArray) -> FloatArray:
        """:math:`A_{II}^{-1} b` (SuperLU, :func:`~methods.linalg.factorize`) for the matrix A with ``entries`` on the pattern."""
        self.matrix.data = self.values(entries)
        return factorize(self.matrix).solve(b)


@dataclass(frozen=True)
class ElementForms:
    """The forms element by element, summed onto a :class:`Pattern`: the basis functions of each element
    at its quadrature points, and the pattern entry of each element matrix entry.

    An element matrix is a product over the element's quadrature points, e.g.
    :math:`K^e_{ab} = \\sum_q w_q k_q \\nabla\\phi_a\\cdot\\nabla\\phi_b (x_q)`; entry :math:`(a, b)` of element e
    adds to :math:`(\\text{dofs}[a, e], \\text{dofs}[b, e])` (``position[e, a, b]``). These are the sums of
    :class:`QuadratureOperators`' products :math:`G^T W G` taken element by element.
    """

    pattern: Pattern
    value: FloatArray  # (n_elements, n_basis, n_qp): phi_a at the element's quadrature points
    grad: FloatArray  # (dim, n_elements, n_basis, n_qp), or (0, ...) without gradients
    weights: FloatArray  # (n_elements, n_qp)
    position: IntArray  # (n_elements, n_basis, n_basis)

    def per_element(self, f: FloatArray) -> FloatArray:
        """The weights times ``f`` (given at all quadrature points), one row per element."""
        return self.weights * np.reshape(f, self.weights.shape)

    def summed(self, local: FloatArray) -> FloatArray:
        """The entries on the pattern of the sum of the element matrices ``local`` (``(n_elements, n_basis, n_basis)``)."""
        return np.bincount(self.position.ravel(), weights=local.ravel(), minlength=self.pattern.nnz)

    def weighted_mass(self, c: FloatArray) -> FloatArray:
        """The entries of :math:`\\int c\\,\\phi_j\\phi_i`."""
        wc = self.per_element(c)[:, None, :]
        return self.summed((self.value * wc) @ self.value.transpose(0, 2, 1))

    def conduction(self, kq: FloatArray) -> FloatArray:
        """The entries of :math:`\\int k\\,\\nabla\\phi_j\\cdot\\nabla\\phi_i`."""
        wk = self.per_element(kq)[None, :, None, :]
        return self.summed(np.sum((self.grad * wk) @ self.grad.transpose(0, 1, 3, 2), axis=0))

    def conduction_derivative(self, dkq: FloatArray, grad_T: FloatArray) -> FloatArray:
        """The entries of :math:`\\int k'\\,\\phi_j\\,\\nabla T\\cdot\\nabla\\phi_i`, with ``grad_T`` (``(dim, n_qp_total)``)
        the gradient of :math:`T_h` at the quadrature points."""
        c = self.per_element(dkq)[None] * grad_T.reshape((-1,) + self.weights.shape)
        return self.summed(np.sum(self.grad * c[:, :, None, :], axis=0) @ self.value.transpose(0, 2, 1))


@dataclass(frozen=True)
class QuadratureOperators:
    """Values and gradients of the basis at all quadrature points, as sparse matrices.

    With :math:`x_q` the quadrature points and :math:`w_q` their weights (Jacobian included),
    ``value[q, j] = phi_j(x_q)`` and ``grad[d][q, j] = d phi_j / d x_d (x_q)``, so that
    :math:`T_h(x_q) = (\\text{value}\\,T)_q` and any form is a weighted product, e.g.
    :math:`\\int f v \\approx \\text{value}^T (w f)`. With ``elements`` (:class:`ElementForms`, built
    for a :class:`Pattern`) the matrices are assembled element by element onto the pattern, and
    their entries there are at hand (``*_entries``) for sums without sparse-matrix arithmetic.
    """

    value: sp.csr_matrix
    grad: tuple[sp.csr_matrix, ...]
    weights: FloatArray
    points: FloatArray  # (dim, n_quadrature_points)
    elements: ElementForms | None = None

    def load(self, f: FloatArray) -> FloatArray:
        """:math:`\\int f\\,\\phi_i` for ``f`` given at the quadrature points."""
        return self.value.T @ (self.weights * f)

    def weighted_mass(self, c: FloatArray) -> sp.csr_matrix:
        """:math:`\\int c\\,\\phi_j\\phi_i` for ``c`` given at the quadrature points (over facets: the
        derivative of :math:`\\int q(T_h)\\phi_i\\,ds` with ``c`` = dq/dT)."""
        if self.elements is not None:
            return self.elements.pattern.matrix(self.elements.weighted_mass(c))
        return (self.value.T @ sp.diags(self.weights * c) @ self.value).tocsr()

    def conduction(self, kq: FloatArray) -> sp.csr_matrix:
        """:math:`K_{ij} = \\int k\\,\\nabla\\phi_j\\cdot\\nabla\\phi_i` with ``kq`` = k at the quadrature points."""
        if self.elements is not None:
            return self.elements.pattern.matrix(self.elements.conduction(kq))
        W = sp.diags(self.weights * kq)
        return sum((G.T @ W @ G for G in self.grad), sp.csr_matrix((self.value.shape[1],) * 2)).tocsr()

    def conduction_derivative(self, dkq: FloatArray, T: FloatArray) -> sp.csr_matrix:
        """:math:`C_{ij} = \\int k'(T)\\,\\phi_j\\,\\nabla T\\cdot\\nabla\\phi_i`: the derivative of
        :math:`K(T)T` beyond :math:`K(T)` (Newton's Jacobian is :math:`K(T) + C(T)`)."""
        if self.elements is not None:
            return self.elements.pattern.matrix(self.conduction_derivative_entries(dkq, T))
        out = sp.csr_matrix((self.value.shape[1],) * 2)
        for G in self.grad:
            out = out + G.T @ sp.diags(self.weights * dkq * (G @ T)) @ self.value
        return out.tocsr()

    def conduction_derivative_entries(self, dkq: FloatArray, T: FloatArray) -> FloatArray:
        """:meth:`conduction_derivative` as its entries on the pattern of ``elements``."""
        assert self.elements is not None
        return self.elements.conduction_derivative(dkq, np.stack([G @ T for G in self.grad]))


def quadrature_operators(basis: Any, gradients: bool = True, pattern: Pattern | None = None) -> QuadratureOperators:
    """Build :class:`QuadratureOperators` from a scikit-fem ``Basis`` or ``FacetBasis``
    (``gradients=False``: values only, enough for loads and weighted masses); with a ``pattern``
    (of the cell basis, for a ``FacetBasis`` too) also its :class:`ElementForms` on that pattern."""
    dofs = basis.element_dofs  # (n_basis, n_elements)
    n_basis, n_elem = dofs.shape
    n_qp = basis.dx.shape[1]
    rows = np.broadcast_to(np.arange(n_elem * n_qp).reshape(n_elem, n_qp)[None], (n_basis, n_elem, n_qp))
    cols = np.broadcast_to(dofs[:, :, None], (n_basis, n_elem, n_qp))
    shape = (n_elem * n_qp, basis.N)

    def matrix(values: FloatArray) -> sp.csr_matrix:
        return sp.coo_matrix((values.ravel(), (rows.ravel(), cols.ravel())), shape=shape).tocsr()

    phi = [basis.basis[i][0] for i in range(n_basis)]
    values = np.stack([np.asarray(f) for f in phi])  # (n_basis, n_elements, n_qp)
    value = matrix(values)
    dim = basis.mesh.dim()
    grads = np.stack([np.asarray(f.grad) for f in phi], axis=1) if gradients else np.zeros((0,) + values.shape)
    grad = tuple(matrix(g) for g in grads)  # grads: (dim, n_basis, n_elements, n_qp)
    points = np.asarray(basis.global_coordinates()).reshape(dim, -1)
    weights = np.asarray(basis.dx)
    elements = None
    if pattern is not None:
        position = pattern.position(dofs.T[:, :, None], dofs.T[:, None, :])
        elements = ElementForms(pattern, values.transpose(1, 0, 2), grads.transpose(0, 2, 1, 3), weights, position)
    return QuadratureOperators(value, grad, weights.ravel(), points, elements)


# -- data: as fields at the quadrature points, or interpolated first ---------------------------
@dataclass(frozen=True)
class Interpolant:
    """The Lagrange interpolant :math:`f_h = \\sum_{j \\in \\text{dofs}} f(x_j, t)\\,\\phi_j` of a field ``f``
    on some DOFs (the others zero), as a field at the quadrature points of ``ops``: it is called
    with those points only, and returns :math:`f_h` there."""

    field: Callable[[FloatArray, float], npt.ArrayLike]
    dofs: IntArray
    doflocs: FloatArray  # (dim, len(dofs)): the coordinates of those DOFs
    ops: QuadratureOperators

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        if np.shape(x)[-1] != self.ops.value.shape[0]:
            raise ValueError("an Interpolant is evaluated at the quadrature points it was built for")
        nodal = np.zeros(self.ops.value.shape[1])
        nodal[self.dofs] = evaluate_field(self.field, self.doflocs, t)
        return self.ops.value @ nodal


def condition_data(condition: FluxCondition) -> dict[str, Any] | None:
    """The data of a flux condition by name (``Convection``: ``h``, ``ambient``); None for a
    condition that is not a dataclass (its data cannot be told apart)."""
    if not dataclasses.is_dataclass(condition):
        return None
    return {f.name: getattr(condition, f.name) for f in dataclasses.fields(condition)}


def interpolated(condition: FluxCondition, interpolant: Callable[[Any], Interpolant]) -> FluxCondition:
    """``condition`` with each datum that is a field replaced by ``interpolant(field)``; numbers stay."""
    data = condition_data(condition)
    if data is None:
        raise ParameterError(f"data='interpolation' needs flux conditions with named data (dataclasses); "
                             f"{type(condition).__name__} is not one")
    changes = {name: interpolant(f) for name, f in data.items() if callable(f)}
    return dataclasses.replace(condition, **changes) if changes else condition  # type: ignore[type-var]


def is_insulation(condition: FluxCondition) -> bool:
    """True for ``Neumann(0)``: a flux condition that adds nothing to the weak form."""
    return isinstance(condition, Neumann) and not callable(condition.flux) and float(condition.flux) == 0.0


@dataclass(frozen=True)
class FluxPart:
    """A boundary part with flux conditions, :math:`k\\,\\partial_n T = q(x, t, T)`: the facet basis and
    quadrature of its facets, and its conditions (their data as the solver treats them)."""

    name: str
    basis: Any  # skfem.FacetBasis on the facets of the part
    ops: QuadratureOperators
    conditions: tuple[FluxCondition, ...]

    @property
    def depends_on_T(self) -> bool:
        """True when a condition's flux depends on the temperature (convection, radiation)."""
        return any(c.depends_on_T for c in self.conditions)

    @property
    def steady(self) -> bool:
        """True when no datum is a field, so that ``q`` does not change in time."""
        data = [condition_data(c) for c in self.conditions]
        return all(d is not None and not any(callable(v) for v in d.values()) for d in data)

    def flux(self, t: float, T: FloatArray | None = None) -> FloatArray:
        """:math:`q(x_q, t, T_h(x_q))` at the quadrature points, summed over the conditions (``T`` None: :math:`T_h = 0`)."""
        return self._sum(lambda c, x, Tq: c.inward_flux(x, t, Tq), T)

    def flux_derivative(self, t: float, T: FloatArray | None = None) -> FloatArray:
        """:math:`\\partial q/\\partial T (x_q, t, T_h(x_q))`, summed over the conditions."""
        return self._sum(lambda c, x, Tq: c.d_inward_flux(x, t, Tq), T)

    def _sum(self, term: Callable[[FluxCondition, FloatArray, FloatArray], FloatArray], T: FloatArray | None) -> FloatArray:
        x = self.ops.points
        Tq = self.ops.value @ T if T is not None else np.zeros(x.shape[1])
        total = term(self.conditions[0], x, Tq)
        for c in self.conditions[1:]:
            total = total + term(c, x, Tq)
        return total


# -- probes -------------------------------------------------------------------------------------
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


class MeshProbeInterpolator:
    """Evaluate the FE function on a meshed domain (``Disk``, ``Polygon``, ...) at points ``x``.

    Each point is located in the straight triangulation of the mesh vertices (a curved P2 cell
    differs from its straight triangle only by the cap between chord and arc) and mapped back
    to the reference cell (through the quadratic map on a curved mesh). A point of the domain
    outside every cell (between a curved boundary and its chords) is moved to the closest point
    of the nearest boundary facet, a distance of :math:`O(h^2)`; points outside the domain are an
    error. Probe matrices are cached per point set.
    """

    def __init__(self, basis: Any, domain: Any, cache_size: int = 8) -> None:
        from matplotlib.tri import Triangulation

        self._basis, self._domain = basis, domain
        mesh = basis.mesh
        p, t = np.asarray(mesh.p, dtype=float), np.asarray(mesh.t)
        self._finder = Triangulation(p[0], p[1], t.T).get_trifinder()
        boundary = mesh.boundary_facets()
        f = mesh.facets[:, boundary]
        self._a, self._b = p[:, f[0]], p[:, f[1]]
        self._cell = mesh.f2t[0, boundary]
        self._inward = p[:, t[:, self._cell]].mean(axis=1)  # the centroid of each boundary facet's cell
        self._affine = bool(getattr(mesh, "affine", True))  # False for the quadratic MeshTri2
        self._cache: dict[tuple[tuple[int, ...], int], sp.csr_matrix] = {}
        self._cache_size = cache_size

    def __call__(self, x: FloatArray, nodal: FloatArray) -> FloatArray:
        x = np.ascontiguousarray(np.asarray(x, dtype=float).reshape(2, -1))
        key = (x.shape, hash(x.tobytes()))
        P = self._cache.get(key)
        if P is None:
            inside = self._domain.contains(x, tol=1e-9 * max(self._domain.lengths))
            if not inside.all():
                raise ValueError(f"point {x[:, np.argmin(inside)].tolist()} lies outside the domain")
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            P = self._cache[key] = self.probes(x)
        return P @ np.asarray(nodal, dtype=float)

    def probes(self, x: FloatArray) -> sp.csr_matrix:
        """The matrix of basis values at ``x``, :math:`P_{ij} = \\phi_j(x_i)` (as ``basis.probes``, with the
        cells found here)."""
        basis = self._basis
        x, cells = self.located(x)
        ref = basis.mapping.invF(x[:, :, None], tind=cells)
        phis = np.array([basis.elem.gbasis(basis.mapping, ref, k, tind=cells)[0] for k in range(basis.Nbfun)]).ravel()
        rows = np.tile(np.arange(x.shape[1]), basis.Nbfun)
        cols = basis.element_dofs[:, cells].ravel()
        return sp.coo_matrix((phis, (rows, cols)), shape=(x.shape[1], basis.N)).tocsr()

    def located(self, x: FloatArray) -> tuple[FloatArray, IntArray]:
        """The points and their cells: ``x`` itself in its straight cell, or in the curved cell of the
        nearest boundary facet if it lies there, or else moved onto that facet (a hair towards its cell)."""
        out = x.copy()
        cells = np.asarray(self._finder(x[0], x[1]), dtype=np.int64)
        ab = self._b - self._a
        for i in np.flatnonzero(cells < 0):
            s = np.clip(((x[:, i, None] - self._a) * ab).sum(axis=0) / (ab * ab).sum(axis=0), 0.0, 1.0)
            foot = self._a + s * ab
            j = int(np.argmin(np.hypot(*(foot - x[:, i, None]))))
            cells[i] = self._cell[j]
            if not self._in_cell(x[:, i], cells[i]):
                out[:, i] = foot[:, j] + 1e-9 * (self._inward[:, j] - foot[:, j])
        return out, cells

    def _in_cell(self, x: FloatArray, cell: int) -> bool:
        """Whether ``x`` lies in the (curved) cell ``cell``: its reference coordinates in the triangle."""
        if self._affine:
            return False  # a straight cell: the triangulation's search was final
        try:
            X = self._basis.mapping.invF(x[:, None, None], tind=np.array([cell]))[:, 0, 0]
        except Exception:  # the quadratic map's Newton iteration did not converge: not in the cell
            return False
        eps = 1e-12
        return bool(X[0] >= -eps and X[1] >= -eps and 1.0 - X[0] - X[1] >= -eps)


# -- the linear step ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Exchange:
    """The exchange (Robin) matrix :math:`R = \\sum_\\Gamma \\int \\beta\\,\\phi_j\\phi_i\\,ds` at one time, with
    :math:`\\beta = -\\partial q/\\partial T` at the facet quadrature points; ``version`` counts the changes
    of :math:`\\beta` (None matrix: no temperature-dependent flux)."""

    version: int
    beta: tuple[FloatArray, ...]
    matrix: sp.csr_matrix | None


@dataclass
class _Stepper:
    """The linear theta step for one step size ``h``, condensed and factorised."""

    h: float
    explicit: sp.csr_matrix  # (M/h - (1-theta) (K + R_old))[free, :]
    coupling: sp.csr_matrix  # (M/h + theta (K + R_new))[free, dirichlet]
    solve: Callable[[FloatArray], FloatArray]
    nnz: int


@register_solver
class FemSkfem(LagrangeFem):
    """scikit-fem Lagrange P1/P2 with the theta scheme or BDF2; Newton or Picard for k(T), k(x, T) and radiation.

    Supports every flux condition (Neumann, convection, radiation and their sums), k(x, T),
    :math:`\\rho c(x)` and regions on boxes in 1D-3D, on every cell type below, and on the meshed 2D
    domains (disk, annulus, polygon, gmsh model) on triangles.

    Parameters
    ----------
    degree : 1 | 2
        Polynomial degree of the Lagrange element.
    cell : "auto" | "interval" | "triangle" | "quadrilateral" | "tetrahedron" | "hexahedron"
        Cell type; ``"auto"`` (or None) is interval / quadrilateral / hexahedron in 1D / 2D / 3D.
    theta : float in [0, 1]
        1 backward Euler, 0.5 Crank-Nicolson.
    dt : float | "auto"
        Time step; the last step before each output time is shortened to land on it. ``"auto"``
        (the default): :func:`comparison.timestep.implicit_step`, from the problem's diffusion
        time per cell and its output times (counter ``dt``).
    time_integrator : "theta" | "bdf2"
        ``"theta"`` (the default) the theta scheme with ``theta``; ``"bdf2"`` the two-step backward
        differentiation formula (second order, L-stable), started by one backward-Euler step (or the
        Rannacher half steps), variable-step after a shortened step
        (:func:`~methods.fem_common.march`, :class:`~methods.fem_common.Step`).
    rannacher_steps : int
        Rannacher start-up: the first ``rannacher_steps`` steps are each taken as two backward
        Euler half steps (0: none). Keeps Crank-Nicolson second order after rough data (a jump
        between the initial and the boundary data). ``startup_steps`` is its former name.
    nonlinear_solver : "newton" | "picard"
    nonlinear_tol : float
        A step has converged when the max-norm of the update is below ``nonlinear_tol * max(1, |T|_max)``.
    max_iterations : int
        Iterations allowed per step before :class:`ConvergenceError`.
    data : "quadrature" | "interpolation"
        How the source and the boundary data enter (module docstring): the fields evaluated at
        the quadrature points (default), or their Lagrange interpolants integrated by the same rule.
    quadrature_degree : int >= 2 or None
        Degree of the quadrature rule of every cell and facet integral; None:
        :func:`~methods.fem_common.default_quadrature_degree` (2p on intervals and simplices,
        2 d p on quadrilaterals and hexahedra).

    Counters (:data:`comparison.records.COUNTERS`): ``steps``, ``dofs``, ``nnz`` (of the condensed
    system matrix), ``factorizations``, ``nonlinear_iterations`` (Newton or Picard, summed over the
    steps) and, for nonlinear problems, ``nonlinear_solver``; besides them ``cells``.
    """

    name = "fem-skfem"
    description = "scikit-fem Lagrange P1/P2 FEM, theta scheme or BDF2 (Newton/Picard for k(T) and radiation)"
    requires = ("skfem",)
    features = frozenset({"convection", "radiation", "flux-sum", "k(x)", "heat-capacity(x)", "regions",
                          "domain:disk", "domain:annulus", "domain:polygon", "domain:gmshdomain"})
    parameters = {
        "degree": 1,
        "cell": "auto",
        "theta": 1.0,
        "time_integrator": "theta",
        "rannacher_steps": 0,
        "dt": "auto",
        "nonlinear_solver": "newton",
        "nonlinear_tol": 1e-10,
        "max_iterations": 50,
        "data": "quadrature",
        "quadrature_degree": None,
    }
    choices = {
        "degree": (1, 2),
        "cell": CELL_CHOICES,
        "nonlinear_solver": ("newton", "picard"),
        "data": DATA_CHOICES,
        "time_integrator": TIME_INTEGRATORS,
    }

    @classmethod
    def resolve(cls, params: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The checks of :meth:`LagrangeFem.resolve`, and ``quadrature_degree`` an integer >= 2 or None
        (scikit-fem takes a rule of degree 2 for 0 and 1, so those would not mean what they say)."""
        p = super().resolve(params)
        q = p["quadrature_degree"]
        if q is not None:
            if not (float(q).is_integer() and q >= 2):
                raise ParameterError(f"{cls.name}: quadrature_degree={q:g} must be an integer of at least 2 (or None)")
            p["quadrature_degree"] = int(q)
        return p

    # -- setup -------------------------------------------------------------------------
    def setup(self, problem: Problem, resolution: int, **params: Any) -> None:
        p = self.begin_setup(problem, resolution, params)
        import skfem

        self.part_facets: dict[str, IntArray] | None = None
        if isinstance(problem.domain, Box):
            self.mesh = structured_mesh(problem.domain, int(resolution), self.cell)
        else:
            mesh, self.part_facets = domain_mesh(problem.domain, int(resolution))
            self.mesh = isoparametric_mesh(mesh, problem.domain, self.part_facets) if p["degree"] == 2 else mesh
        self.quadrature_degree = p["quadrature_degree"] or default_quadrature_degree(self.cell, p["degree"])
        try:
            self.basis = skfem.Basis(self.mesh, lagrange_element(self.cell, p["degree"]), intorder=self.quadrature_degree)
        except NotImplementedError as exc:
            raise ParameterError(f"{self.name}: quadrature_degree={self.quadrature_degree} on {self.cell}s: {exc}") from None
        self.doflocs = np.asarray(self.basis.doflocs, dtype=float)

        #: each Dirichlet side's condition and DOFs, in mapping order (a later side wins at shared corners)
        self.dirichlet_parts = [(cond, self.boundary_dofs(side)) for side, cond in problem.boundary.items()
                                if isinstance(cond, Dirichlet)]
        mask = np.zeros(self.basis.N, dtype=bool)
        for _, dofs in self.dirichlet_parts:
            mask[dofs] = True
        self.dirichlet_dofs = np.flatnonzero(mask)
        self.free_dofs = np.flatnonzero(~mask)

        #: the pattern every matrix of the Newton iterations lives on (only these iterations need it)
        self.pattern = None if problem.is_linear else Pattern.of(self.basis.element_dofs, self.basis.N)
        self.ops = quadrature_operators(self.basis, gradients=problem.has_nonlinear_conductivity, pattern=self.pattern)
        self.M = self.mass_matrix()
        self.K = None if problem.has_nonlinear_conductivity else self.conduction_matrix()
        if self.pattern is not None:
            self.free_block = Block.of(self.pattern, self.free_dofs)
            self.mass_entries = self.pattern.entries(self.M)
            self.conduction_entries_fixed = None if self.K is None else self.pattern.entries(self.K)
        self.parts = [self.flux_part(side) for side in problem.flux_sides
                      if not all(is_insulation(c) for c in problem.flux_conditions(side))]
        # the load holds the source, the prescribed fluxes and, for a linear problem, q_0 of the affine ones
        self.load_parts = [part for part in self.parts if problem.is_linear or not part.depends_on_T]
        self.exchange_parts = [part for part in self.parts if part.depends_on_T]
        self._steady_load = not callable(problem.source) and all(part.steady for part in self.load_parts)
        self._steppers: dict[tuple[float, float, int | None, int], _Stepper] = {}
        self._exchange: Exchange | None = None
        self._nnz = self._factorizations = 0

    def boundary_dofs(self, side: str) -> IntArray:
        """The DOFs on boundary part ``side``: on a box those at ``domain.side_mask``; on a meshed domain
        those of the part's facets (vertices and, for P2, the edge midpoints, on the curve or not)."""
        if self.part_facets is None:
            return np.flatnonzero(self.problem.domain.side_mask(side, self.doflocs))
        return np.unique(self.basis.get_dofs(self.part_facets[side]).all()).astype(np.int64)

    def dirichlet_values(self, t: float) -> FloatArray:
        """The prescribed temperatures :math:`g(x_j, t)` on the Dirichlet DOFs (in ``dirichlet_dofs`` order)."""
        values = np.zeros(self.basis.N)
        for cond, dofs in self.dirichlet_parts:
            values[dofs] = evaluate_field(cond.value, self.doflocs[:, dofs], t)
        return values[self.dirichlet_dofs]

    def _constant_dirichlet(self, t_end: float) -> FloatArray | None:
        """The Dirichlet values as one read-only array where no part's data change in time
        (:func:`comparison.problem.varies_in_time`), else None: evaluated once, not at every step."""
        if any(varies_in_time(cond.value, self.doflocs[:, dofs], t_end) for cond, dofs in self.dirichlet_parts):
            return None
        g = self.dirichlet_values(0.0)
        g.flags.writeable = False
        return g

    def mass_matrix(self) -> sp.csr_matrix:
        """:math:`M = m(\\phi_j, \\phi_i)` (:func:`mass_integrand`); a heat capacity that is one number
        scales scikit-fem's ``mass``."""
        from skfem.models.poisson import mass

        problem = self.problem
        if not problem.regions and not problem.material.varying_heat_capacity:
            return (problem.material.heat_capacity * self._asm(mass)).tocsr()
        return assemble(mass_integrand, self.basis, rho_c=problem.heat_capacity(self.ops.points))

    def conduction_matrix(self) -> sp.csr_matrix:
        """:math:`K = a(\\phi_j, \\phi_i)` (:func:`conduction_integrand`) for a conductivity independent of
        T; one number scales scikit-fem's ``laplace``."""
        from skfem.models.poisson import laplace

        problem = self.problem
        if not problem.regions and not callable(problem.material.conductivity):
            return (problem.material.conductivity * self._asm(laplace)).tocsr()
        x = self.ops.points
        return assemble(conduction_integrand, self.basis, k=problem.conductivity(np.zeros(x.shape[1]), x))

    def _asm(self, form: Any) -> sp.spmatrix:
        import skfem

        return skfem.asm(form, self.basis)

    def flux_part(self, side: str) -> FluxPart:
        """The :class:`FluxPart` of ``side``: a ``FacetBasis`` on its facets with the solver's quadrature
        degree, and its conditions, with their data interpolated for ``data="interpolation"``."""
        import skfem

        domain = self.problem.domain
        if self.part_facets is None:
            facets = self.mesh.facets_satisfying(lambda x: domain.side_mask(side, x), boundaries_only=True)
        else:
            facets = self.part_facets[side]
        basis = skfem.FacetBasis(self.mesh, self.basis.elem, facets=facets, intorder=self.quadrature_degree)
        ops = quadrature_operators(basis, gradients=False, pattern=self.pattern)
        conditions = self.problem.flux_conditions(side)
        if self.params["data"] == "interpolation":
            dofs = self.boundary_dofs(side)

            def interpolant(f: Any) -> Interpolant:
                return Interpolant(f, dofs, self.doflocs[:, dofs], ops)

            conditions = tuple(interpolated(c, interpolant) for c in conditions)
        return FluxPart(side, basis, ops, conditions)

    # -- pieces of the step ---------------------------------------------------------------
    def source(self, t: float) -> FloatArray:
        """The source at the quadrature points: :math:`s(x_q, t)`, or its interpolant :math:`s_h(x_q)`."""
        if self.params["data"] == "interpolation":
            return self.ops.value @ self.problem.source_values(self.doflocs, t)
        return self.problem.source_values(self.ops.points, t)

    def load(self, t: float) -> FloatArray:
        """:math:`F(t) = \\int s\\,v + \\sum_\\Gamma \\int q_0\\,v\\,ds`: the source, the prescribed fluxes and,
        on a linear problem, the part :math:`q_0 = q(x, t, 0)` of each affine flux."""
        F = np.zeros(self.basis.N)
        if self.problem.has_source:
            F += self.ops.load(self.source(t))
        for part in self.load_parts:
            F += part.ops.load(part.flux(t))
        return F

    def exchange(self, t: float) -> Exchange:
        """The exchange matrix :math:`R(t)` of the affine fluxes of a linear problem (:func:`exchange_integrand`);
        assembled again only when :math:`\\beta` at the facet quadrature points changes."""
        beta = tuple(-part.flux_derivative(t) for part in self.exchange_parts)
        current = self._exchange
        if current is not None and all(np.array_equal(a, b) for a, b in zip(beta, current.beta)):
            return current
        matrix = None
        for part, b in zip(self.exchange_parts, beta):
            R = assemble(exchange_integrand, part.basis, beta=b)
            matrix = R if matrix is None else matrix + R
        self._exchange = Exchange(0 if current is None else current.version + 1, beta, matrix)
        return self._exchange

    def stepper(self, h: float, theta: float, old: Exchange, new: Exchange) -> _Stepper:
        """The factorised linear step for step size ``h``, ``theta`` and the exchange matrices at the old
        and the new time (cached; steppers of exchange matrices no longer current are dropped)."""
        key = (float(f"{h:.12g}"), float(theta), old.version if theta < 1.0 else None, new.version)
        if key not in self._steppers:
            self._steppers = {k: s for k, s in self._steppers.items() if k[3] >= old.version}
            I, D = self.free_dofs, self.dirichlet_dofs
            A = (self.M / h + theta * self.stiffness(new)).tocsr()
            E = (self.M / h - (1.0 - theta) * self.stiffness(old)).tocsr()
            A_II = A[I][:, I].tocsc()
            solve = factorize(A_II).solve if I.size else (lambda b: np.zeros(0))
            self._factorizations += 1
            self._nnz = max(self._nnz, A_II.nnz)
            self._steppers[key] = _Stepper(h, E[I], A[I][:, D], solve, A_II.nnz)
        return self._steppers[key]

    def stiffness(self, exchange: Exchange) -> sp.csr_matrix:
        """:math:`K + R`: conduction plus exchange (just :math:`K` without a temperature-dependent flux)."""
        assert self.K is not None
        return self.K if exchange.matrix is None else (self.K + exchange.matrix)

    def linear_step(
        self, T: FloatArray, h: float, theta: float, g: FloatArray, F_theta: FloatArray, old: Exchange, new: Exchange
    ) -> FloatArray:
        """One theta step of the linear system, Dirichlet values ``g`` at the new time."""
        s = self.stepper(h, theta, old, new)
        out = np.empty_like(T)
        out[self.dirichlet_dofs] = g
        out[self.free_dofs] = s.solve(s.explicit @ T + F_theta[self.free_dofs] - s.coupling @ g)
        return out

    def conduction_entries(self, T: FloatArray) -> tuple[FloatArray, FloatArray | None]:
        """:math:`K(T)` as its entries on :attr:`pattern` (a nonlinear problem), and :math:`k'(T_h)` at the
        quadrature points (None for a k independent of T)."""
        if self.conduction_entries_fixed is not None:
            return self.conduction_entries_fixed, None
        problem, ops = self.problem, self.ops
        assert ops.elements is not None
        Tq = ops.value @ T
        return ops.elements.conduction(problem.conductivity(Tq, ops.points)), problem.d_conductivity(Tq, ops.points)

    def boundary_flux(self, t: float, T: FloatArray) -> FloatArray:
        """:math:`B(t, T) = \\sum_\\Gamma \\int q(x, t, T_h)\\,\\phi_i\\,ds` over the temperature-dependent fluxes."""
        return sum((part.ops.load(part.flux(t, T)) for part in self.exchange_parts), np.zeros(self.basis.N))

    def boundary_flux_derivative_entries(self, t: float, T: FloatArray) -> FloatArray:
        """:math:`\\partial B/\\partial T = \\sum_\\Gamma \\int \\partial_T q(x, t, T_h)\\,\\phi_j\\phi_i\\,ds` as its
        entries on :attr:`pattern`."""
        assert self.pattern is not None
        total = np.zeros(self.pattern.nnz)
        for part in self.exchange_parts:
            assert part.ops.elements is not None
            total += part.ops.elements.weighted_mass(part.flux_derivative(t, T))
        return total

    def nonlinear_step(
        self, T_old: FloatArray, h: float, theta: float, t_old: float, t: float, g: FloatArray, F_theta: FloatArray,
        start: FloatArray | None = None,
    ) -> tuple[FloatArray, int]:
        """One theta step of a nonlinear problem: Newton (Jacobian M/h + theta (K(T) + C(T) - dB/dT)) or
        Picard (C left out) iterations on the residual

        .. math:: R(T) = M (T - T^n)/h + \\theta\\,[K(T) T - B(t^{n+1}, T)]
                  + (1-\\theta)\\,[K(T^n) T^n - B(t^n, T^n)] - F_\\theta .

        Newton starts from ``start`` (default ``T_old``; BDF2 passes :math:`T^n`, ``T_old`` being its
        lagged state). Returns the new state and the number of iterations.

        Every matrix is the vector of its entries on :attr:`pattern` (M, K(T), C(T), dB/dT and J alike),
        and the correction solves with the block :math:`J_{II}` of the free DOFs (:class:`Block`).
        """
        I, D = self.free_dofs, self.dirichlet_dofs
        pattern, block = self.pattern, self.free_block
        assert pattern is not None
        tol, newton = self.params["nonlinear_tol"], self.params["nonlinear_solver"] == "newton"
        exchange = bool(self.exchange_parts)
        N_old: FloatArray | float = 0.0
        if theta < 1.0:
            N_old = pattern.matvec(self.conduction_entries(T_old)[0], T_old)
            if exchange:
                N_old = N_old - self.boundary_flux(t_old, T_old)
        T = (T_old if start is None else start).copy()
        T[D] = g
        if I.size == 0:
            return T, 0
        for it in range(1, self.params["max_iterations"] + 1):
            K, dk = self.conduction_entries(T)
            R = self.M @ (T - T_old) / h + theta * pattern.matvec(K, T) + (1.0 - theta) * N_old - F_theta
            J = self.mass_entries / h + theta * K
            if newton and dk is not None:
                J += theta * self.ops.conduction_derivative_entries(dk, T)
            if exchange:
                R = R - theta * self.boundary_flux(t, T)
                J -= theta * self.boundary_flux_derivative_entries(t, T)
            delta = block.solve(J, -R[I])
            T[I] += delta
            update = float(np.max(np.abs(delta), initial=0.0))
            if not np.isfinite(update):
                break
            if update <= tol * max(1.0, float(np.max(np.abs(T)))):
                self._nnz = int(np.count_nonzero(block.values(J)))  # as scipy's sums, which drop exact zeros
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
        self._nnz = self._factorizations = 0
        self._steppers, self._exchange = {}, None
        t_old = 0.0
        T_prev = T  # T^{n-1}, for BDF2
        X_old = self.exchange(0.0) if problem.is_linear else None
        g_fixed = self._constant_dirichlet(problem.t_end)
        for step in self.steps():
            t, h, theta, out = step.t, step.h, step.theta, step.out
            F_new = F_old if self._steady_load else self.load(t)
            F_theta = theta * F_new + (1.0 - theta) * F_old
            g = g_fixed if g_fixed is not None else self.dirichlet_values(t)
            # the old state of the step: T^n, or BDF2's T^n + lag (T^n - T^{n-1}) (methods.fem_common.Step)
            T_lagged = T + step.lag * (T - T_prev) if step.lag else T
            T_prev = T
            if X_old is not None:
                X_new = self.exchange(t) if self.exchange_parts else X_old
                T = self.linear_step(T_lagged, h, theta, g, F_theta, X_old, X_new)
                X_old = X_new
            else:
                T, its = self.nonlinear_step(T_lagged, h, theta, t_old, t, g, F_theta, start=T_prev)
                iterations += its
            steps += 1
            F_old, t_old = F_new, t
            if out is not None:
                values[out] = T
        counters: dict[str, Any] = {
            "steps": steps,
            "dt": self.dt,
            "dofs": int(self.basis.N),
            "nnz": int(self._nnz),
            "nonlinear_iterations": iterations,
            "factorizations": self._factorizations if problem.is_linear else iterations,
            "cells": int(self.mesh.nelements),
        }
        if not problem.is_linear:
            counters["nonlinear_solver"] = p["nonlinear_solver"]
        return Solution(
            points=self.doflocs,
            times=np.asarray(problem.output_times),
            values=values,
            counters=counters,
            interpolator=ProbeInterpolator(self.basis) if self.part_facets is None
            else MeshProbeInterpolator(self.basis, self.problem.domain),
        )


# -- a fine run as a reference ---------------------------------------------------------------
#: A fine run's settings: P2, Crank-Nicolson with Rannacher start-up, steps far below the spatial error.
SKFEM_REFERENCE = {"degree": 2, "theta": 0.5, "rannacher_steps": 2}
SKFEM_REFERENCE_VERSION = "1"


@dataclass(frozen=True, eq=False)
class SkfemReference:
    """A fine ``fem-skfem`` run as a field ``(x, t) -> values`` at the problem's output times
    (any domain, meshed ones included), with the settings it was made with."""

    solution: Solution
    resolution: int
    dt: float
    description: str

    def __call__(self, x: npt.ArrayLike, t: float) -> FloatArray:
        return self.solution.evaluate(np.asarray(x, dtype=float), float(t))


@register_reference("skfem")
def skfem_reference(problem: Problem, resolution: int = 97, dt: float | None = None, cache: bool = True) -> SkfemReference:
    """A fine P2 ``fem-skfem`` run of ``problem`` (``resolution`` points on the shortest edge of
    its bounding box; ``dt`` default a quarter of :func:`comparison.timestep.implicit_step`'s),
    kept in memory per problem fingerprint by :mod:`comparison.references`. For problems without
    an exact solution on domains the DOLFINx reference does not mesh (an L-shape, say)."""
    from comparison import references
    from comparison.timestep import implicit_step

    step = float(dt) if dt is not None else implicit_step(problem, problem.domain.spacing(resolution)) / 4

    def build() -> SkfemReference:
        solver = FemSkfem(**SKFEM_REFERENCE, dt=step)
        solver.setup(problem, int(resolution))
        return SkfemReference(solver.solve(), int(resolution), step,
                              f"fem-skfem P2 at N = {resolution}, Crank-Nicolson dt = {step:.3g}")

    return references.cached("skfem", SKFEM_REFERENCE_VERSION, problem, {"N": int(resolution), "dt": step}, build,
                             use=cache)
