"""The generic figures: one style per solver (plugins included, never shared), work-precision and convergence
curves joined coarse to fine with the legend beside the axes, error maps on a domain's own triangles."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from comparison import list_solvers, plots
from comparison.fields import triangulate
from comparison.plots import palette, styles


def test_every_solver_has_its_own_colour_and_marker():
    extra = [f"plugin-{i}" for i in range(40)]  # unregistered names, beyond the fixed colours
    pal = palette(extra)
    names = [*list_solvers(), *extra]
    assert set(pal) == set(names)
    colours = [pal[n].colour for n in names]
    assert len(set(colours)) == len(names)  # a curve is told apart by its colour alone
    assert {pal[n].marker for n in list_solvers()} >= {"o", "s"}  # markers vary too


def test_a_solvers_style_does_not_depend_on_the_figure():
    one = palette(["zz-mine"])
    two = palette(["aa-other", "zz-mine"])
    assert all(one[n] == two[n] for n in list_solvers())  # registered solvers: fixed by the registry
    s = styles([("fem-skfem P1", "fem-skfem"), ("fem-skfem P2", "fem-skfem")])
    assert s["fem-skfem P1"]["color"] == s["fem-skfem P2"]["color"] and s["fem-skfem P1"]["ls"] != s["fem-skfem P2"]["ls"]


# -- work-precision and convergence figures: resolution order, legend beside, readable ticks -------------


@pytest.fixture
def drawn(monkeypatch):
    """The figures a plotting function saves, kept open for inspection."""
    figs = []
    save = plots.save

    def keep(fig, path):
        figs.append(fig)
        return save(fig, path)

    monkeypatch.setattr(plots, "save", keep)
    return figs


def _table():
    # fem's time is not monotone in N (a noisy clock): joined by N, not sorted by time (which zigzags)
    return pd.DataFrame({"label": ["fem-skfem"] * 3 + ["fo-ssph"] * 3, "solver": ["fem-skfem"] * 3 + ["fo-ssph"] * 3,
                         "resolution": [11, 21, 41] * 2, "dx": [0.1, 0.05, 0.025] * 2,
                         "total_s": [0.030, 0.021, 0.060, 0.2, 0.25, 0.4],
                         "max_error": [1e-2, 2.6e-3, 6e-4, 8e-2, 2e-2, 5e-3]})


def _renderer(fig):
    """A renderer of the laid-out figure (pyplot has closed it: an Agg canvas of its own)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def test_work_precision_joins_points_in_resolution_order_with_the_legend_beside(drawn, tmp_path):
    plots.work_precision_figure("p", _table(), tmp_path / "wp.png", tolerances={"1e-2 S": 1e-2})
    (fig,) = drawn
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert list(lines["fem-skfem"].get_xdata()) == [0.030, 0.021, 0.060]  # N = 11, 21, 41, not time-sorted
    assert lines["fem-skfem"].get_color() != lines["fo-ssph"].get_color()
    r = _renderer(fig)
    legend = ax.get_legend().get_window_extent(r)
    axes = ax.get_window_extent(r)
    assert legend.x0 >= axes.x1  # beside the axes: over no curve
    for label in (ax.xaxis.label, ax.yaxis.label):
        assert not legend.overlaps(label.get_window_extent(r))  # and over no axis label
    # the x data span less than a decade: labelled 1-2-5 ticks, at least two of them inside the axes
    lo, hi = ax.get_xlim()
    shown = [t for t in ax.xaxis.get_majorticklocs() if lo <= t <= hi]
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert len(shown) >= 2 and len(labels) >= 2


def test_the_convergence_figure_keeps_its_legend_off_the_axes(drawn, tmp_path):
    plots.convergence_figure("p", _table(), tmp_path / "c.png")
    (fig,) = drawn
    ax = fig.axes[0]
    r = _renderer(fig)
    assert ax.get_legend().get_window_extent(r).x0 >= ax.get_window_extent(r).x1
    assert list(ax.get_lines()[0].get_xdata()) == [0.1, 0.05, 0.025]  # coarse to fine


def test_an_annulus_is_drawn_on_its_own_triangles_not_its_hull():
    inner, outer, rings, around = 0.5, 1.0, 9, 96
    r, a = np.meshgrid(np.linspace(inner, outer, rings), np.linspace(0, 2 * np.pi, around, endpoint=False))
    p = np.vstack([(r * np.cos(a)).ravel(), (r * np.sin(a)).ravel()])

    def area(tri):
        x, y = p[0][tri], p[1][tri]
        return 0.5 * np.abs((x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])).sum()

    hull = triangulate(p)
    ring = np.pi * (outer**2 - inner**2)
    assert area(hull) > 1.3 * ring  # the convex hull fills the hole (pi r^2 = 0.79 more)
    by_domain = triangulate(p, inside=lambda x: np.hypot(*x) >= inner)
    dx = 2 * np.pi * outer / around
    by_radius = triangulate(p, max_circumradius=2 * dx)
    for tri in (by_domain, by_radius):
        # the polygonal ring: pi (R^2 - r^2) less the chords' segments, (2 pi^2 / 3) / 96^2 = 0.07 % of each disk
        assert area(tri) == pytest.approx(ring, rel=2e-3)


# -- drawing: shared x without linked axes, figures drawn in worker processes, triangulations kept --------


def _grid(tmp_path, name, linked):
    """A 2 x 3 grid of curves over different x ranges, the last panel hidden, saved as ``name``."""
    plt = plots.pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(7, 4), squeeze=False, sharex=linked)
    for k, ax in enumerate(axes.flat[:5]):
        x = np.linspace(0.1 * k, 1.0 + 0.3 * k, 20)
        ax.plot(x, np.sin(3 * x) * 10.0 ** -k, marker="o", markevery=4)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
        ax.set_xlabel("x")
    axes.flat[5].set_visible(False)
    if not linked:
        plots.share_x(axes)
    fig.tight_layout()
    plots.save(fig, tmp_path / name)
    plt.close(fig)
    from PIL import Image

    return np.asarray(Image.open(tmp_path / name))


def test_share_x_draws_what_linked_axes_draw(tmp_path):
    # the same x range on every panel and tick labels on the bottom row only, pixel for pixel
    assert np.array_equal(_grid(tmp_path, "linked.png", True), _grid(tmp_path, "shared.png", False))


@pytest.fixture
def in_workers(monkeypatch):
    """Figures drawn by two worker processes (where two cores are usable)."""
    monkeypatch.setenv(plots.WORKERS_ENV, "2")
    return plots.workers() > 1


def test_figures_drawn_in_workers_are_the_figures_drawn_here(tmp_path, monkeypatch, in_workers):
    import os

    here, there = tmp_path / "here", tmp_path / "there"
    drawings = plots.Drawings()
    drawings.submit(plots.convergence_figure, "toy", _table(), there / "c.png")
    pid = drawings.submit(os.getpid)
    drawings.wait()
    assert pid.result() != os.getpid() or not in_workers  # drawn elsewhere, unless one core is all there is
    monkeypatch.setenv(plots.WORKERS_ENV, "1")
    serial = plots.Drawings()
    assert serial.submit(os.getpid).result() == os.getpid()  # one process: drawn here, at once
    serial.submit(plots.convergence_figure, "toy", _table(), here / "c.png")
    serial.wait()
    assert (here / "c.png").read_bytes() == (there / "c.png").read_bytes()  # a figure depends on its arguments only


def test_a_worker_styles_solvers_as_the_asking_process_does(monkeypatch, in_workers):
    real = palette(["zz-mine"])["zz-mine"]
    monkeypatch.setattr(plots, "_registered", lambda: ["aa-plugin", "bb-plugin"])  # registered here at run time
    mine = palette(["zz-mine"])["zz-mine"]
    assert mine != real  # the third name, not after every registered solver
    assert plots.Drawings().submit(palette, ["zz-mine"]).result()["zz-mine"] == mine


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_figures_error_is_raised_by_wait(monkeypatch, workers):
    monkeypatch.setenv(plots.WORKERS_ENV, workers)
    drawings = plots.Drawings()
    drawings.submit(int, "not a number")
    with pytest.raises(ValueError, match="not a number"):
        drawings.wait()


def test_a_triangulation_is_kept_and_filtered_per_call():
    from comparison import fields

    g = np.linspace(-1.0, 1.0, 31)
    p = np.array(np.meshgrid(g, g)).reshape(2, -1)
    p = p[:, np.hypot(*p) > 0.3]
    full = triangulate(p)
    ring = triangulate(p, inside=lambda x: np.hypot(*x) > 0.35)
    assert 0 < len(ring) < len(full)  # the filter applies to the kept triangulation, not to a copy of the last
    fields._DELAUNAY.clear()
    assert np.array_equal(triangulate(p), full)  # computed afresh: the same triangles
    assert np.array_equal(triangulate(p, inside=lambda x: np.hypot(*x) > 0.35), ring)


def test_a_dead_worker_does_not_stop_the_next_report(in_workers):
    import os
    from concurrent.futures.process import BrokenProcessPool

    if not in_workers:
        pytest.skip("one usable core: no worker processes")
    dying = plots.Drawings()
    dying.submit(os._exit, 1)  # a worker killed while it draws (out of memory, a signal)
    with pytest.raises(BrokenProcessPool):
        dying.wait()
    assert plots.Drawings().submit(os.getpid).result() != os.getpid()  # new workers draw the next report
