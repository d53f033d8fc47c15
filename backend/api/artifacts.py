"""Reading the store to answer a request: what the store cannot give (no such dataset,
run or array file, a damaged one: a DatasetError) is a 404 naming what was asked for
and why, never a 500. The one way every route and service turns a store read into an
answer."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from ..errors import DatasetError
from .errors import not_found


@contextmanager
def missing_as_404(what: str, *also: type[Exception]) -> Iterator[None]:
    """A DatasetError (or one of `also`) inside the block -> 404 "<what> not found (<why>)"."""
    try:
        yield
    except (DatasetError, *also) as e:
        raise not_found(f"{what} ({e})") from None


def artifact_or_404(store, dataset: str, kind: str, run_id: str, what: str) -> tuple[dict, dict]:
    """(arrays, meta) of the run `kind/run_id` of `dataset`; else 404 naming `what`."""
    with missing_as_404(what):
        return store.read_artifact(dataset, kind, run_id)


def dataset_part_or_404(store, dataset: str, part: str, what: str, absent: str):
    """One part of a stored dataset (map, scans, odometry, truth, ...): 404 naming `what`
    when the store cannot read it, 404 `absent` when the dataset has none."""
    with missing_as_404(what):
        value = getattr(store.read_dataset(dataset, parts=[part]), part)
    if value is None:
        raise not_found(absent)
    return value
