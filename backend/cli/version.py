"""`refpath version`."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def version() -> None:
        """Print refpath's version."""
        from .. import __version__

        typer.echo(__version__)
