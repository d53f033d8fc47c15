"""The `refpath` command. Each module in this package adds its commands with
`register(app)`, so that command groups stay small and independent."""

from __future__ import annotations

import importlib
import pkgutil

from ._common import app, run_app

app.add_typer(run_app, name="run")

for _mod in sorted(m.name for m in pkgutil.iter_modules(__path__)):
    if not _mod.startswith("_"):
        importlib.import_module(f"{__name__}.{_mod}").register(app)


def main() -> None:
    app()
