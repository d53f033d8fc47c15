"""The 3D view of a scan range: the 3D scans of scans FIRST..LAST placed at a trajectory's
poses and coloured by class as in the paper's Fig. 5 (ground / wall / other), with the
trajectories as lines, in a viser scene (float32 points).

viser has no login of its own, so this binds to the loopback interface only; people reach
it through the refpath app, which starts one per request and forwards /viewer3d/{id}/
(HTTP and websocket) only for the logged-in user who opened it (backend/api/viewer/).
It draws what it is given (a dataset's scans, poses, paths) and reads nothing itself.
Standalone, on the server machine (backend/cli/_viewer3d.py reads the store for it):

    .venv/bin/python -m backend.cli._viewer3d campus-mini --run mcl/ui-ref --first 40 --last 70
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .algorithms.classes import CLASS_GROUND, CLASS_OTHER, CLASS_WALL
from .algorithms.geometry import pose_to_matrix, transform_points

LOOPBACK = "127.0.0.1"
# Fig. 5 of the paper: ground grey-brown, walls blue, other (trees, cars, people) green.
CLASS_COLOURS = {CLASS_GROUND: (150, 130, 110), CLASS_WALL: (50, 110, 230), CLASS_OTHER: (60, 180, 80)}
PATH_COLOURS = [(230, 60, 40), (240, 160, 20), (30, 160, 150), (150, 80, 220)]


@dataclass
class SceneData:
    points: np.ndarray  # (N, 3) float32, map frame
    colours: np.ndarray  # (N, 3) uint8
    paths: dict[str, np.ndarray]  # name -> (K, 3) float32 positions


def class_colours(classes: np.ndarray) -> np.ndarray:
    out = np.empty((len(classes), 3), dtype=np.uint8)
    out[:] = CLASS_COLOURS[CLASS_OTHER]
    for c, rgb in CLASS_COLOURS.items():
        out[classes == c] = rgb
    return out


def scene_data(ds, poses: np.ndarray, first: int, last: int, paths: dict[str, np.ndarray],
               max_points_per_scan: int = 8000, seed: int = 0) -> SceneData:
    """Scans first..last (1-based, inclusive) of `ds` at `poses` (rows = scans), classed
    by the stored classes when the dataset has them, else by pointcloud.classify. Scans
    whose pose is NaN (a run that skipped them) are left out."""
    if not 1 <= first <= last <= len(ds.scans):
        raise ValueError(f"scan range [{first}, {last}] outside 1..{len(ds.scans)}")
    if len(poses) < last:
        raise ValueError(f"the trajectory has {len(poses)} poses, fewer than scan {last}")
    rng = np.random.default_rng(seed)
    pts, cols = [], []
    for number in range(first, last + 1):
        i = number - 1
        if not np.all(np.isfinite(poses[i])):
            continue
        p = np.asarray(ds.scans.points[ds.scans.offsets[i]:ds.scans.offsets[i + 1]], dtype=np.float64)
        cls = ds.scans.classes_of(i)
        if cls is None:
            from .algorithms.pointcloud import classify

            cls = classify(p)
        if len(p) > max_points_per_scan:  # keep the browser responsive over long ranges
            keep = rng.choice(len(p), max_points_per_scan, replace=False)
            p, cls = p[keep], np.asarray(cls)[keep]
        pts.append(transform_points(pose_to_matrix(poses[i]), p).astype(np.float32))
        cols.append(class_colours(np.asarray(cls)))
    if not pts:
        raise ValueError(f"the trajectory has no pose for any scan in [{first}, {last}]")
    return SceneData(np.concatenate(pts), np.concatenate(cols),
                     {k: np.asarray(v[np.all(np.isfinite(v[:, :3]), axis=1), :3], dtype=np.float32)
                      for k, v in paths.items()})


def show(data: SceneData, port: int = 8081, host: str = LOOPBACK, verbose: bool = True):
    """Start a viser server with the scene; loopback only (port 0: a free one, see
    server.get_port())."""
    if host not in (LOOPBACK, "localhost", "::1"):
        raise ValueError(f"viewer3d binds to loopback only (got {host!r}); reach it through the app")
    import viser

    server = viser.ViserServer(host=host, port=port, verbose=verbose)
    # Aim the first view at the scans: map coordinates are far from viser's default origin.
    server.scene.set_up_direction("+z")
    if len(data.points):
        lo, hi = data.points.min(axis=0).astype(float), data.points.max(axis=0).astype(float)
        centre, extent = (lo + hi) / 2, float(max(np.max(hi - lo), 5.0))
        server.initial_camera.look_at = tuple(centre)
        server.initial_camera.position = tuple(centre + np.array([-0.6, -0.6, 0.5]) * extent)
        server.initial_camera.up = (0.0, 0.0, 1.0)
    server.scene.add_point_cloud("/scans", data.points, data.colours, point_size=0.05, precision="float32")
    for j, (name, xyz) in enumerate(data.paths.items()):
        if len(xyz) >= 2:
            seg = np.stack([xyz[:-1], xyz[1:]], axis=1)
            server.scene.add_line_segments(f"/paths/{name}", seg, PATH_COLOURS[j % len(PATH_COLOURS)],
                                         thickness=3.0, thickness_units="screen")
    return server
