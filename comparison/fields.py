"""2D fields: contour figures of a run's values and errors, and VTU files for ParaView.

Rendering: each field is drawn by pyvista (VTK) off-screen — ``pyvista.OFF_SCREEN = True``
and one ``Plotter(off_screen=True)``, whose camera is fitted to the points' bounding box,
so the screenshot covers the domain exactly. This works here without a display (VTK opens
an EGL/OSMesa context by itself; its "bad X server connection" warning is silenced). The
rendered images are then placed on matplotlib axes, which add what VTK draws poorly:
labelled axes with units, a colour bar with the quantity and unit per panel, panel titles,
all in the same style and font as the other figures. Where pyvista cannot be imported or
cannot render (no OpenGL context at all), :func:`contour_figure` falls back to matplotlib
``tricontourf`` on the same triangulation, and its :class:`Rendered` says which back end
drew the figure (``HEATBENCH_FIELDS_BACKEND=matplotlib`` forces the fallback).

The triangulation of a point set is the Delaunay triangulation (:func:`triangulate`),
in a canonical order; on a regular grid it splits each grid cell in two. VTU files
(:func:`write_vtu`) are written through meshio (binary, zlib), and depend only on their input.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Panel:
    """One field to draw: values at 2D points, a panel title and the colour-bar title."""

    points: FloatArray  # (2, n)
    values: FloatArray  # (n,)
    title: str
    bar: str  # colour-bar title, e.g. "T (degC)"
    symmetric: bool = False  # colour range symmetric about 0 (errors)
    levels: int = 10  # contour lines drawn over the colours (0: none)
    clim: tuple[float, float] | None = None
    #: colour range from the 1st to 99th percentile (symmetric: the 99th of abs), so that a few
    #: extreme points (a discontinuous corner) do not wash out the rest; beyond it the end colours
    robust: bool = False
    #: the triangles ``(m, 3)`` to draw on (None: the Delaunay triangulation of the points, which
    #: covers their convex hull; pass :func:`triangulate` with ``inside`` or ``max_circumradius``
    #: for a domain with a hole or a re-entrant corner)
    triangles: npt.NDArray[np.int64] | None = None


@dataclass(frozen=True)
class Rendered:
    """What :func:`contour_figure` wrote, and with which back end."""

    path: Path
    backend: str  # "pyvista" or "matplotlib"


def triangulate(points: npt.ArrayLike, *, inside: Any = None,
                max_circumradius: float | None = None) -> npt.NDArray[np.int64]:
    """Triangles ``(m, 3)`` of the Delaunay triangulation of 2D points ``(2, n)``.

    Qhull with ``Qbb Qc Qz Q12`` handles the co-circular quadruples of a regular grid
    deterministically. Triangles of near-zero area (slivers along a straight boundary)
    are dropped.

    The Delaunay triangulation covers the points' convex hull; on a domain that is not convex
    (an annulus's hole, an L-shape's notch) it bridges what is outside. ``inside`` (a domain's
    ``contains``: ``f(x (2, k)) -> bool (k,)``) drops the triangles whose centroid it refuses;
    ``max_circumradius`` drops those whose circumscribed circle is wider (an alpha shape,
    Edelsbrunner, Kirkpatrick & Seidel, IEEE Trans. Inf. Theory 29 (1983) 551: with a radius of
    about twice the spacing it keeps a point set's own triangles and drops the bridges).
    """
    p = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(2, -1).T)
    tri = _delaunay(p)
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    scale = np.ptp(p, axis=0).prod() / max(len(p), 1)
    keep = area > 1e-9 * scale
    if max_circumradius is not None:
        ab = np.hypot(*(b - a).T)
        bc = np.hypot(*(c - b).T)
        ca = np.hypot(*(a - c).T)
        radius = ab * bc * ca / np.maximum(4.0 * area, np.finfo(float).tiny)  # R = abc / (4 area)
        keep &= radius <= max_circumradius
    if inside is not None:
        centroid = ((a + b + c) / 3.0).T
        keep &= np.asarray(inside(centroid), dtype=bool)
    tri = tri[keep]
    # a canonical order, so the files do not depend on Qhull's internal order
    tri = np.sort(tri, axis=1)
    return tri[np.lexsort(tri.T[::-1])]


#: Delaunay triangulations kept for their point sets (a report draws each run's points several times:
#: its field, its error, its VTU file), at most :data:`_KEEP` of them, the oldest dropped first.
_DELAUNAY: OrderedDict[bytes, npt.NDArray[np.int64]] = OrderedDict()
_KEEP = 64


def _delaunay(p: FloatArray) -> npt.NDArray[np.int64]:
    """The simplices of Qhull's Delaunay triangulation of the points ``p`` (n, 2), computed once per
    point set (the same points give the same triangles: Qhull is deterministic)."""
    from scipy.spatial import Delaunay

    key = hashlib.blake2b(p.tobytes(), digest_size=20).digest() + str(p.shape).encode()
    if key in _DELAUNAY:
        _DELAUNAY.move_to_end(key)
        return _DELAUNAY[key]
    tri = Delaunay(p, qhull_options="Qbb Qc Qz Q12").simplices.astype(np.int64)
    tri.flags.writeable = False  # shared by every caller
    _DELAUNAY[key] = tri
    if len(_DELAUNAY) > _KEEP:
        _DELAUNAY.popitem(last=False)
    return tri


def _limits(panel: Panel) -> tuple[float, float]:
    if panel.clim is not None:
        return panel.clim
    v = np.asarray(panel.values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (0.0, 1.0)
    if panel.symmetric:
        m = float(np.percentile(np.abs(v), 99) if panel.robust else np.max(np.abs(v))) or 1e-16
        return (-m, m)
    lo, hi = (float(np.percentile(v, 1)), float(np.percentile(v, 99))) if panel.robust else (float(v.min()),
                                                                                           float(v.max()))
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        lo, hi = lo - 0.5, hi + 0.5
    return (lo, hi)


def contour_figure(panels: Sequence[Panel], path: str | Path, ncols: int, title: str = "",
                   backend: str | None = None, axis_unit: str = "m") -> Rendered:
    """Filled contour plots of ``panels`` in a grid of ``ncols`` columns, written to ``path`` (PNG).

    ``backend`` is ``"pyvista"``, ``"matplotlib"`` or None (pyvista, falling back to
    matplotlib if it fails). ``HEATBENCH_FIELDS_BACKEND`` in the environment overrides None.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    backend = backend or os.environ.get("HEATBENCH_FIELDS_BACKEND") or None
    if backend in (None, "pyvista"):
        try:
            _figure(panels, path, ncols, title, "pyvista", axis_unit)
            return Rendered(path, "pyvista")
        except Exception:  # no pyvista, or no OpenGL context: draw with matplotlib
            if backend == "pyvista":
                raise
    _figure(panels, path, ncols, title, "matplotlib", axis_unit)
    return Rendered(path, "matplotlib")


# -- pyvista ------------------------------------------------------------------------------
_PX = 360  # rendered pixels along the longer side of a panel


def _pyvista_images(panels: Sequence[Panel], px: int = _PX) -> list[np.ndarray]:
    """Each panel rendered by VTK off-screen, the camera fitted to the points' bounding box.

    One plotter serves every panel (cleared in between): creating a render window costs
    more than rendering a panel. Each panel is rendered once, when its scene is complete (adding
    a mesh or resizing the window would render it too: a render costs more than the rest).
    """
    import pyvista as pv
    import vtk

    vtk.vtkObject.GlobalWarningDisplayOff()  # "bad X server connection" is expected off-screen
    pv.OFF_SCREEN = True
    images = []
    plotter: Any = pv.Plotter(off_screen=True, window_size=[px, px], border=False)  # pyvista's own hints are partial
    try:
        for panel in panels:
            p = np.asarray(panel.points, dtype=float).reshape(2, -1)
            (x0, x1), (y0, y1) = (p[0].min(), p[0].max()), (p[1].min(), p[1].max())
            w, h = max(x1 - x0, 1e-12), max(y1 - y0, 1e-12)
            plotter.clear()
            size = (int(round(px * min(1.0, w / h))), int(round(px * min(1.0, h / w))))
            if tuple(plotter.window_size) != size:
                plotter.window_size = size
            plotter.set_background("white")
            mesh = _polydata(p, panel.values, panel.triangles)
            lo, hi = _limits(panel)
            plotter.add_mesh(mesh, scalars="T", cmap=_cmap(panel), clim=(lo, hi), n_colors=256,
                             show_scalar_bar=False, lighting=False, render=False)
            iso = np.linspace(lo, hi, panel.levels + 2)[1:-1]
            lines = mesh.contour(isosurfaces=list(iso), scalars="T") if panel.levels > 0 else None
            if lines is not None and lines.n_points:
                plotter.add_mesh(lines, color="black" if panel.symmetric else "white", line_width=1.0,
                                 lighting=False, render=False)
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            plotter.camera_position = [(cx, cy, 10.0), (cx, cy, 0.0), (0.0, 1.0, 0.0)]
            plotter.enable_parallel_projection()
            plotter.camera.parallel_scale = 0.5 * h
            plotter.render()
            images.append(np.asarray(plotter.screenshot(return_img=True)))
    finally:
        plotter.close()
    return images


def _cmap(panel: Panel) -> str:
    return "RdBu_r" if panel.symmetric else "inferno"


def _polydata(points: FloatArray, values: FloatArray, triangles: npt.NDArray[np.int64] | None = None):
    import pyvista as pv

    p = np.asarray(points, dtype=float).reshape(2, -1)
    tri = triangulate(p) if triangles is None else np.asarray(triangles, dtype=np.int64)
    xyz = np.column_stack([p[0], p[1], np.zeros(p.shape[1])])
    faces = np.column_stack([np.full(len(tri), 3), tri]).ravel()
    mesh = pv.PolyData(xyz, faces)
    mesh.point_data["T"] = np.asarray(values, dtype=float)
    return mesh


# -- the figure (matplotlib axes, colour bars and titles around either rendering) -----------
def _figure(panels: Sequence[Panel], path: Path, ncols: int, title: str, backend: str, axis_unit: str) -> None:
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.tri import Triangulation

    from .plots import pyplot, save

    plt = pyplot()
    images = _pyvista_images(panels) if backend == "pyvista" else None
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.8 * ncols, 3.0 * nrows), squeeze=False)
    for k, (ax, panel) in enumerate(zip(axes.flat, panels)):
        p = np.asarray(panel.points, dtype=float).reshape(2, -1)
        extent = (p[0].min(), p[0].max(), p[1].min(), p[1].max())
        lo, hi = _limits(panel)
        if images is not None:
            ax.imshow(images[k], extent=extent, origin="upper", interpolation="bilinear")
            mappable = ScalarMappable(Normalize(lo, hi), cmap=_cmap(panel))
            extend = "both" if panel.robust else "neither"
        else:
            tri = Triangulation(p[0], p[1], triangulate(p) if panel.triangles is None else panel.triangles)
            mappable = ax.tricontourf(tri, panel.values, levels=np.linspace(lo, hi, 41), cmap=_cmap(panel),
                                      extend="both")
            extend = "both"
            if panel.levels > 0:
                ax.tricontour(tri, panel.values, levels=np.linspace(lo, hi, panel.levels + 2)[1:-1],
                              colors="k" if panel.symmetric else "w", linewidths=0.5)
        ticks = np.linspace(lo, hi, 5) if panel.symmetric else None  # 0 exactly in the middle, not -1e-19
        fig.colorbar(mappable, ax=ax, label=panel.bar, format="%.3g", fraction=0.046, pad=0.04, extend=extend,
                     ticks=ticks)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_aspect("equal")
        ax.set_title(panel.title, fontsize=8)
        ax.set_xlabel(f"x ({axis_unit})" if axis_unit else "x")
        ax.set_ylabel(f"y ({axis_unit})" if axis_unit else "y")
        ax.grid(False)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)


# -- VTU ----------------------------------------------------------------------------------
def write_vtu(path: str | Path, points: npt.ArrayLike, point_data: Mapping[str, npt.ArrayLike]) -> Path:
    """Write 2D (or 3D) points, their Delaunay triangles (2D) or vertices, and point data as VTU.

    ``point_data`` maps array names (``"T t=0.1"``) to ``(n,)`` arrays. Binary with zlib
    compression; the file depends only on its inputs (no time stamps).
    """
    import meshio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    p = np.asarray(points, dtype=float)
    dim, n = p.shape
    xyz = np.zeros((n, 3))
    xyz[:, :dim] = p.T
    if dim == 2:
        cells = [("triangle", triangulate(p))]
    else:
        cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    data = {k: np.ascontiguousarray(np.asarray(v, dtype=float)) for k, v in point_data.items()}
    meshio.write(path, meshio.Mesh(xyz, cells, point_data=data), file_format="vtu", binary=True,
                 compression="zlib")
    return path
