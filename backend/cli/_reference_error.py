"""The reference's predicted covariances of a stored MCL run, for the commands that score
against it (compare, report)."""

from __future__ import annotations


def reference_covariances(store, dataset: str, reference: str):
    """(run_id, predicted covariances or None) of the MCL run the comparison scores against:
    the last listed MCL artifact with the reference's poses, as backend.runs.load_runs takes it."""
    import numpy as np

    from ..reports.reference_error import ARRAY

    poses = {"mcl": ("poses", "estimates"), "refined": ("refined_poses",)}[reference]
    chosen = None
    for a in store.list_artifacts(dataset, "mcl") if store.exists(dataset) else []:
        if any(k in a["arrays"] for k in poses):
            chosen = a
    if chosen is None:
        return None, None
    if ARRAY[reference] not in chosen["arrays"]:
        return chosen["run_id"], None
    arrays, _ = store.read_artifact(dataset, "mcl", chosen["run_id"], keys=[ARRAY[reference]])
    return chosen["run_id"], np.asarray(arrays[ARRAY[reference]], np.float64)
