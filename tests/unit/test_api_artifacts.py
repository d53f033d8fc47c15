"""api/artifacts.py: what the store cannot give is a 404 naming what was asked for, never a 500."""

from __future__ import annotations

import numpy as np
import pytest

from backend.api.artifacts import artifact_or_404, dataset_part_or_404, missing_as_404
from backend.api.errors import ApiError
from backend.store import Store
from tests.unit.test_store import make_dataset


@pytest.fixture
def store(tmp_path) -> Store:
    s = Store(str(tmp_path / "store"))
    s.write_dataset(make_dataset(parts=("scans", "truth")))
    s.write_artifact("campus", "mcl", "run-1", {"best": np.arange(6)}, {"n": 6})
    return s


def _404(fn, *args) -> str:
    with pytest.raises(ApiError) as e:
        fn(*args)
    assert e.value.status == 404 and e.value.code == "not_found"
    return e.value.message


def test_an_artifact_is_read_or_named_as_missing(store):
    arrays, meta = artifact_or_404(store, "campus", "mcl", "run-1", "MCL run run-1")
    assert arrays["best"].tolist() == list(range(6)) and meta == {"n": 6}
    msg = _404(artifact_or_404, store, "campus", "mcl", "run-2", "MCL run run-2")
    assert msg.startswith("MCL run run-2 (") and msg.endswith("not found")
    assert _404(artifact_or_404, store, "nowhere", "mcl", "run-1", "MCL run run-1").startswith("MCL run run-1 (")


def test_a_dataset_part_absent_or_unreadable_is_a_404(store):
    assert dataset_part_or_404(store, "campus", "truth", "truth of campus", "no truth").poses.shape == (6, 6)
    assert _404(dataset_part_or_404, store, "campus", "gps", "GPS of campus", "campus has no GPS") == \
        "campus has no GPS not found"
    assert _404(dataset_part_or_404, store, "other", "truth", "truth of other", "x").startswith("truth of other (")


def test_other_errors_pass_unless_named():
    with pytest.raises(KeyError):
        with missing_as_404("thing"):
            raise KeyError("k")
    with pytest.raises(ApiError):
        with missing_as_404("thing", KeyError):
            raise KeyError("k")
