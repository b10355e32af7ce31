"""The structured DOLFINx meshes of a box, the meshes of the meshed domains (:func:`domain_mesh`), and
point evaluation on a distributed mesh.

Meshes are ``dolfinx.mesh.create_interval / create_rectangle / create_box`` with
``problem.domain.grid_shape(N) - 1`` cells per axis. Triangles use ``diagonal="right"``: the
"/" diagonal from each square's lower-left to its upper-right corner, the same split as
scikit-fem's ``MeshTri.init_tensor``, so ``fem-dolfinx`` and ``fem-skfem`` solve the same
discrete system on intervals, quadrilaterals and triangles.

:class:`PointEvaluator` is the interpolator of the :class:`~comparison.Solution`: a collective
point evaluation whose result is returned on every rank.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from comparison.problem import Box

FloatArray = npt.NDArray[np.float64]

#: How triangles split the squares of the grid (``dolfinx.mesh.DiagonalType``).
DIAGONALS: tuple[str, ...] = ("right", "left", "crossed", "left_right", "right_left")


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


class PointEvaluator:
    """``interpolator(x, nodal)`` for :class:`~comparison.Solution`: DOLFINx point evaluation.

    ``nodal`` holds the values of all global DOFs in global order (the Solution's ordering).
    Each rank copies its owned and ghost entries into a Function, finds the cells of the
    points it holds (bounding-box tree, ``compute_collisions_points``,
    ``compute_colliding_cells``), evaluates with ``Function.eval``, and the values are gathered
    so that every rank returns all of them; a point found on several ranks takes the value of
    the lowest rank. Points are clipped into a box first (the field lives only there); on a meshed
    domain a point outside the domain is an error, and one of the domain outside every cell (between a
    curved boundary and its chords, :math:`O(h^2)` away) is moved onto the nearest boundary facet.
    Collective: call it on every rank in the same order.
    """

    def __init__(self, V: Any, domain: Any, cache_size: int = 8) -> None:
        self._V = V
        self._domain = domain
        imap = V.dofmap.index_map
        n_local = imap.size_local + imap.num_ghosts
        self._local_to_global = imap.local_to_global(np.arange(n_local, dtype=np.int32))
        self._cache: dict[tuple[tuple[int, ...], int], tuple[FloatArray, npt.NDArray[np.int32], npt.NDArray[np.intp], FloatArray]]
        self._cache = {}
        self._cache_size = cache_size
        self._tree = None
        self._u = None

    def _locate(self, x: FloatArray) -> tuple[FloatArray, npt.NDArray[np.int32], npt.NDArray[np.intp], FloatArray]:
        """The points this rank evaluates, their cells, their indices in ``x`` and their distances to ``x``
        (0 inside a cell; on a meshed domain a point between a curved boundary and its chords is moved
        onto the nearest exterior facet, a hair towards its cell, and the rank nearest to it wins)."""
        from dolfinx import geometry

        key = (x.shape, hash(x.tobytes()))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        msh = self._V.mesh
        if self._tree is None:
            self._tree = geometry.bb_tree(msh, msh.topology.dim)
        dim = self._domain.dim
        pts = np.zeros((x.shape[1], 3))
        if isinstance(self._domain, Box):
            lo = np.asarray(self._domain.lower)[:, None]
            up = np.asarray(self._domain.upper)[:, None]
            pts[:, :dim] = np.clip(x, lo, up).T
        else:
            pts[:, :dim] = x.T
        found, cells = self._collide(pts)
        dist = np.zeros(found.size)
        if not isinstance(self._domain, Box):
            hit = np.zeros(x.shape[1], dtype=np.int64)
            hit[found] = 1
            comm = msh.comm
            in_cell = (comm.allreduce(hit) if comm.size > 1 else hit) > 0  # in a cell of some rank
            inside = in_cell | self._domain.contains(x, tol=1e-9 * max(self._domain.lengths))
            if not inside.all():
                raise ValueError(f"point {x[:, np.argmin(inside)].tolist()} lies outside the domain")
            missing = np.flatnonzero(~in_cell)
            if missing.size:
                moved, d = self._onto_boundary(pts[missing])
                f2, c2 = self._collide(moved)
                pts[missing[f2]] = moved[f2]
                found = np.concatenate([found, missing[f2]])
                cells = np.concatenate([cells, c2])
                dist = np.concatenate([dist, d[f2]])
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = hit = (pts[found], cells, found, dist)
        return hit

    def _collide(self, pts: FloatArray) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.int32]]:
        from dolfinx import geometry

        candidates = geometry.compute_collisions_points(self._tree, pts)
        colliding = geometry.compute_colliding_cells(self._V.mesh, candidates, pts)
        offsets = np.asarray(colliding.offsets)
        found = np.flatnonzero(offsets[1:] > offsets[:-1])
        return found, np.asarray(colliding.array)[offsets[found]].astype(np.int32)

    def _onto_boundary(self, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``pts`` moved to the closest point of this rank's nearest exterior facet, 1e-9 of the way
        towards its cell's centroid, and their distances to that point."""
        from dolfinx import mesh

        msh = self._V.mesh
        tdim = msh.topology.dim
        msh.topology.create_connectivity(tdim - 1, tdim)
        facets = mesh.exterior_facet_indices(msh.topology)
        if facets.size == 0:
            return pts, np.full(len(pts), np.inf)
        xg = msh.geometry.x
        ends = xg[mesh.entities_to_geometry(msh, tdim - 1, facets)]  # (f, 2, 3)
        a, ab = ends[:, 0], ends[:, 1] - ends[:, 0]
        f2c = msh.topology.connectivity(tdim - 1, tdim)
        owner = np.array([f2c.links(f)[0] for f in facets], dtype=np.int32)
        centroid = xg[mesh.entities_to_geometry(msh, tdim, owner)].mean(axis=1)
        out, dist = pts.copy(), np.empty(len(pts))
        for i, p in enumerate(pts):
            s = np.clip(((p - a) * ab).sum(axis=1) / (ab * ab).sum(axis=1), 0.0, 1.0)
            foot = a + s[:, None] * ab
            d = np.linalg.norm(foot - p, axis=1)
            j = int(np.argmin(d))
            out[i] = foot[j] + 1e-9 * (centroid[j] - foot[j])
            dist[i] = d[j]
        return out, dist

    def __call__(self, x: FloatArray, nodal: FloatArray) -> FloatArray:
        from dolfinx import fem

        x = np.ascontiguousarray(np.asarray(x, dtype=float).reshape(self._domain.dim, -1))
        if self._u is None:
            self._u = fem.Function(self._V)
        self._u.x.array[:] = np.asarray(nodal, dtype=float)[self._local_to_global]
        pts, cells, found, dist = self._locate(x)
        local = self._u.eval(pts, cells, tol=1e-13).reshape(-1) if found.size else np.zeros(0)
        comm = self._V.mesh.comm
        parts = comm.allgather((found, local, dist)) if comm.size > 1 else [(found, local, dist)]
        out = np.full(x.shape[1], np.nan)
        best = np.full(x.shape[1], np.inf)
        for idx, vals, d in parts:  # the nearest point wins; of equals, the lowest rank
            better = d < best[idx]
            out[idx[better]] = vals[better]
            best[idx[better]] = d[better]
        return out


def domain_mesh(comm: Any, domain: Any, resolution: int, degree: int = 1) -> tuple[Any, dict[str, npt.NDArray[np.int32]]]:
    """The DOLFINx triangle mesh of a meshed domain (``domain.mesh(resolution)``, gmsh triangles) and the
    local boundary facets of each of its parts.

    Rank 0 passes the cells and points to ``dolfinx.mesh.create_mesh`` (the other ranks pass none and
    receive their share from the partitioner). A part's facets are the exterior facets whose two
    vertices, by their input indices (``geometry.input_global_indices``), are a segment of the part in
    ``DomainMesh.facets`` / ``facet_parts``: no tolerance (a straight facet of a curved part has its
    midpoint off the curve). Every rank builds the ``DomainMesh`` (gmsh is deterministic and cached).

    ``degree=2`` on a ``Disk`` or an ``Annulus``: the isoparametric mesh, a quadratic coordinate element
    whose edge midpoints on a circle are projected onto it (the geometry of ``fem-skfem``'s
    ``isoparametric_mesh``), so that P2 keeps its order 3 there. Otherwise straight triangles.
    """
    import basix.ufl
    import ufl
    from dolfinx import mesh

    dm = domain.mesh(int(resolution))
    points = np.asarray(dm.points, dtype=float)
    n = points.shape[1]
    cells = np.ascontiguousarray(dm.cells, dtype=np.int64)
    pairs = np.sort(np.asarray(dm.facets, dtype=np.int64), axis=1)
    geometry_degree = 2 if degree == 2 and _circles(domain) else 1
    if geometry_degree == 2:
        cells, points = _quadratic_cells(domain, cells, points, pairs, np.asarray(dm.facet_parts), dm.parts)
    x = np.ascontiguousarray(points.T)
    if comm.rank != 0:
        cells, x = cells[:0], x[:0]
    element = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", geometry_degree, shape=(2,)))
    msh = mesh.create_mesh(comm, cells, element, x)
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    exterior = mesh.exterior_facet_indices(msh.topology)
    original = np.asarray(msh.geometry.input_global_indices, dtype=np.int64)
    nodes = np.sort(original[mesh.entities_to_geometry(msh, tdim - 1, exterior)], axis=1)[:, :2]  # vertices: < n
    keys = nodes[:, 0] * n + nodes[:, 1]
    segment_keys = pairs[:, 0] * n + pairs[:, 1]
    part_of = dict(zip(segment_keys.tolist(), np.asarray(dm.facet_parts).tolist()))
    found = np.array([part_of.get(k, -1) for k in keys.tolist()], dtype=np.int64)
    short = comm.size == 1 and exterior.size != len(pairs)
    if comm.allreduce(int(np.count_nonzero(found < 0))) or short:
        raise ValueError(f"the boundary segments of the {type(domain).__name__} mesh are not the exterior facets "
                         "of its triangles")
    parts = {name: np.sort(exterior[found == i]).astype(np.int32) for i, name in enumerate(dm.parts)}
    return msh, parts


def _circles(domain: Any) -> bool:
    from comparison.geometry import Annulus, Disk

    return isinstance(domain, (Disk, Annulus))


def _quadratic_cells(
    domain: Any, cells: npt.NDArray[np.int64], points: FloatArray, pairs: npt.NDArray[np.int64],
    facet_parts: npt.NDArray[np.int64], parts: tuple[str, ...],
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """The 6-node cells (DOLFINx order: vertices, then the midpoints of the edges opposite vertices 0, 1, 2)
    and the points (the vertices, then the edge midpoints numbered from ``n`` on), with the midpoints of
    the segments of each circle projected onto it."""
    from comparison.geometry import Annulus

    n = points.shape[1]
    edges = np.sort(np.stack([cells[:, [1, 2]], cells[:, [0, 2]], cells[:, [0, 1]]], axis=1), axis=2)  # (m, 3, 2)
    unique, inverse = np.unique(edges.reshape(-1, 2), axis=0, return_inverse=True)
    mid = 0.5 * (points[:, unique[:, 0]] + points[:, unique[:, 1]])
    index = {k: i for i, k in enumerate((unique[:, 0] * n + unique[:, 1]).tolist())}
    c = np.asarray(domain.center, dtype=float)[:, None]
    for i, part in enumerate(parts):
        radius = (domain.inner if part == "inner" else domain.outer) if isinstance(domain, Annulus) else domain.radius
        on = pairs[facet_parts == i]
        j = np.array([index[k] for k in (on[:, 0] * n + on[:, 1]).tolist()], dtype=np.int64)
        d = mid[:, j] - c
        mid[:, j] = c + radius * d / np.hypot(d[0], d[1])
    six = np.concatenate([cells, n + inverse.reshape(-1, 3)], axis=1)
    return np.ascontiguousarray(six, dtype=np.int64), np.concatenate([points, mid], axis=1)
