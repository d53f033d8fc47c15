"""Helpers shared by the command modules: JSON output, errors, progress."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..errors import RefpathError
from ..formats._textio import json_default

# soft_wrap: a message is one line (the terminal wraps it), so that logs and scripts can grep
# it whole; rich would otherwise break it at 80 columns wherever a long path pushes it.
err_console = Console(stderr=True, soft_wrap=True)

app = typer.Typer(help="refpath: reference paths for urban 6D SLAM, and scores against them.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
# `refpath run mcl|slam|...`: command modules add their pipeline here.
run_app = typer.Typer(help="Run a pipeline on a dataset (mcl, slam, ...).", no_args_is_help=True)


def print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, default=json_default, indent=2) + "\n")


def fail(message: str, code: int = 2):
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


@contextmanager
def user_errors():
    """Turn refpath's own errors (bad input) into a clear message and exit 2."""
    try:
        yield
    except (RefpathError, FileNotFoundError, ValueError) as e:
        fail(str(e))


@contextmanager
def progress_bar(description: str, total: int | None, enabled: bool = True):
    """A rich progress bar on stderr; yields `advance(n=1)`."""
    if not enabled:
        yield lambda n=1: None
        return
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=err_console, transient=True) as p:
        task = p.add_task(description, total=total)
        yield lambda n=1: p.advance(task, n)
