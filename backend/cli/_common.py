"""Helpers shared by the command modules: JSON output, errors, progress."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..errors import RefpathError
from ..json_values import json_default

# soft_wrap: a message is one line (the terminal wraps it), so that logs and scripts can grep
# it whole; rich would otherwise break it at 80 columns wherever a long path pushes it.
err_console = Console(stderr=True, soft_wrap=True)

app = typer.Typer(help="refpath: reference paths for urban 6D SLAM, and scores against them.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
# `refpath run mcl|slam|...`: command modules add their pipeline here.
run_app = typer.Typer(help="Run a pipeline on a dataset (mcl, slam, ...).", no_args_is_help=True)


def print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, default=json_default, indent=2) + "\n")


def parse_ranges(text: str, option: str | None = None) -> list[tuple[int, int]]:
    """'1-197, 242-924' (or '5'): 1-based inclusive scan ranges -> [(1, 197), (242, 924)].
    ValueError names the option and the bad part."""
    where = f"{option}: " if option else ""
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            out.append((int(a), int(b) if sep else int(a)))
        except ValueError:
            raise ValueError(f"{where}{part!r} is not a scan number or a range like 10-20") from None
    if not out:
        raise ValueError(f"{where}no scan range given")
    return out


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
