"""Consensus of several people's scan-range labels (pure computation).

Each annotation labels inclusive 1-based scan ranges valid or invalid; scans it does
not cover carry no vote. A scan is valid in the consensus when at least `quorum`
annotations call it valid and more call it valid than invalid.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import combinations

import numpy as np

from ...algorithms.ranges import mask_from_ranges, ranges_from_mask

UNMARKED, VALID, INVALID = 0, 1, 2


def labels(ranges: Sequence[dict], n_scans: int) -> np.ndarray:
    """Per-scan label (UNMARKED / VALID / INVALID) of one annotation's ranges."""
    out = np.zeros(n_scans, dtype=np.int8)
    for r in ranges:
        m = mask_from_ranges([(int(r["first"]), int(r["last"]))], n_scans)
        out[m] = VALID if r["label"] == "valid" else INVALID
    return out


def fleiss_kappa(counts: np.ndarray) -> float | None:
    """Fleiss' kappa of an (items, categories) table of rater counts (same raters per item)."""
    n = counts.sum(axis=1)
    if counts.shape[0] == 0 or n[0] < 2:
        return None
    r = n[0]
    p_j = counts.sum(axis=0) / counts.sum()
    p_i = (np.square(counts).sum(axis=1) - r) / (r * (r - 1))
    p_bar, p_e = p_i.mean(), np.square(p_j).sum()
    if np.isclose(p_e, 1.0):
        return 1.0  # every rater gave every item the same label
    return float((p_bar - p_e) / (1 - p_e))


def consensus(annotations: Sequence[Sequence[dict]], n_scans: int, quorum: int) -> dict:
    """Consensus valid ranges and agreement figures of the annotations' ranges."""
    if quorum < 1:
        raise ValueError("quorum: at least 1")
    lab = np.array([labels(a, n_scans) for a in annotations], dtype=np.int8).reshape(len(annotations), n_scans)
    votes_valid = (lab == VALID).sum(axis=0)
    votes_invalid = (lab == INVALID).sum(axis=0)
    valid = (votes_valid >= quorum) & (votes_valid > votes_invalid)
    contested = (votes_valid > 0) & (votes_invalid > 0)
    k = len(annotations)
    agreement: dict = {"n_annotations": k, "contested_ranges": [list(r) for r in ranges_from_mask(contested)]}
    if k >= 2:
        agreement["unanimous_fraction"] = float(np.mean(np.all(lab == lab[0], axis=0))) if n_scans else 1.0
        agreement["pairwise_mean"] = float(np.mean([np.mean(lab[i] == lab[j]) for i, j in combinations(range(k), 2)])) \
            if n_scans else 1.0
        counts = np.stack([(lab == c).sum(axis=0) for c in (UNMARKED, VALID, INVALID)], axis=1)
        agreement["fleiss_kappa"] = fleiss_kappa(counts)
    return {
        "quorum": quorum, "n_scans": n_scans, "n_valid": int(valid.sum()),
        "ranges": [list(r) for r in ranges_from_mask(valid)],
        "votes_valid": votes_valid.astype(int).tolist(), "votes_invalid": votes_invalid.astype(int).tolist(),
        "agreement": agreement,
    }
