"""The structured DOLFINx meshes of a box, and point evaluation on a distributed mesh.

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

