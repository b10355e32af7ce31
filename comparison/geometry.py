"""Domains beyond the box, meshed by gmsh: :class:`Disk`, :class:`Annulus`, :class:`Polygon`
(with holes; the L-shape is one) and :class:`GmshDomain` (any gmsh model or mesh file, whose
physical groups name the boundary parts and the regions).

A domain is a frozen value object like :class:`~comparison.problem.Box`, with the same
vocabulary: ``dim``, the bounding box (``lower``, ``upper``, ``lengths``), ``spacing(N)``
(the shortest edge of the bounding box over ``N - 1``: ``resolution`` keeps its meaning),
``sides`` (the names of its boundary parts), ``contains(x)``, ``side_mask(part, x)`` and
``outward_normal(part, x)``. :meth:`mesh` returns a :class:`DomainMesh` of triangles at that
spacing (gmsh's Frontal-Delaunay; cached per domain and resolution), which FEM back ends read
and meshless methods take their boundary points and normals from.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_GMSH_LOCK = threading.Lock()  # gmsh holds one global model per process


@dataclass(frozen=True, eq=False)
class DomainMesh:
    """A triangle mesh of a 2D domain with its boundary parts and regions.

    Attributes
    ----------
    points : (2, n) coordinates of the nodes.
    cells : (m, 3) node indices of the triangles (counter-clockwise).
    facets : (f, 2) node indices of the boundary segments.
    facet_parts : (f,) index into ``parts`` of each boundary segment.
    parts : names of the boundary parts.
    cell_regions : (m,) index into ``regions`` of each triangle (-1: none named).
    regions : names of the regions (physical surface groups).
    """

    points: FloatArray
    cells: IntArray
    facets: IntArray
    facet_parts: IntArray
    parts: tuple[str, ...]
    cell_regions: IntArray
    regions: tuple[str, ...] = ()

    @property
    def area(self) -> float:
        """The sum of the triangles' areas."""
        p = self.points[:, self.cells]  # (2, m, 3)
        return float(0.5 * np.abs((p[0, :, 1] - p[0, :, 0]) * (p[1, :, 2] - p[1, :, 0])
                                  - (p[0, :, 2] - p[0, :, 0]) * (p[1, :, 1] - p[1, :, 0])).sum())

    def boundary_nodes(self, part: str | None = None) -> IntArray:
        """Nodes on the boundary part ``part`` (all boundary nodes for None)."""
        keep = np.ones(len(self.facets), bool) if part is None else self.facet_parts == self.parts.index(part)
        return np.unique(self.facets[keep])


class _MeshedDomain:
    """What every gmsh-meshed 2D domain offers; subclasses describe their geometry in gmsh."""

    dim = 2

    # -- the bounding box -----------------------------------------------------------------
    @property
    def lower(self) -> tuple[float, ...]:
        return self._bounds()[0]

    @property
    def upper(self) -> tuple[float, ...]:
        return self._bounds()[1]

    @property
    def lengths(self) -> tuple[float, ...]:
        """Edge lengths of the bounding box."""
        return tuple(u - lo for lo, u in zip(self.lower, self.upper))

    def spacing(self, resolution: int) -> float:
        """Mesh size for ``resolution`` points along the shortest edge of the bounding box."""
        return min(self.lengths) / (int(resolution) - 1)

    def _bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        raise NotImplementedError

    # -- boundary parts -------------------------------------------------------------------
    @property
    def sides(self) -> tuple[str, ...]:
        """The names of the boundary parts."""
        raise NotImplementedError

    def check_part(self, part: str) -> None:
        """Raise naming the valid parts if ``part`` is not one."""
        if part not in self.sides:
            raise ValueError(f"unknown boundary part {part!r} of the {type(self).__name__.lower()}; "
                             f"its parts are {', '.join(self.sides)}")

    def side_mask(self, part: str, x: npt.ArrayLike, tol: float | None = None) -> BoolArray:
        """Mask of the points of ``x`` (shape ``(2, n)``) on boundary part ``part``."""
        self.check_part(part)
        xx = np.asarray(x, dtype=float).reshape(2, -1)
        tol = 1e-9 * max(self.lengths) if tol is None else tol
        return self._distance(part, xx) <= tol

    def outward_normal(self, part: str, x: npt.ArrayLike | None = None) -> FloatArray:
        """Unit outward normals of part ``part`` at points ``x`` (shape ``(2, n)``)."""
        self.check_part(part)
        if x is None:
            raise ValueError(f"the normal of a curved part ({part!r}) depends on the point: give x")
        return self._normal(part, np.asarray(x, dtype=float).reshape(2, -1))

    def _distance(self, part: str, x: FloatArray) -> FloatArray:
        raise NotImplementedError

    def _normal(self, part: str, x: FloatArray) -> FloatArray:
        raise NotImplementedError

    def contains(self, x: npt.ArrayLike, tol: float = 1e-12) -> BoolArray:
        """Mask of the points of ``x`` inside the closed domain."""
        raise NotImplementedError

    # -- meshing --------------------------------------------------------------------------
    def mesh(self, resolution: int) -> DomainMesh:
        """Triangles of size :meth:`spacing` (``resolution``), from gmsh; cached."""
        return _mesh(self, int(resolution))

    def _build(self, gmsh: Any, size: float) -> None:
        """Add the geometry and its physical groups (curves named by part) to gmsh's model."""
        raise NotImplementedError


# -- the domains ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Disk(_MeshedDomain):
    """The disk of ``radius`` about ``center``; one boundary part, ``"boundary"``."""

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "Disk center"))
        object.__setattr__(self, "radius", _positive(self.radius, "Disk radius"))

    @property
    def sides(self) -> tuple[str, ...]:
        return ("boundary",)

    @property
    def area(self) -> float:
        return math.pi * self.radius**2

    def _bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        (cx, cy), r = self.center, self.radius
        return (cx - r, cy - r), (cx + r, cy + r)

    def _r(self, x: FloatArray) -> FloatArray:
        return np.hypot(x[0] - self.center[0], x[1] - self.center[1])

    def _distance(self, part: str, x: FloatArray) -> FloatArray:
        return np.abs(self._r(x) - self.radius)

    def _normal(self, part: str, x: FloatArray) -> FloatArray:
        d = x - np.asarray(self.center)[:, None]
        return d / np.maximum(np.hypot(d[0], d[1]), 1e-300)

    def contains(self, x: npt.ArrayLike, tol: float = 1e-12) -> BoolArray:
        return self._r(np.asarray(x, dtype=float).reshape(2, -1)) <= self.radius + tol

    def _build(self, gmsh: Any, size: float) -> None:
        occ = gmsh.model.occ
        disk = occ.addDisk(*self.center, 0.0, self.radius, self.radius)
        occ.synchronize()
        curves = [tag for _, tag in gmsh.model.getBoundary([(2, disk)], oriented=False)]
        gmsh.model.addPhysicalGroup(1, curves, name="boundary")
        gmsh.model.addPhysicalGroup(2, [disk], name="domain")


@dataclass(frozen=True)
class Annulus(_MeshedDomain):
    """The ring ``inner <= |x - center| <= outer``; boundary parts ``"inner"`` and ``"outer"``."""

    center: tuple[float, float] = (0.0, 0.0)
    inner: float = 0.5
    outer: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "Annulus center"))
        object.__setattr__(self, "inner", _positive(self.inner, "Annulus inner radius"))
        object.__setattr__(self, "outer", _positive(self.outer, "Annulus outer radius"))
        if not self.outer > self.inner:
            raise ValueError(f"Annulus outer radius {self.outer!r} must exceed the inner {self.inner!r}")

    @property
    def sides(self) -> tuple[str, ...]:
        return ("inner", "outer")

    @property
    def area(self) -> float:
        return math.pi * (self.outer**2 - self.inner**2)

    def _bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        (cx, cy), r = self.center, self.outer
        return (cx - r, cy - r), (cx + r, cy + r)

    def _r(self, x: FloatArray) -> FloatArray:
        return np.hypot(x[0] - self.center[0], x[1] - self.center[1])

    def _distance(self, part: str, x: FloatArray) -> FloatArray:
        return np.abs(self._r(x) - (self.inner if part == "inner" else self.outer))

    def _normal(self, part: str, x: FloatArray) -> FloatArray:
        d = x - np.asarray(self.center)[:, None]
        n = d / np.maximum(np.hypot(d[0], d[1]), 1e-300)
        return -n if part == "inner" else n

    def contains(self, x: npt.ArrayLike, tol: float = 1e-12) -> BoolArray:
        r = self._r(np.asarray(x, dtype=float).reshape(2, -1))
        return (r >= self.inner - tol) & (r <= self.outer + tol)

    def _build(self, gmsh: Any, size: float) -> None:
        occ = gmsh.model.occ
        outer = occ.addDisk(*self.center, 0.0, self.outer, self.outer)
        inner = occ.addDisk(*self.center, 0.0, self.inner, self.inner)
        ring, _ = occ.cut([(2, outer)], [(2, inner)])
        occ.synchronize()
        surface = ring[0][1]
        curves = [tag for _, tag in gmsh.model.getBoundary([(2, surface)], oriented=False)]
        # both circles have their centre of mass at the centre: tell them apart by a point on each
        on = {c: float(np.hypot(*(np.asarray(gmsh.model.getValue(1, c, [0.0])[:2]) - self.center))) for c in curves}
        gmsh.model.addPhysicalGroup(1, [c for c in curves if abs(on[c] - self.inner) < abs(on[c] - self.outer)],
                                    name="inner")
        gmsh.model.addPhysicalGroup(1, [c for c in curves if abs(on[c] - self.inner) >= abs(on[c] - self.outer)],
                                    name="outer")
        gmsh.model.addPhysicalGroup(2, [surface], name="domain")


@dataclass(frozen=True)
class Polygon(_MeshedDomain):
    """A polygon given by its ``vertices`` (counter-clockwise or not), with polygonal ``holes``.

    Boundary parts: ``"edge0"`` .. ``"edgeK"`` (edge i joins vertex i to vertex i + 1) and
    ``"hole0"``, ``"hole1"`` .. (each hole's boundary as one part). The L-shape is
    ``Polygon([(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)])``.
    """

    vertices: Sequence[Sequence[float]]
    holes: Sequence[Sequence[Sequence[float]]] = ()

    def __post_init__(self) -> None:
        verts = tuple(_point(v, "Polygon vertex") for v in self.vertices)
        if len(verts) < 3:
            raise ValueError(f"a Polygon needs at least 3 vertices, got {len(verts)}")
        if abs(_signed_area(verts)) <= 1e-14 * max(1.0, _extent(verts)) ** 2:
            raise ValueError(f"Polygon vertices {verts} enclose no area")
        holes = tuple(tuple(_point(v, "Polygon hole vertex") for v in h) for h in self.holes)
        for i, h in enumerate(holes):
            if len(h) < 3:
                raise ValueError(f"Polygon hole {i} needs at least 3 vertices, got {len(h)}")
            inside = _in_polygon(np.asarray(h, float).T, verts)
            if not inside.all():
                raise ValueError(f"Polygon hole {i} has a vertex outside the polygon: {h[int(np.argmin(inside))]}")
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "holes", holes)

    @property
    def sides(self) -> tuple[str, ...]:
        return tuple(f"edge{i}" for i in range(len(self.vertices))) + tuple(f"hole{j}" for j in range(len(self.holes)))

    @property
    def area(self) -> float:
        return abs(_signed_area(self.vertices)) - sum(abs(_signed_area(h)) for h in self.holes)

    def _bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        v = np.asarray(self.vertices, float)
        return tuple(v.min(axis=0)), tuple(v.max(axis=0))

    def _segments(self, part: str) -> list[tuple[FloatArray, FloatArray]]:
        if part.startswith("edge"):
            i, v = int(part[4:]), self.vertices
            return [(np.asarray(v[i], float), np.asarray(v[(i + 1) % len(v)], float))]
        h = self.holes[int(part[4:])]
        return [(np.asarray(h[i], float), np.asarray(h[(i + 1) % len(h)], float)) for i in range(len(h))]

    def _distance(self, part: str, x: FloatArray) -> FloatArray:
        return _nearest_segment(x, *_as_arrays(self._segments(part)))[0]

    def _normal(self, part: str, x: FloatArray) -> FloatArray:
        segs = self._segments(part)
        nearest = _nearest_segment(x, *_as_arrays(segs))[1]
        # the right-hand normal of a ring's walk points out of the ring if the walk is counter-clockwise;
        # out of the body is out of the outer ring, and into a hole
        ring = self.vertices if part.startswith("edge") else self.holes[int(part[4:])]
        sign = np.sign(_signed_area(ring)) * (1.0 if part.startswith("edge") else -1.0)
        out = np.empty_like(x)
        for k, (a, b) in enumerate(segs):
            t = (b - a) / np.linalg.norm(b - a)
            out[:, nearest == k] = sign * np.array([t[1], -t[0]])[:, None]
        return out

    def contains(self, x: npt.ArrayLike, tol: float = 1e-12) -> BoolArray:
        xx = np.asarray(x, dtype=float).reshape(2, -1)
        on_edge = np.zeros(xx.shape[1], bool)
        for part in self.sides:
            on_edge |= self._distance(part, xx) <= tol
        inside = _in_polygon(xx, self.vertices)
        for h in self.holes:
            inside &= ~_in_polygon(xx, h)
        return inside | on_edge

    def _build(self, gmsh: Any, size: float) -> None:
        geo = gmsh.model.geo
        loops: list[int] = []
        edge_lines: list[int] = []
        hole_lines: list[list[int]] = []
        for ring, store in [(self.vertices, edge_lines), *((h, None) for h in self.holes)]:
            pts = [geo.addPoint(x, y, 0.0, size) for x, y in ring]
            lines = [geo.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
            loops.append(geo.addCurveLoop(lines))
            if store is not None:
                store.extend(lines)
            else:
                hole_lines.append(lines)
        surface = geo.addPlaneSurface(loops)
        geo.synchronize()
        for i, line in enumerate(edge_lines):
            gmsh.model.addPhysicalGroup(1, [line], name=f"edge{i}")
        for j, lines in enumerate(hole_lines):
            gmsh.model.addPhysicalGroup(1, lines, name=f"hole{j}")
        gmsh.model.addPhysicalGroup(2, [surface], name="domain")


@dataclass(frozen=True)
class GmshDomain(_MeshedDomain):
    """Any 2D gmsh model: a ``.geo`` or ``.msh`` file, or ``build(gmsh)`` that adds the model.

    Its physical curve groups name the boundary parts and its physical surface groups the
    regions (for ``Problem(regions={name: Material})``). A ``.msh`` file is used as meshed
    (the resolution does not change it); a ``.geo`` file or a builder is meshed at the spacing.
    """

    model_or_file: str | Path | Callable[[Any], None]
    #: sha256 of a file's bytes: the store sees an edited file as another domain.
    digest: str = field(default="", init=False)
    _info: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        src = self.model_or_file
        if not callable(src):
            path = Path(src)
            if path.suffix not in {".geo", ".msh"}:
                raise ValueError(f"GmshDomain takes a .geo or .msh file or a builder, got {str(src)!r}")
            if not path.is_file():
                raise ValueError(f"GmshDomain: the file {str(src)!r} does not exist")
            object.__setattr__(self, "model_or_file", str(path.resolve()))
            object.__setattr__(self, "digest", hashlib.sha256(path.read_bytes()).hexdigest()[:16])
        mesh = _mesh(self, 0) if self._is_msh else self._probe()
        if not mesh.parts:
            raise ValueError("GmshDomain: the model has no physical curve groups to name its boundary parts")
        self._info.update(parts=mesh.parts, regions=mesh.regions,
                          bounds=(tuple(mesh.points.min(axis=1)), tuple(mesh.points.max(axis=1))), probe=mesh)

    @property
    def _is_msh(self) -> bool:
        return isinstance(self.model_or_file, str) and self.model_or_file.endswith(".msh")

    def _probe(self) -> DomainMesh:
        return _gmsh_mesh(self, None)

    @property
    def sides(self) -> tuple[str, ...]:
        return tuple(self._info["parts"])

    @property
    def regions(self) -> tuple[str, ...]:
        """The physical surface groups."""
        return tuple(self._info["regions"])

    def _bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return self._info["bounds"]

    def _boundary_segments(self, part: str) -> tuple[FloatArray, FloatArray]:
        m: DomainMesh = self._info["probe"]
        f = m.facets[m.facet_parts == m.parts.index(part)]
        return m.points[:, f[:, 0]], m.points[:, f[:, 1]]

    def _distance(self, part: str, x: FloatArray) -> FloatArray:
        return _nearest_segment(x, *self._boundary_segments(part))[0]

    def _normal(self, part: str, x: FloatArray) -> FloatArray:
        m: DomainMesh = self._info["probe"]
        a, b = self._boundary_segments(part)
        nearest = _nearest_segment(x, a, b)[1]
        t = (b - a) / np.linalg.norm(b - a, axis=0)
        n = np.array([t[1], -t[0]])
        mid = 0.5 * (a + b)
        # outward: away from the triangles the segment belongs to
        centroid = m.points[:, m.cells].mean(axis=2)
        from scipy.spatial import cKDTree

        _, near_cell = cKDTree(centroid.T).query(mid.T)
        flip = np.einsum("ij,ij->j", n, mid - centroid[:, near_cell]) < 0
        n[:, flip] *= -1
        return n[:, nearest]

    def _cell_of(self, x: FloatArray) -> IntArray:
        """The triangle of the model's mesh holding each point (-1: none); the finder is built once."""
        if "finder" not in self._info:
            from matplotlib.tri import Triangulation

            m: DomainMesh = self._info["probe"]
            self._info["finder"] = Triangulation(m.points[0], m.points[1], m.cells).get_trifinder()
        return np.asarray(self._info["finder"](x[0], x[1]), dtype=np.int64)

    def contains(self, x: npt.ArrayLike, tol: float = 1e-12) -> BoolArray:
        xx = np.asarray(x, dtype=float).reshape(2, -1)
        inside = self._cell_of(xx) >= 0
        for part in self.sides:
            inside |= self._distance(part, xx) <= max(tol, 1e-9 * max(self.lengths))
        return np.asarray(inside)

    def mesh(self, resolution: int) -> DomainMesh:
        return _mesh(self, 0 if self._is_msh else int(resolution))

    def region_mask(self, region: str, x: npt.ArrayLike) -> BoolArray:
        """Mask of the points of ``x`` in the physical surface group ``region``."""
        if region not in self.regions:
            raise ValueError(f"GmshDomain has no region {region!r}; its regions are {', '.join(self.regions) or 'none'}")
        m: DomainMesh = self._info["probe"]
        cell = self._cell_of(np.asarray(x, dtype=float).reshape(2, -1))
        return (cell >= 0) & (m.cell_regions[np.maximum(cell, 0)] == m.regions.index(region))

    def _build(self, gmsh: Any, size: float) -> None:
        src = self.model_or_file
        if callable(src):
            src(gmsh)
        else:
            gmsh.merge(str(src))
        if size > 0:
            gmsh.option.setNumber("Mesh.MeshSizeMax", size)
            gmsh.option.setNumber("Mesh.MeshSizeMin", 0.0)


# -- meshing with gmsh ------------------------------------------------------------------------------
def _mesh(domain: _MeshedDomain, resolution: int) -> DomainMesh:
    key = (_domain_key(domain), resolution)
    hit = _MESHES.get(key)
    if hit is None:
        hit = _gmsh_mesh(domain, domain.spacing(resolution) if resolution else None)
        if len(_MESHES) > 64:
            _MESHES.clear()
        _MESHES[key] = hit
    return hit


_MESHES: dict[tuple[Any, int], DomainMesh] = {}


def _domain_key(domain: _MeshedDomain) -> Any:
    if isinstance(domain, GmshDomain):
        src = domain.model_or_file
        return ("gmsh", src if isinstance(src, str) else id(src), domain.digest)
    return domain


def _gmsh_mesh(domain: _MeshedDomain, size: float | None) -> DomainMesh:
    """Build the model in a fresh gmsh model, mesh it in 2D (unless it came meshed) and read it back."""
    import gmsh

    with _GMSH_LOCK:
        started = not gmsh.isInitialized()
        if started:
            gmsh.initialize(interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.model.add(f"heatbench-{id(domain)}")
            if size is not None and size > 0:
                gmsh.option.setNumber("Mesh.MeshSizeMax", size)
                gmsh.option.setNumber("Mesh.MeshSizeMin", 0.0)
                gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
            domain._build(gmsh, size or 0.0)
            if size is not None and size > 0:
                gmsh.option.setNumber("Mesh.MeshSizeMax", size)
            already = len(gmsh.model.mesh.getElements(2)[0]) > 0
            if not already:
                gmsh.option.setNumber("Mesh.Algorithm", 6)  # Frontal-Delaunay
                gmsh.model.mesh.generate(2)
            return _read_model(gmsh)
        finally:
            gmsh.model.remove()
            if started:
                gmsh.finalize()


def _read_model(gmsh: Any) -> DomainMesh:
    tags, coords, _ = gmsh.model.mesh.getNodes()
    order = np.argsort(tags)
    tags = np.asarray(tags)[order]
    xyz = np.asarray(coords).reshape(-1, 3)[order]
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    cells, cell_regions, regions = [], [], []
    surfaces = [t for _, t in gmsh.model.getEntities(2)]
    named_surfaces = {}
    for _, group in gmsh.model.getPhysicalGroups(2):
        name = gmsh.model.getPhysicalName(2, group) or f"region{group}"
        for ent in gmsh.model.getEntitiesForPhysicalGroup(2, group):
            named_surfaces[int(ent)] = name
    region_names = sorted(set(named_surfaces.values()) - {"domain"})
    for s in surfaces:
        types, _, nodes = gmsh.model.mesh.getElements(2, s)
        for etype, enodes in zip(types, nodes):
            if etype != 2:  # 3-node triangles only
                raise ValueError(f"gmsh element type {etype} on surface {s}: heatbench reads 3-node triangles")
            tri = index[np.asarray(enodes, dtype=np.int64).reshape(-1, 3)]
            cells.append(tri)
            name = named_surfaces.get(int(s))
            cell_regions.append(np.full(len(tri), region_names.index(name) if name in region_names else -1))
    regions = region_names
    tri = np.concatenate(cells)
    pts = xyz[:, :2].T.copy()
    # counter-clockwise triangles
    p = pts[:, tri]
    signed = (p[0, :, 1] - p[0, :, 0]) * (p[1, :, 2] - p[1, :, 0]) - (p[0, :, 2] - p[0, :, 0]) * (p[1, :, 1] - p[1, :, 0])
    tri[signed < 0] = tri[signed < 0][:, [0, 2, 1]]
    facets, facet_parts, parts = [], [], []
    for _, group in gmsh.model.getPhysicalGroups(1):
        name = gmsh.model.getPhysicalName(1, group) or f"part{group}"
        parts.append(name)
        for ent in gmsh.model.getEntitiesForPhysicalGroup(1, group):
            types, _, nodes = gmsh.model.mesh.getElements(1, int(ent))
            for etype, enodes in zip(types, nodes):
                if etype == 1:
                    seg = index[np.asarray(enodes, dtype=np.int64).reshape(-1, 2)]
                    facets.append(seg)
                    facet_parts.append(np.full(len(seg), len(parts) - 1))
    used = np.unique(tri)
    if len(used) < pts.shape[1]:  # drop geometry-only nodes (centres of circles)
        renumber = np.full(pts.shape[1], -1, dtype=np.int64)
        renumber[used] = np.arange(len(used))
        pts, tri = pts[:, used], renumber[tri]
        facets = [renumber[f] for f in facets]
    return DomainMesh(points=pts, cells=tri.astype(np.int64),
                      facets=np.concatenate(facets).astype(np.int64) if facets else np.zeros((0, 2), np.int64),
                      facet_parts=np.concatenate(facet_parts).astype(np.int64) if facet_parts else np.zeros(0, np.int64),
                      parts=tuple(parts), cell_regions=np.concatenate(cell_regions).astype(np.int64),
                      regions=tuple(regions))


# -- small geometry ---------------------------------------------------------------------------------
def _point(v: Any, what: str) -> tuple[float, float]:
    p = tuple(float(c) for c in np.atleast_1d(v))
    if len(p) != 2 or not all(math.isfinite(c) for c in p):
        raise ValueError(f"{what} must be two finite numbers, got {v!r}")
    return p[0], p[1]


def _positive(v: Any, what: str) -> float:
    f = float(v)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"{what} must be positive and finite, got {v!r}")
    return f


def _signed_area(ring: Sequence[Sequence[float]]) -> float:
    v = np.asarray(ring, float)
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def _extent(ring: Sequence[Sequence[float]]) -> float:
    v = np.asarray(ring, float)
    return float(np.max(v.max(axis=0) - v.min(axis=0)))


def _in_polygon(x: FloatArray, ring: Sequence[Sequence[float]]) -> BoolArray:
    """Even-odd rule (crossings of a ray to +x)."""
    v = np.asarray(ring, float)
    inside = np.zeros(x.shape[1], bool)
    for (x0, y0), (x1, y1) in zip(v, np.roll(v, -1, axis=0)):
        crosses = (y0 > x[1]) != (y1 > x[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            at = x0 + (x[1] - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x[0] < at)
    return inside


def _as_arrays(segments: Sequence[tuple[FloatArray, FloatArray]]) -> tuple[FloatArray, FloatArray]:
    """Segment end points as two ``(2, m)`` arrays."""
    return np.stack([a for a, _ in segments], axis=1), np.stack([b for _, b in segments], axis=1)


def _nearest_segment(x: FloatArray, a: FloatArray, b: FloatArray, block: int = 4096) -> tuple[FloatArray, IntArray]:
    """Per point of ``x`` (shape ``(2, n)``): the distance to the nearest of the segments from
    ``a[:, j]`` to ``b[:, j]`` and that segment's index (vectorised over segments, points in blocks)."""
    ab = b - a  # (2, m)
    length2 = np.maximum((ab * ab).sum(axis=0), 1e-300)
    dist = np.empty(x.shape[1])
    index = np.empty(x.shape[1], dtype=np.int64)
    for start in range(0, x.shape[1], block):
        p = x[:, start:start + block, None] - a[:, None, :]  # (2, k, m)
        s = np.clip((p * ab[:, None, :]).sum(axis=0) / length2, 0.0, 1.0)
        d = np.hypot(p[0] - s * ab[0], p[1] - s * ab[1])  # (k, m)
        index[start:start + block] = np.argmin(d, axis=1)
        dist[start:start + block] = d[np.arange(d.shape[0]), index[start:start + block]]
    return dist, index


#: Every domain type a Problem accepts besides the Box.
MESHED_DOMAINS = (Disk, Annulus, Polygon, GmshDomain)
