"""Scan numbering and inclusive scan ranges.

The paper, the API, the UI, exports and annotations count scans from 1; arrays inside
are 0-based. These are the only places where one is turned into the other.
Ranges are inclusive at both ends: (198, 241) covers scans 198..241.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def scan_number(index0):
    """0-based array index -> 1-based scan number."""
    return np.asarray(index0) + 1 if np.ndim(index0) else int(index0) + 1


def scan_index(number1):
    """1-based scan number -> 0-based array index."""
    return np.asarray(number1) - 1 if np.ndim(number1) else int(number1) - 1


def mask_from_ranges(ranges: Iterable[tuple[int, int]], n_scans: int) -> np.ndarray:
    """Boolean mask over 0-based indices that is True inside the 1-based inclusive ranges."""
    mask = np.zeros(n_scans, dtype=bool)
    for first, last in ranges:
        if first > last:
            raise ValueError(f"range [{first}, {last}]: start after end")
        if first < 1 or last > n_scans:
            raise ValueError(f"range [{first}, {last}] outside scans 1..{n_scans}")
        mask[scan_index(first): scan_index(last) + 1] = True
    return mask


def ranges_from_mask(mask) -> list[tuple[int, int]]:
    """Inclusive 1-based ranges of the True runs of a 0-based boolean mask."""
    m = np.asarray(mask, dtype=bool)
    if m.size == 0:
        return []
    d = np.diff(np.concatenate([[0], m.view(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(int(scan_number(s)), int(scan_number(e))) for s, e in zip(starts, ends)]
