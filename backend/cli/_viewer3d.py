"""The standalone 3D view of a scan range (backend/viewer3d.py), on the server machine:

    .venv/bin/python -m backend.cli._viewer3d campus-mini --run mcl/ui-ref --first 40 --last 70

Not a `refpath` command (the leading underscore keeps it out of the command list): a
developer's tool. It reads the dataset and the run from the store and hands them to the view.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .. import viewer3d
from ..store import resolve_dataset


def _load(dataset: str, run: str | None):
    store, name = resolve_dataset(dataset)
    ds = store.read_dataset(name, parts=["scans", "truth", "odometry"])
    paths: dict[str, np.ndarray] = {}
    if run:
        kind, _, run_id = run.partition("/")
        arrays, _meta = store.read_artifact(name, kind, run_id)
        poses = np.asarray(arrays["poses"], dtype=np.float64)
        paths[run] = poses
    elif ds.truth is not None:
        poses = np.asarray(ds.truth.poses, dtype=np.float64)
    else:
        raise ValueError(f"dataset {name!r} has no truth: give --run KIND/RUN_ID")
    if ds.truth is not None:
        paths["truth"] = np.asarray(ds.truth.poses)
    return ds, poses, paths


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=viewer3d.__doc__.splitlines()[0])
    ap.add_argument("dataset", help="store name or dataset folder")
    ap.add_argument("--run", help="trajectory artifact KIND/RUN_ID (default: the truth)")
    ap.add_argument("--first", type=int, required=True)
    ap.add_argument("--last", type=int, required=True)
    ap.add_argument("--port", type=int, default=8081)
    ap.add_argument("--max-points", type=int, default=8000, help="per scan")
    a = ap.parse_args(argv)
    ds, poses, paths = _load(a.dataset, a.run)
    server = viewer3d.show(viewer3d.scene_data(ds, poses, a.first, a.last, paths, a.max_points), a.port)
    print(f"viewer3d on http://{viewer3d.LOOPBACK}:{a.port} (loopback only)", flush=True)
    try:
        while True:
            time.sleep(3600)
    finally:
        server.stop()


if __name__ == "__main__":
    main()
