"""`refpath info PATH [--json]`: what a file, folder or dataset holds."""

from __future__ import annotations

import json

import typer

from ._common import print_json, user_errors


def _short(v) -> str:
    if isinstance(v, list) and len(v) > 8:
        if all(isinstance(x, (int, float)) for x in v):
            return f"{len(v)} values, min {min(v)}, max {max(v)}"
        return f"{len(v)} items"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (dict, list)):
        s = json.dumps(v, default=str)
        return s if len(s) <= 200 else s[:197] + "..."
    return str(v)


def register(app: typer.Typer) -> None:
    @app.command()
    def info(path: str = typer.Argument(..., help="A file, folder, dataset folder or store dataset name."),
             json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout.")) -> None:
        """Detected format, counts (scans, points, poses, segments, buildings, laser records), extent, CRS."""
        from ..describe import describe

        with user_errors():
            d = describe(path)
        if json_out:
            print_json(d)
            return
        from rich.console import Console
        from rich.table import Table

        t = Table(show_header=False, box=None)
        t.add_column(style="bold")
        t.add_column()
        first = ["format", "path"] + [k for k in d if k.startswith("n_")] + ["points_per_scan", "extent", "crs",
                                                                              "offset"]
        for k in [k for k in first if k in d] + [k for k in d if k not in first]:
            t.add_row(k, _short(d[k]))
        Console().print(t)
