"""The SLAM pipeline over a Dataset: a strategy or baseline started from the robot's odometry.
Shared by `refpath run slam` and the slam job kind."""

from __future__ import annotations

import numpy as np

from ..algorithms.strategy_names import BASELINES, STRATEGIES

ALL_STRATEGIES = STRATEGIES + BASELINES  # what `refpath run slam` and the slam job accept


def run_slam_on_dataset(ds, strategy: str, n_scans: int | None = None, odometry: str = "auto", progress=None,
                        **overrides):
    """(Trajectory, SlamResult | None) of one strategy or baseline on a Dataset."""
    from ..algorithms import baselines, slam
    from ..algorithms.trajectory import Trajectory

    n = ds.manifest.n_scans if n_scans is None else min(n_scans, ds.manifest.n_scans)
    if strategy in baselines.BASELINES:
        tr = baselines.baseline(ds, strategy).subset(slice(0, n))
        return tr, None
    if ds.scans is None:
        raise ValueError(f"dataset {ds.manifest.name!r} has no scans")
    order, init = start_poses(ds, odometry, n)
    cfg = slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind, **overrides)
    scans = [np.asarray(ds.scans[i]) for i in order]
    res = slam.run_strategy(scans, init, strategy, cfg, progress=progress, timestamps=ds.scan_timestamps[order])
    scan_ids = np.sort(order)
    if not np.array_equal(order, scan_ids):
        res = res.reindexed(order)
    tr = Trajectory(ds.scan_timestamps[scan_ids], res.poses, indices=scan_ids, name=strategy,
                    meta={"frame": "odometry", "strategy": strategy})
    return tr, res


def start_poses(ds, odometry: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The scans to run, in processing order, and their start poses.

    With the recorder's own pose per scan (`scan_odometry`, CARMEN logs) the first n scans
    as recorded, in that order: a log whose stamps go back (Intel) then runs as it was taken.
    Otherwise the first n scans in time, started from an odometry stream at their stamps."""
    from ..algorithms import baselines

    rec = ds.scan_odometry
    if odometry == "scan" or (odometry == "auto" and rec is not None):
        if rec is None:
            raise ValueError(f"dataset {ds.manifest.name!r} has no scan_odometry (the recorder's pose per scan)")
        return rec.indices[:n].copy(), rec.poses[:n]
    stream = _odometry_stream(ds, odometry)
    return np.arange(n), baselines.stream_at_scans(stream, ds.scan_timestamps, "odometry").poses[:n]


def _odometry_stream(ds, which: str):
    if which == "gyro" or (which == "auto" and ds.odometry_gyro is not None):
        if ds.odometry_gyro is None:
            raise ValueError(f"dataset {ds.manifest.name!r} has no odometry_gyro stream")
        return ds.odometry_gyro
    if ds.odometry is None:
        raise ValueError(f"dataset {ds.manifest.name!r} has no odometry stream to start the scans from")
    return ds.odometry


def result_arrays(tr, res) -> dict:
    arrays = {"timestamps": tr.timestamps, "poses": tr.poses, "indices": tr.indices}
    if res is not None:
        arrays.update({
            "history_scan": res.history_scan, "history_step": res.history_step,
            "history_poses": res.history_poses, "history_type": res.history_type, "edges": res.edges,
            **{f"timing_{k}": v for k, v in res.timings.items()},
            **{f"icp_{k}": np.asarray(v) for k, v in res.icp_stats.items()},
        })
    return arrays
