"""Flux conditions on any boundary: the constraints of the boundary particles and how each
family of particle methods imposes them.

A flux constraint ``c`` sits on a boundary particle ``p_c`` that is not a Dirichlet particle,
with the outward unit normal :math:`\\mathbf n_c` of its boundary part and the prescribed
inward heat flux :math:`q_c = k\\,\\partial_n T` (:meth:`Problem.inward_flux
<comparison.problem.Problem.inward_flux>`: Neumann data, :math:`-h(T - T_\\infty)` for
convection, :math:`-\\varepsilon\\sigma(T^4 - T_\\infty^4)` for radiation, or their sum). A particle
carries one constraint per part it lies on (two at a polygon's vertex or a box's corner).

* Split methods (FO-SSPH, SPH; spec 2.3): pass 1 gives the flux vector
  :math:`\\mathbf q_i = k_i\\langle\\nabla T\\rangle_i`; on a constrained particle it is replaced by
  the nearest vector that meets the constraints :math:`N_i\\mathbf q = \\mathbf q_{n}` (the rows of
  :math:`N_i` its normals),

  .. math::  \\mathbf q \\leftarrow \\mathbf q - N_i^{\\mathsf T}(N_iN_i^{\\mathsf T})^{-1}(N_i\\mathbf q - \\mathbf q_n)
             = P_i\\mathbf q + B_i\\mathbf q_n,

  which for one normal is :math:`\\mathbf q - (\\mathbf n\\cdot\\mathbf q)\\mathbf n + \\mathbf n q_n`, and
  on a box side (:math:`\\mathbf n = \\pm\\mathbf e_a`) the overwrite of component ``a`` of spec 2.3
  (:func:`flux_projection`).
* Laplacian-form methods (MSPH, CSPM): the prescribed normal derivative
  :math:`g_c = q_c/k` replaces one equation of the particle's Taylor system by
  :math:`\\mathbf n_c\\cdot\\nabla T = g_c` (the equation of the gradient component along which
  :math:`\\mathbf n_c` is largest; :func:`taylor_form`, :func:`cspm_form`).
* Brookshaw: the truncated kernel sum is the weak zero-flux condition; a flux adds
  :math:`-(\\boldsymbol\\beta_i\\cdot\\mathbf n_c)\\,q_c` with
  :math:`\\boldsymbol\\beta_i = 2\\sum_j\\omega_{ij}(\\mathbf x_j - \\mathbf x_i)`
  (:func:`brookshaw_flux`), the spec 3.1 rule with the side's axis replaced by the normal.

Every family returns the flux's way into the right-hand side as a sparse matrix ``C``
(``n x m``): ``rho c dT/dt = A T + C q + s``, so convection (``q = a(t) + b T``) is linear
(``L = A + C diag(b) S``) and radiation enters the nonlinear right-hand side.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse

from comparison.problem import Convection, Neumann, Problem, Radiation, evaluate_field, varies_in_time

from . import operators as ops
from .kernels import Kernel
from .neighbours import Pairs

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class FluxBoundary:
    """The flux constraints of a particle set.

    Attributes
    ----------
    particle
        ``p_c``, shape ``(m,)``.
    normal
        Outward unit normals, shape ``(dim, m)``.
    part
        Index into ``parts`` of each constraint's boundary part.
    parts
        The boundary parts with flux conditions.
    n
        Number of particles.
    """

    particle: IntArray
    normal: FloatArray
    part: IntArray
    parts: tuple[str, ...]
    n: int

    @property
    def m(self) -> int:
        """Number of constraints."""
        return int(self.particle.size)

    @property
    def dim(self) -> int:
        return self.normal.shape[0]

    @property
    def axis_aligned(self) -> bool:
        """Whether every normal is :math:`\\pm\\mathbf e_a` (a box's sides): the spec 2.3 rule applies as it is."""
        return bool(np.all(np.sum(self.normal != 0.0, axis=0) == 1) and np.all(np.abs(self.normal[self.normal != 0]) == 1))

    def axis(self) -> tuple[IntArray, FloatArray]:
        """Per constraint: the axis ``a`` with the largest normal component and its sign."""
        a = np.argmax(np.abs(self.normal), axis=0)
        return a, np.sign(self.normal[a, np.arange(self.m)])

    def rows(self) -> list[BoolArray]:
        """Per axis: the particles with a constraint along it (:meth:`axis`), as the box's ``neumann_rows``."""
        a, _ = self.axis()
        out = [np.zeros(self.n, dtype=bool) for _ in range(self.dim)]
        for b in range(self.dim):
            out[b][self.particle[a == b]] = True
        return out

    def scatter(self) -> sparse.csr_matrix:
        """``E`` (``n x m``): :math:`(E v)_i = \\sum_{c: p_c = i} v_c`."""
        return sparse.csr_matrix((np.ones(self.m), (self.particle, np.arange(self.m))), shape=(self.n, self.m))

    def select(self) -> sparse.csr_matrix:
        """``S`` (``m x n``): :math:`(S T)_c = T_{p_c}`."""
        return sparse.csr_matrix(self.scatter().T)

    def replaced_axes(self) -> IntArray:
        """Per constraint, the gradient component its equation replaces: the largest component of
        its normal, or for a second constraint on the same particle the largest of the others."""
        a, _ = self.axis()
        a = a.copy()
        order = np.argsort(self.particle, kind="stable")
        p = self.particle[order]
        first = np.concatenate([[True], p[1:] != p[:-1]]) if p.size else np.zeros(0, bool)
        start = 0
        for k in range(1, p.size + 1):
            if k == p.size or first[k]:
                cs = order[start:k]
                used: set[int] = set()
                for c in cs:
                    mags = np.abs(self.normal[:, c]).copy()
                    mags[list(used)] = -1.0
                    a[c] = int(np.argmax(mags))
                    used.add(int(a[c]))
                start = k
        return a


def flux_boundary(problem: Problem, boundary: Any, normals: Any, dirichlet: BoolArray) -> FluxBoundary:
    """The constraints on the particles of every flux part (``boundary[part]``, ``normals[part]``
    of the particle set) that are not Dirichlet particles."""
    parts = tuple(problem.flux_sides)
    pa, no, pt = [], [], []
    for k, part in enumerate(parts):
        idx = np.asarray(boundary[part], dtype=np.intp)
        keep = ~dirichlet[idx]
        pa.append(idx[keep])
        no.append(np.asarray(normals[part], dtype=float)[:, keep])
        pt.append(np.full(int(keep.sum()), k, dtype=np.intp))
    dim = problem.dim
    return FluxBoundary(particle=np.concatenate(pa) if pa else np.zeros(0, np.intp),
                        normal=np.concatenate(no, axis=1) if no else np.zeros((dim, 0)),
                        part=np.concatenate(pt) if pt else np.zeros(0, np.intp), parts=parts, n=dirichlet.size)


# -- the data ---------------------------------------------------------------------------------------
def at_times(f: Any, x: FloatArray, ts: FloatArray) -> FloatArray:
    """The field ``f`` at the points ``x`` and every time of ``ts``: shape ``(len(ts), n)``.

    One call with the points tiled and ``t`` an array of the same length where ``f`` broadcasts
    so (checked against scalar calls at the first and last time, to 1e-14 relative), else one
    call per time."""
    ts = np.asarray(ts, dtype=float)
    n, K = x.shape[1], ts.size
    if not callable(f):
        return np.full((K, n), float(f))
    if K > 1 and n > 0:
        try:
            with np.errstate(all="ignore"):
                v = evaluate_field(f, np.tile(x, K), np.repeat(ts, n)).reshape(K, n)
            ok = all(_close(v[k], evaluate_field(f, x, float(ts[k]))) for k in (0, K - 1))
        except Exception:  # the field takes a scalar t only
            ok = False
        if ok:
            return v
    return np.stack([evaluate_field(f, x, float(t)) for t in ts]) if K else np.zeros((0, n))


def _close(a: FloatArray, b: FloatArray) -> bool:
    scale = float(np.max(np.abs(b))) if b.size else 0.0
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= 1e-14 * scale))


class BoundaryFluxes:
    """The prescribed inward fluxes of the constraints of ``fb`` at the particle positions ``x``:
    ``q = a(t) + b T + r(t, T)``, with ``a`` the Neumann data and ``h T_inf`` of convection,
    ``b = -h`` and ``r`` radiation (nonlinear)."""

    def __init__(self, problem: Problem, fb: FluxBoundary, x: FloatArray) -> None:
        self.problem, self.fb, self.m = problem, fb, fb.m
        self.groups: list[tuple[IntArray, FloatArray, tuple[Any, ...]]] = []
        for k, part in enumerate(fb.parts):
            c = np.flatnonzero(fb.part == k)
            if c.size:
                self.groups.append((c, x[:, fb.particle[c]], problem.flux_conditions(part)))
        conds = [cond for _, _, cs in self.groups for cond in cs]
        self.radiation = any(isinstance(cond, Radiation) for cond in conds)
        t_end = problem.t_end
        self.time_dependent = any(varies_in_time(f, xs, t_end) for _, xs, cs in self.groups for cond in cs
                                  for f in _fields(cond))
        #: whether the coefficient of T (convection's h) changes with time
        self.varying_coefficient = any(varies_in_time(cond.h, xs, t_end) for _, xs, cs in self.groups for cond in cs
                                       if isinstance(cond, Convection))

    @property
    def linear(self) -> bool:
        """No radiation and a constant convection coefficient: ``q = a(t) + b T``."""
        return not self.radiation and not self.varying_coefficient

    def affine(self, t: float) -> FloatArray:
        """``a(t)``: Neumann data plus ``h T_inf`` of convection, shape ``(m,)``."""
        return self.affine_at(np.array([t]))[0]

    def affine_at(self, ts: FloatArray) -> FloatArray:
        """``a`` at every time of ``ts``, shape ``(len(ts), m)``."""
        ts = np.asarray(ts, dtype=float)
        out = np.zeros((ts.size, self.m))
        for c, xs, conds in self.groups:
            for cond in conds:
                if isinstance(cond, Neumann):
                    if callable(cond.flux) or cond.flux != 0.0:
                        out[:, c] += at_times(cond.flux, xs, ts)
                elif isinstance(cond, Convection):
                    out[:, c] += at_times(cond.h, xs, ts) * at_times(cond.ambient, xs, ts)
        return out

    def coefficient(self, t: float = 0.0) -> FloatArray:
        """``b = -sum h`` of the convection conditions, shape ``(m,)``."""
        out = np.zeros(self.m)
        for c, xs, conds in self.groups:
            for cond in conds:
                if isinstance(cond, Convection):
                    out[c] -= evaluate_field(cond.h, xs, t)
        return out

    def total(self, t: float, T: FloatArray) -> FloatArray:
        """The whole inward flux ``q(t, T)`` with ``T`` the temperatures at the constraints' particles."""
        out = np.zeros(self.m)
        for c, xs, conds in self.groups:
            for cond in conds:
                out[c] += cond.inward_flux(xs, t, T[c])
        return out

    def derivative(self, t: float, T: FloatArray) -> FloatArray:
        """``dq/dT`` at ``T``."""
        out = np.zeros(self.m)
        for c, xs, conds in self.groups:
            for cond in conds:
                out[c] += cond.d_inward_flux(xs, t, T[c])
        return out


def _fields(cond: Any) -> tuple[Any, ...]:
    if isinstance(cond, Neumann):
        return (cond.flux,)
    if isinstance(cond, Convection):
        return (cond.h, cond.ambient)
    if isinstance(cond, Radiation):
        return (cond.emissivity, cond.ambient)
    return ()


# -- split methods ----------------------------------------------------------------------------------
def flux_projection(fb: FluxBoundary) -> tuple[sparse.csr_matrix, sparse.csr_matrix]:
    """``(P, B)`` with :math:`\\mathbf q \\leftarrow P\\mathbf q + B\\mathbf q_n` on the stacked flux
    ``[q_1; ...; q_d]`` (component ``b`` of particle ``i`` at row ``b n + i``): per constrained
    particle :math:`P_i = I - N_i^{\\mathsf T}(N_iN_i^{\\mathsf T})^{-1}N_i`,
    :math:`B_i = N_i^{\\mathsf T}(N_iN_i^{\\mathsf T})^{-1}` (the pseudo-inverse where normals repeat);
    :math:`P = I` elsewhere."""
    n, d, m = fb.n, fb.dim, fb.m
    rows, cols, vals = [np.arange(d * n)], [np.arange(d * n)], [np.ones(d * n)]  # the identity
    brow, bcol, bval = [], [], []
    count = np.bincount(fb.particle, minlength=n)
    one = np.flatnonzero(count[fb.particle] == 1)  # one normal: P_i = I - n n^T / |n|^2, B_i = n / |n|^2
    if one.size:
        nn = fb.normal[:, one]
        Binv = nn / np.einsum("dc,dc->c", nn, nn)  # exact for +-e_a
        idx = np.arange(d)[:, None] * n + fb.particle[one][None, :]  # (d, c)
        for a in range(d):
            for b in range(d):
                rows.append(idx[a])
                cols.append(idx[b])
                vals.append(-Binv[a] * nn[b])
            brow.append(idx[a])
            bcol.append(one)
            bval.append(Binv[a])
    multi = np.flatnonzero(count[fb.particle] > 1)
    multi = multi[np.argsort(fb.particle[multi], kind="stable")]
    for cs in np.split(multi, np.flatnonzero(np.diff(fb.particle[multi])) + 1) if multi.size else []:
        i = int(fb.particle[cs[0]])  # several normals (a polygon's vertex, a box's edge or corner)
        N = fb.normal[:, cs].T  # (c, d)
        # N^T (N N^T)^{-1}, (d, c); for orthogonal normals (a box's corner) N^T / |n|^2, exact for +-e_a
        NN = N @ N.T
        orthogonal = not np.any(NN - np.diag(np.diag(NN))) and np.all(np.diag(NN) > 0)
        Binv = N.T / np.diag(NN) if orthogonal else np.linalg.pinv(N)
        Pi = -Binv @ N  # P - I
        idx = np.arange(d) * n + i
        rows.append(np.repeat(idx, d))
        cols.append(np.tile(idx, d))
        vals.append(Pi.ravel())
        brow.append(np.repeat(idx, cs.size))
        bcol.append(np.tile(cs, d))
        bval.append(Binv.ravel())
    P = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(d * n, d * n))
    P.eliminate_zeros()

    def cat(parts: list[Any], dtype: Any) -> Any:
        return np.concatenate(parts) if parts else np.zeros(0, dtype)

    B = sparse.csr_matrix((cat(bval, float), (cat(brow, int), cat(bcol, int))), shape=(d * n, m))
    B.eliminate_zeros()
    return P, B


def split_operator(G: Sequence[sparse.csr_matrix], P: sparse.csr_matrix, k: FloatArray | float = 1.0) -> sparse.csr_matrix:
    """:math:`A = [G_1 \\dots G_d]\\,P\\,\\mathrm{diag}(k)\\,[G_1; \\dots; G_d]`: pass 1 (the flux :math:`k\\nabla T`),
    the projection of the constrained particles' fluxes, pass 2 (the divergence)."""
    d = len(G)
    V = sparse.vstack(G, format="csr")
    if not np.isscalar(k):
        V = sparse.diags(np.tile(np.asarray(k, dtype=float), d)) @ V
    elif k != 1.0:
        V = float(k) * V
    return sparse.csr_matrix(sparse.hstack(G, format="csr") @ (P @ V))


def split_flux(G: Sequence[sparse.csr_matrix], B: sparse.csr_matrix) -> sparse.csr_matrix:
    """``C = [G_1 ... G_d] B``: the prescribed fluxes' way into pass 2."""
    return sparse.csr_matrix(sparse.hstack(G, format="csr") @ B)


# -- Laplacian-form methods -------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class NormalForm:
    """A Laplacian-form discretisation with the normal-derivative constraints of ``fb``:

    .. math::  \\Delta f \\approx \\mathtt{lap}\\,f + E(\\mathtt{lap\\_g}\\odot g),\\qquad
               \\partial_b f \\approx \\mathtt{grad}_b\\,f + E(\\mathtt{grad\\_g}_b\\odot g),

    ``g`` the prescribed normal derivatives per constraint, ``E`` the scatter to the particles.
    ``plain_grad`` is the gradient without constraints (of a conductivity, say).
    """

    lap: sparse.csr_matrix
    grad: list[sparse.csr_matrix]
    lap_g: FloatArray
    grad_g: FloatArray
    plain_grad: list[sparse.csr_matrix]
    fallbacks: int = 0


def from_axis_form(F: ops.LaplacianForm, fb: FluxBoundary, plain: Callable[[], ops.LaplacianForm] | None = None) -> NormalForm:
    """The :class:`NormalForm` of a box's :class:`~.operators.LaplacianForm` built with ``fb.rows()``
    (every normal :math:`\\pm\\mathbf e_a`): the coefficient of ``g_c`` is the axis one times the sign."""
    a, sign = fb.axis()
    p = fb.particle
    lap_g = sign * np.array([F.lap_g[a[c]][p[c]] for c in range(fb.m)]) if fb.m else np.zeros(0)
    dim = len(F.grad)
    grad_g = np.array([[sign[c] * F.grad_g[a[c]][b][p[c]] for c in range(fb.m)] for b in range(dim)]).reshape(dim, fb.m)
    plain_grad = F.grad if fb.m == 0 or plain is None else plain().grad
    return NormalForm(lap=F.lap, grad=list(F.grad), lap_g=lap_g, grad_g=grad_g, plain_grad=list(plain_grad),
                      fallbacks=F.fallbacks)


def taylor_form(pairs: Pairs, P: list[FloatArray], psi: list[FloatArray], volume: FloatArray, fb: FluxBoundary,
                difference: bool) -> NormalForm:
    """The per-particle Taylor system :math:`\\sum_j V_j\\psi_k(\\mathbf s_{ij})[f_j \\text{ or } f_j - f_i]
    = \\sum_q M_{i,kq}Q_{i,q}` of MSPH / SSPH (:mod:`.operators`), with the equation of the gradient
    component :math:`a_c` (:meth:`FluxBoundary.replaced_axes`) of a constrained particle replaced
    by :math:`\\mathbf n_c\\cdot(Q_{1}, \\dots, Q_{d}) = g_c`."""
    dim, n = pairs.xij.shape[0], pairs.n
    off = 0 if difference else 1
    M = ops.taylor_moments(pairs, P, psi, volume)
    a = fb.replaced_axes()
    rows = off + a
    M[fb.particle, rows, :] = 0.0
    for b in range(dim):
        M[fb.particle, rows, off + b] = fb.normal[b]
    replaced = np.zeros((n, len(P)), dtype=bool)
    replaced[fb.particle, rows] = True
    mats, X, fallbacks = ops.solve_taylor(pairs, M, replaced, psi, volume, difference)
    lap_g = X[fb.particle, rows, 0]
    grad_g = np.stack([X[fb.particle, rows, 1 + b] for b in range(dim)]) if fb.m else np.zeros((dim, 0))
    return NormalForm(lap=mats[0], grad=mats[1:], lap_g=lap_g, grad_g=grad_g, plain_grad=mats[1:] if fb.m == 0 else
                      _plain_gradient(pairs, P, psi, volume, difference, dim), fallbacks=fallbacks)


def _plain_gradient(pairs: Pairs, P: list[FloatArray], psi: list[FloatArray], volume: FloatArray, difference: bool,
                    dim: int) -> list[sparse.csr_matrix]:
    empty = FluxBoundary(np.zeros(0, np.intp), np.zeros((dim, 0)), np.zeros(0, np.intp), (), pairs.n)
    return taylor_form(pairs, P, psi, volume, empty, difference).grad


def msph_form(pairs: Pairs, kernel: Kernel, volume: FloatArray, fb: FluxBoundary) -> NormalForm:
    """MSPH (Zhang & Batra 2004, spec 3.3; :func:`~.operators.msph_operators`) with the constraints of ``fb``."""
    dim = pairs.xij.shape[0]
    s = -pairs.xij
    W = pairs.radial(lambda r, h: kernel.value(r, h, dim))
    f1, f2 = ops._second_derivatives(pairs, kernel, dim)
    r2 = np.where(pairs.r > 0, pairs.r**2, 1.0)
    return taylor_form(pairs, ops._msph_basis(s), ops._msph_tests(s, W, f1, f2, r2), volume, fb, difference=False)


def cspm_form(pairs: Pairs, kernel: Kernel, volume: FloatArray, fb: FluxBoundary) -> NormalForm:
    """CSPM (spec 3.2; :func:`~.operators.cspm_operators`) with the constraints of ``fb``.

    CSPM's rows are per axis: :math:`(\\Delta f)_i = \\sum_a S_a f - (E_a/D_a) f_{,a}`, with
    :math:`f_{,a} = C_a f` its first derivatives. On a constrained particle the components
    :math:`A_i` (:meth:`FluxBoundary.replaced_axes`) of the gradient are the solution of the
    constraints :math:`\\sum_b n_{c,b}f_{,b} = g_c` with the others from :math:`C_b`; the rows of
    :math:`\\Delta` change by :math:`\\sum_{a\\in A_i} c_a(f_{,a} - C_af)`, :math:`c_a = -E_a/D_a`.
    """
    dim, n = pairs.xij.shape[0], pairs.n
    none = [np.zeros(n, dtype=bool) for _ in range(dim)]
    F0 = ops.cspm_operators(pairs, kernel, volume, none)
    C = [sparse.csr_matrix(g) for g in F0.grad]
    coef = ops.cspm_operators(pairs, kernel, volume, [np.ones(n, dtype=bool) for _ in range(dim)]).lap_g  # c_a
    a_of = fb.replaced_axes()
    # per particle: gradient rows for the replaced components, as weights of C_b and of g_c
    wC = np.zeros((dim, dim, n))  # row a of particle i: sum_b wC[a, b, i] (C_b f)_i, replacing (C_a f)_i
    grad_g = np.zeros((dim, fb.m))
    replaced = np.zeros((dim, n), dtype=bool)
    order = np.argsort(fb.particle, kind="stable")
    p_sorted = fb.particle[order]
    bounds = np.flatnonzero(np.concatenate([[True], p_sorted[1:] != p_sorted[:-1], [True]])) if fb.m else np.zeros(1, int)
    for s, e in zip(bounds[:-1], bounds[1:]):
        cs = order[s:e]
        i = int(fb.particle[cs[0]])
        A = [int(a_of[c]) for c in cs]
        others = [b for b in range(dim) if b not in A]
        N = fb.normal[:, cs].T  # (c, d)
        Minv = np.linalg.pinv(N[:, A])  # (len A, c)
        for r, a in enumerate(A):
            replaced[a, i] = True
            for b in others:
                wC[a, b, i] = -float(Minv[r] @ N[:, b])
            grad_g[a, cs] = Minv[r]
    grad = []
    for a in range(dim):
        Ga = sparse.diags((~replaced[a]).astype(float)) @ C[a]
        for b in range(dim):
            if wC[a, b].any():
                Ga = Ga + sparse.diags(wC[a, b]) @ C[b]
        grad.append(sparse.csr_matrix(Ga))
    lap = F0.lap
    for a in range(dim):
        if replaced[a].any():
            lap = lap + sparse.diags(np.where(replaced[a], coef[a], 0.0)) @ (grad[a] - C[a])
    lap_g = sum((coef[a][fb.particle] * grad_g[a] for a in range(dim)), np.zeros(fb.m))
    return NormalForm(lap=sparse.csr_matrix(lap), grad=grad, lap_g=lap_g, grad_g=grad_g, plain_grad=C,
                      fallbacks=F0.fallbacks)


def brookshaw_flux(pairs: Pairs, omega: FloatArray, fb: FluxBoundary) -> FloatArray:
    """Per constraint: :math:`-\\boldsymbol\\beta_{p_c}\\cdot\\mathbf n_c`, the coefficient of the
    prescribed flux :math:`q_c` in the Brookshaw row,
    :math:`\\boldsymbol\\beta_i = 2\\sum_j\\omega_{ij}(\\mathbf x_j - \\mathbf x_i)`."""
    dim, n = pairs.xij.shape[0], pairs.n
    s = -pairs.xij
    beta = np.stack([np.bincount(pairs.i, weights=2.0 * omega * s[a], minlength=n) for a in range(dim)])
    return -np.einsum("dc,dc->c", beta[:, fb.particle], fb.normal)
