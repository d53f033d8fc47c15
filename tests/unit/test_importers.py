"""Pure helpers of the importers and the data CLI."""

from __future__ import annotations

import numpy as np
import pytest

from backend.cli.data import _parse_scan_ranges
from backend.importers import no_echo_range


def test_no_echo_range_finds_a_repeated_maximum():
    rng = np.random.default_rng(0)
    ranges = [np.concatenate([rng.uniform(0.3, 40, 170), np.full(10, 50.0)]).astype(np.float32) for _ in range(20)]
    assert no_echo_range(ranges) == (50.0, "no-echo reading of the log")


def test_no_echo_range_ignores_a_lone_maximum():
    rng = np.random.default_rng(0)
    ranges = [rng.uniform(0.3, 40, 180).astype(np.float32) for _ in range(20)]
    assert no_echo_range(ranges) == (None, "default")
    assert no_echo_range([]) == (None, "default")


def test_parse_scan_ranges_is_one_based_inclusive():
    assert _parse_scan_ranges("1-3, 7", 10).tolist() == [0, 1, 2, 6]
    assert _parse_scan_ranges("10", 10).tolist() == [9]
    with pytest.raises(ValueError, match="outside scans 1..10"):
        _parse_scan_ranges("0-2", 10)
    with pytest.raises(ValueError, match="not a scan number"):
        _parse_scan_ranges("a-b", 10)
    with pytest.raises(ValueError, match="start after end"):
        _parse_scan_ranges("5-2", 10)
