"""Figures in the style of the paper's: per-scan errors against the scan index (Figs. 3 and 4)
with the invalid scan ranges shaded, and trajectories over the building map (Fig. 1).

An error figure is described first as data (ErrorFigureSpec: one series per method, the
shaded ranges), then drawn from it, so that what a figure shows can be checked (and
summarised) without looking at pixels. Built with matplotlib's object API (no pyplot, no
global state), so they work headless and in threads; saving goes through
backend.formats.report_files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

# One colour per method, the same in every figure of a report: a qualitative palette of 15
# (Tableau 10 without its grey, which is the reference's and the shading's colour, then five
# dark or saturated ones), every pair at least ~27 CIELAB units apart, so that a report of a
# dozen methods needs no colour twice. Beyond 15 the colours repeat with a dashed line.
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
           "#000000", "#1a1a8c", "#ff00ff", "#00a087", "#b8860b", "#7f0000")
INVALID_COLOUR = "#bbbbbb"
LEGEND_ROWS = 14  # labels per legend column beside the axes; more labels: a second column
# The zoom panel: the methods sorted by RMS error (over the unshaded scans) split at the widest gap
# (ratio of consecutive RMS values, at least ZOOM_MIN_GAP) below which the full axis is at least
# ZOOM_MIN_RATIO x taller than the group's largest error; that best group is drawn again zoomed.
ZOOM_MIN_GAP = 2.0
ZOOM_MIN_RATIO = 4.0


def colours(names: Sequence[str]) -> dict[str, str]:
    return {n: PALETTE[i % len(PALETTE)] for i, n in enumerate(names)}


def _legend_columns(n_labels: int) -> int:
    return max(1, -(-n_labels // LEGEND_ROWS))


def _outside_legend(fig: Figure, ax, fontsize="small") -> None:
    """The legend beside the axes, right of them (constrained layout makes room for it), so that it
    neither covers the data nor runs off the image; every label whole."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside right upper", fontsize=fontsize, ncols=_legend_columns(len(labels)),
                   frameon=False)


@dataclass
class Series:
    """One method's errors: 1-based scan numbers and the error at each."""

    name: str
    colour: str
    scans: np.ndarray
    values: np.ndarray


@dataclass
class ErrorFigureSpec:
    """What an error-over-scan figure shows: one line per method, the invalid ranges shaded."""

    title: str
    ylabel: str
    series: list[Series] = field(default_factory=list)
    invalid_ranges: list[tuple[int, int]] = field(default_factory=list)  # 1-based inclusive
    reference: str = ""
    zoom_methods: list[str] = field(default_factory=list)  # the best methods, drawn again zoomed
    zoom_top: float | None = None  # the zoom panel's upper y limit; None: no zoom panel

    def _rms_unshaded(self, s: Series) -> float:
        v = s.values[~_in_ranges(s.scans, self.invalid_ranges) & np.isfinite(s.values)]
        return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")

    def choose_zoom(self) -> None:
        """The best methods and the y limit that shows all of their unshaded errors, when the full
        axis flattens them: the methods sorted by RMS error over the unshaded scans are split at a
        gap of at least ZOOM_MIN_GAP after which the full axis is ZOOM_MIN_RATIO x taller than the
        best group's errors; of those splits, the widest gap."""
        rms = {s.name: self._rms_unshaded(s) for s in self.series}
        order = [n for _, n in sorted((r, n) for n, r in rms.items() if np.isfinite(r))]
        by_name = {s.name: s for s in self.series}
        self.zoom_methods, self.zoom_top = [], None
        if len(order) < 2:
            return
        full = max(float(np.nanmax(s.values)) for s in self.series if np.isfinite(s.values).any())
        peak = {n: float(np.nanmax(np.where(_in_ranges(by_name[n].scans, self.invalid_ranges), np.nan,
                                            by_name[n].values), initial=0.0)) for n in order}
        candidates = []
        for cut in range(len(order) - 1):
            gap = rms[order[cut + 1]] / max(rms[order[cut]], 1e-12)
            top = max(peak[n] for n in order[:cut + 1])
            if gap >= ZOOM_MIN_GAP and 0 < top and full >= ZOOM_MIN_RATIO * top:
                candidates.append((gap, cut, top))
        if candidates:
            _, cut, top = max(candidates)
            best = set(order[:cut + 1])
            self.zoom_methods, self.zoom_top = [s.name for s in self.series if s.name in best], 1.08 * top

    def summary(self) -> dict:
        """JSON-ready, without the per-scan arrays: for the report's summary.json and the CLI."""
        return {
            "title": self.title, "ylabel": self.ylabel, "reference": self.reference,
            "methods": [s.name for s in self.series],
            "colours": {s.name: s.colour for s in self.series},
            "points": {s.name: len(s.scans) for s in self.series},
            "invalid_ranges": [[int(a), int(b)] for a, b in self.invalid_ranges],
            "zoom": None if self.zoom_top is None else {"methods": list(self.zoom_methods),
                                                        "ylim": [0.0, float(self.zoom_top)]},
        }


def _in_ranges(scans: np.ndarray, ranges_: Sequence[tuple[int, int]]) -> np.ndarray:
    scans = np.asarray(scans)
    out = np.zeros(len(scans), bool)
    for a, b in ranges_:
        out |= (scans >= a) & (scans <= b)
    return out


def error_spec(series: Mapping[str, tuple[np.ndarray, np.ndarray]], invalid_ranges: Sequence[tuple[int, int]] = (),
               ylabel: str = "position error [m]", title: str = "", colour_of: Mapping[str, str] | None = None,
               reference: str = "") -> ErrorFigureSpec:
    """The spec of an error figure. series: method -> (scan numbers (1-based), errors)."""
    colour_of = dict(colour_of or colours(list(series)))
    fallback = colours(list(series))
    spec = ErrorFigureSpec(
        title, ylabel,
        [Series(name, colour_of.get(name, fallback[name]), np.asarray(scan), np.asarray(err, float))
         for name, (scan, err) in series.items()],
        [(int(a), int(b)) for a, b in invalid_ranges], reference)
    spec.choose_zoom()
    return spec


def draw_error_figure(spec: ErrorFigureSpec, size=(10.0, 3.8)) -> Figure:
    """The figure of a spec: the invalid ranges shaded (they are not scored), one line per method,
    the legend beside the axes. When the full scale flattens the best methods (spec.zoom_top), a
    second panel below draws them again on a linear axis zoomed to their errors: the top panel
    stays the paper's figure, the bottom one resolves the methods worth comparing."""
    zoom = spec.zoom_top is not None
    fig = Figure(figsize=(size[0], size[1] * (1.75 if zoom else 1.0)), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True, height_ratios=[1, 1]) if zoom else [fig.add_subplot()]
    seen: set[str] = set()
    styles = {}
    for s in spec.series:  # beyond the palette a colour comes again: dashed then
        styles[s.name] = "--" if s.colour in seen else "-"
        seen.add(s.colour)
    for panel, ax in enumerate(axes):
        for k, (first, last) in enumerate(spec.invalid_ranges):
            ax.axvspan(first - 0.5, last + 0.5, color=INVALID_COLOUR, alpha=0.35, lw=0,
                       label="not valid" if k == 0 and panel == 0 else None)
        for s in spec.series:
            if panel == 1 and s.name not in spec.zoom_methods:
                continue
            ax.plot(s.scans, s.values, lw=1.2, color=s.colour, ls=styles[s.name],
                    label=s.name if panel == 0 else "_zoom")
        ax.set_ylabel(spec.ylabel)
        ax.set_ylim(bottom=0)
        ax.grid(True, lw=0.3, alpha=0.6)
    if zoom:
        axes[1].set_ylim(0, spec.zoom_top)
        unit = spec.ylabel.rsplit("[", 1)[-1].rstrip("]") if "[" in spec.ylabel else ""
        where = " outside the shaded scans" if spec.invalid_ranges else ""
        axes[1].set_title(f"zoomed to the best {len(spec.zoom_methods)} methods (0-{spec.zoom_top:.3g} {unit}: "
                          f"their largest error{where})", fontsize="small", loc="left")
    axes[-1].set_xlabel("scan index")
    if spec.title:
        axes[0].set_title(spec.title)
    _outside_legend(fig, axes[0])
    return fig


def error_figure(series: Mapping[str, tuple[np.ndarray, np.ndarray]], invalid_ranges: Sequence[tuple[int, int]] = (),
                 ylabel: str = "position error [m]", title: str = "", colour_of: Mapping[str, str] | None = None,
                 size=(10.0, 3.8)) -> Figure:
    """Errors of several methods against the 1-based scan number.

    series: method -> (scan numbers (1-based), errors). invalid_ranges: inclusive 1-based
    scan ranges the supervisor rejected; they are shaded (their errors are not scored).
    """
    return draw_error_figure(error_spec(series, invalid_ranges, ylabel, title, colour_of), size)


def trajectory_figure(segments: np.ndarray | None, paths: Mapping[str, np.ndarray], reference: str | None = None,
                      title: str = "", colour_of: Mapping[str, str] | None = None, size=(7.0, 7.0)) -> Figure:
    """Trajectories (method -> (n, 2) x, y in the map frame) over the building map's wall
    segments ((S, 4) x1 y1 x2 y2). The reference, if named, is drawn thick and grey as in Fig. 1."""
    colour_of = dict(colour_of or colours([n for n in paths if n != reference]))
    fig = Figure(figsize=(size[0] + 3.0, size[1]), layout="constrained")  # + the legend beside the map
    ax = fig.add_subplot()
    if segments is not None and len(segments):
        seg = np.asarray(segments, float).reshape(-1, 2, 2)
        ax.add_collection(LineCollection(seg, colors="black", linewidths=0.8, label="buildings"))
    if reference is not None and reference in paths:
        p = np.asarray(paths[reference])
        ax.plot(p[:, 0], p[:, 1], color="#888888", lw=3.0, alpha=0.8, label=reference)
    for name, p in paths.items():
        if name == reference:
            continue
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], lw=1.0, color=colour_of.get(name), label=name)
    for name, p in paths.items():  # start marker
        if len(p):
            ax.plot(p[0, 0], p[0, 1], "o", ms=4, color="black")
            break
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.grid(True, lw=0.3, alpha=0.5)
    _outside_legend(fig, ax)
    return fig
