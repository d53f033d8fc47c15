"""Job kinds: each is a small function `fn(ctx, params) -> result dict` registered under
a name, with a pydantic model of its parameters (checked when the job is created).

The built-in kinds register when the package is imported (`jobs/__init__.py`), so this
module, which every kind imports, imports none of them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pydantic import BaseModel


class JobCancelled(Exception):
    """Raised inside a job when someone asked to cancel it (checked at progress updates)."""


@dataclass(frozen=True)
class JobKind:
    name: str
    fn: Callable
    params: type[BaseModel]
    description: str
    needs_dataset: bool = True  # parameters name a dataset of the store


KINDS: dict[str, JobKind] = {}


def job_kind(name: str, params: type[BaseModel], needs_dataset: bool = True):
    """Register `fn(ctx, params)` as job kind `name`; its docstring's first line describes it."""

    def deco(fn):
        doc = (fn.__doc__ or name).strip().splitlines()[0]
        KINDS[name] = JobKind(name, fn, params, doc, needs_dataset)
        return fn

    return deco


def get_kind(name: str) -> JobKind:
    try:
        return KINDS[name]
    except KeyError:
        raise ValueError(f"unknown job kind {name!r}; known: {', '.join(sorted(KINDS))}") from None


def all_kinds() -> dict[str, JobKind]:
    return dict(KINDS)


def check_parameters(kind: str, parameters: dict) -> dict:
    """The parameters validated and with defaults filled in (ValueError naming the field)."""
    from pydantic import ValidationError

    k = get_kind(kind)
    try:
        return k.params.model_validate(parameters).model_dump(mode="json")
    except ValidationError as e:
        first = e.errors()[0]
        loc = ".".join(str(x) for x in first["loc"]) or "parameters"
        raise ValueError(f"job {kind}: parameter {loc}: {first['msg']}") from None
