"""Writing reports: text files and figures (PNG, SVG), each atomically (temp file, then rename)."""

from __future__ import annotations

import io
import json
from pathlib import Path

from ..json_values import json_default
from ._textio import write_bytes_atomic

TABLE_FORMATS = ("md", "csv", "tex", "json")
FIGURE_FORMATS = ("png", "svg")


def write_text(path, text: str) -> Path:
    return write_bytes_atomic(Path(path), text.encode("utf-8"))


def figure_bytes(fig, fmt: str, dpi: int = 150) -> bytes:
    """A matplotlib Figure rendered to PNG or SVG bytes (Agg canvas; no display needed)."""
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"figure format {fmt!r}: use {', '.join(FIGURE_FORMATS)}")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if fig.canvas is None or not hasattr(fig.canvas, "print_figure"):
        FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return buf.getvalue()


def write_figure(fig, base, formats=FIGURE_FORMATS, dpi: int = 150) -> list[Path]:
    """Write `fig` as base.png, base.svg, ...; returns the paths."""
    base = Path(base)
    return [write_bytes_atomic(base.with_name(f"{base.name}.{fmt}"), figure_bytes(fig, fmt, dpi)) for fmt in formats]


def write_table(table, base, formats=TABLE_FORMATS) -> list[Path]:
    base = Path(base)
    return [write_text(base.with_name(f"{base.name}.{fmt}"), table.render(fmt)) for fmt in formats]


def write_report(report, out_dir, table_formats=TABLE_FORMATS, figure_formats=FIGURE_FORMATS) -> list[Path]:
    """All tables, figures, per-scan error CSVs, summary.json and an index report.md of a
    backend.reports.dataset_report.Report into out_dir; returns the paths written."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for stem, table in report.tables.items():
        written += write_table(table, out / stem, table_formats)
    for stem, fig in report.figures.items():
        written += write_figure(fig, out / stem, figure_formats)
    for ref in report.scores:
        if report.scores[ref] and all("e_pos" in s for s in report.scores[ref].values()):
            slug = "".join(ch if ch.isalnum() else "-" for ch in ref.lower()).strip("-")
            written.append(write_text(out / f"per-scan-errors-{slug}.csv", report.per_scan_csv(ref)))
    written.append(write_text(out / "summary.json", json.dumps(report.summary(), indent=2, default=json_default) + "\n"))
    index = [f"# Scores of dataset {report.dataset}", ""]
    for stem, table in report.tables.items():
        index += [table.to_markdown(), ""]
    for stem in report.figures:
        if "png" in figure_formats:
            index += [f"![{stem}]({stem}.png)", ""]
    index += [f"- {n}" for n in report.notes]
    written.append(write_text(out / "report.md", "\n".join(index).rstrip() + "\n"))
    return written
