"""The report's figures read well: the legend fits the image beside the axes with every label whole,
every method has its own colour, and a zoom panel resolves the best methods when the full scale
flattens them. Checked on the rendered artists' extents, not on pixels."""

import itertools

import matplotlib.colors as mc
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from backend.reports import figures

# Twelve methods with the long labels of stored runs, as a full report has them.
NAMES = ["Odometry", "OdometryGyro", "GPS"] + [f"{s} ({s}-h4)" for s in (
    "odometry", "odometry-gyro", "gps", "pairwise-icp", "metascan-icp", "pairwise-lum", "metascan-lum",
    "pairwise-lum-2d", "metascan-lum-noground")]


def _lab(colour: str) -> np.ndarray:
    """CIELAB (D65) of an sRGB colour, for the distance between two palette colours."""
    c = np.array(mc.to_rgb(colour))
    c = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ c
    f = xyz / np.array([0.95047, 1.0, 1.08883])
    f = np.where(f > 0.008856, np.cbrt(f), 7.787 * f + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def _series(n=300, best=(0.8, 1.0, 1.3), worse=(8.0, 20.0, 50.0)):
    rng = np.random.default_rng(1)
    scans = np.arange(1, n + 1)
    out = {}
    for name, level in zip(NAMES, best + worse + (90.0,) * (len(NAMES) - len(best) - len(worse))):
        out[name] = (scans, level * (0.5 + rng.random(n)))
    return out


def _boxes(fig):
    FigureCanvasAgg(fig)
    r = fig.canvas.get_renderer()
    fig.draw(r)
    return r


def _legend_texts_inside(fig):
    r = _boxes(fig)
    assert len(fig.legends) == 1
    leg = fig.legends[0]
    box = fig.bbox
    for t in leg.get_texts():
        e = t.get_window_extent(r)
        assert box.x0 - 0.5 <= e.x0 and e.x1 <= box.x1 + 0.5 and box.y0 - 0.5 <= e.y0 and e.y1 <= box.y1 + 0.5, \
            f"legend label {t.get_text()!r} runs off the image"
    lb = leg.get_window_extent(r)
    for ax in fig.axes:  # beside the axes, not over the data
        assert not lb.overlaps(ax.get_window_extent(r)), "the legend covers an axes"
    return [t.get_text() for t in leg.get_texts()]


def test_palette_gives_twelve_methods_twelve_distinct_colours():
    col = figures.colours(NAMES)
    assert len(set(col.values())) == len(NAMES) == 12
    assert len(figures.PALETTE) >= 12
    # far apart, not merely different strings (CIE76 distance; tab10's pink/purple is 27.7)
    d = min(np.linalg.norm(_lab(a) - _lab(b)) for a, b in itertools.combinations(figures.PALETTE, 2))
    assert d > 25
    # none of them is the reference's grey or the shading's colour
    greys = {mc.to_hex(figures.INVALID_COLOUR), "#888888", "#7f7f7f"}
    assert not greys & {mc.to_hex(c) for c in figures.PALETTE}


def test_error_figure_legend_fits_beside_the_axes_with_every_label_whole():
    spec = figures.error_spec(_series(), [(40, 60)], "position error [m]", "Fig. 3", figures.colours(NAMES))
    labels = _legend_texts_inside(figures.draw_error_figure(spec))
    assert labels == ["not valid"] + NAMES


def test_trajectory_figure_legend_fits_beside_the_map():
    rng = np.random.default_rng(2)
    paths = {"MCL": rng.random((50, 2)) * 300, **{n: rng.random((50, 2)) * 300 for n in NAMES}}
    fig = figures.trajectory_figure(np.array([[0, 0, 300, 0]]), paths, "MCL", "map", figures.colours(NAMES))
    labels = _legend_texts_inside(fig)
    assert labels == ["buildings", "MCL"] + NAMES
    drawn = {ln.get_label(): ln.get_color() for ln in fig.axes[0].get_lines()}
    assert len({drawn[n] for n in NAMES}) == len(NAMES)


def test_many_labels_take_a_second_legend_column():
    many = [f"method number {i}" for i in range(20)]
    scans = np.arange(1, 11)
    spec = figures.error_spec({n: (scans, np.full(10, i + 1.0)) for i, n in enumerate(many)})
    fig = figures.draw_error_figure(spec)
    _legend_texts_inside(fig)
    assert fig.legends[0]._ncols == 2
    # beyond the palette a colour comes again, then dashed: no two lines look the same
    looks = [(ln.get_color(), ln.get_linestyle()) for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert len(set(looks)) == len(many)


def test_zoom_panel_resolves_the_best_methods_on_a_linear_axis():
    series = _series()
    # a spike of a best method in the shaded scans does not set the zoom (those scans are not scored)
    series[NAMES[0]][1][49] = 50.0
    spec = figures.error_spec(series, [(40, 60)], "position error [m]", "", figures.colours(NAMES))
    assert spec.zoom_methods == NAMES[:3]  # split at the widest gap: 1.3 m -> 8 m
    unshaded = (series[NAMES[0]][0] < 40) | (series[NAMES[0]][0] > 60)
    top = max(series[n][1][unshaded].max() for n in NAMES[:3])
    assert top < spec.zoom_top <= 1.1 * top
    fig = figures.draw_error_figure(spec)
    full, zoom = fig.axes
    assert full.get_ylim()[1] >= 80 and zoom.get_ylim() == pytest.approx((0.0, spec.zoom_top))
    assert [ln.get_color() for ln in zoom.get_lines()] == [figures.colours(NAMES)[n] for n in NAMES[:3]]
    assert zoom.get_yscale() == "linear"
    assert spec.summary()["zoom"] == {"methods": NAMES[:3], "ylim": [0.0, spec.zoom_top]}


def test_no_zoom_panel_when_the_full_scale_already_shows_every_method():
    scans = np.arange(1, 51)
    spec = figures.error_spec({"a": (scans, np.full(50, 1.0)), "b": (scans, np.full(50, 1.5))})
    assert spec.zoom_top is None and spec.summary()["zoom"] is None
    assert len(figures.draw_error_figure(spec).axes) == 1
    # a gap, but the worse method is not tall enough to flatten the better one
    spec = figures.error_spec({"a": (scans, np.full(50, 1.0)), "b": (scans, np.full(50, 3.0))})
    assert spec.zoom_top is None
