"""Datasets, their trajectories, and binary arrays for the UI (map, odometry, truth,
scan points, trajectory poses)."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request

from ...algorithms.ranges import scan_index
from ...errors import DatasetError
from ...jobs.results import DATASET_PARTS
from ..binary import BINARY_RESPONSE, array_response
from ..deps import Admin, CurrentUser, Db
from ..errors import bad_request, not_found
from . import service
from .schemas import DatasetOut, DatasetPatch, SyncOut, TrajectoryArraysOut, TrajectoryOut

router = APIRouter(prefix="/api", tags=["datasets"])


@router.get("/datasets", response_model=list[DatasetOut])
def list_datasets(user: CurrentUser, db: Db):
    import sqlalchemy as sa

    from ...db.models import DatasetRow

    return [service.dataset_out(user, ds) for ds in db.scalars(sa.select(DatasetRow).order_by(DatasetRow.name))]


@router.post("/datasets/sync", response_model=SyncOut)
def sync(request: Request, _: Admin, db: Db):
    """Register datasets that appeared in the store (e.g. written by `refpath import`)."""
    return service.sync_datasets(db, request.app.state.store)


@router.get("/datasets/{name}", response_model=DatasetOut)
def get_dataset(name: str, user: CurrentUser, db: Db):
    return service.dataset_out(user, service.get_dataset(db, name))


@router.patch("/datasets/{name}", response_model=DatasetOut)
def patch_dataset(name: str, body: DatasetPatch, _: Admin, db: Db):
    ds = service.get_dataset(db, name)
    if body.hidden is not None:
        ds.hidden = body.hidden
    db.commit()
    return ds


@router.get("/datasets/{name}/trajectories", response_model=list[TrajectoryOut])
def list_trajectories(name: str, user: CurrentUser, db: Db):
    """Trajectories of the dataset the caller may see (hidden datasets: no reference for submitters)."""
    return service.visible_trajectories(db, user, service.get_dataset(db, name))


def _part(request: Request, name: str, part: str):
    try:
        ds = request.app.state.store.read_dataset(name, parts=[part])
    except DatasetError as e:
        raise not_found(f"dataset {name!r} in the store ({e})") from None
    value = getattr(ds, part)
    if value is None:
        raise not_found(f"{part} of dataset {name!r}")
    return value


@router.get("/datasets/{name}/map.bin", responses=BINARY_RESPONSE)
def map_segments(name: str, request: Request, user: CurrentUser, db: Db):
    """Reference map segments (S, 4): x1 y1 x2 y2 in the map frame, float32."""
    service.get_dataset(db, name)
    return array_response(request, _part(request, name, "map").segments)


@router.get("/datasets/{name}/{stream}.bin", responses=BINARY_RESPONSE)
def stream_poses(name: str, stream: str, request: Request, user: CurrentUser, db: Db):
    """Poses (K, 7) of odometry, odometry_gyro or truth: t x y z roll pitch yaw, float64."""
    if stream not in ("odometry", "odometry_gyro", "truth"):
        raise not_found(f"array {stream!r}")
    ds = service.get_dataset(db, name)
    service.check_secret_part(user, ds, stream)
    t = _part(request, name, stream)
    return array_response(request, np.column_stack([t.timestamps, t.poses]), "float64")


@router.get("/datasets/{name}/scans/{number}.bin", responses=BINARY_RESPONSE)
def scan_points(name: str, number: int, request: Request, user: CurrentUser, db: Db):
    """Points (N, 3) of scan `number` (1-based), robot frame, float32."""
    ds = service.get_dataset(db, name)
    if not 1 <= number <= ds.n_scans:
        raise bad_request(f"scan number {number} outside 1..{ds.n_scans}", "number")
    scans = _part(request, name, "scans")
    i = scan_index(number)
    return array_response(request, scans.points[scans.offsets[i]:scans.offsets[i + 1]])


@router.get("/trajectories/{traj_id}", response_model=TrajectoryOut)
def get_trajectory(traj_id: int, user: CurrentUser, db: Db):
    return service.get_trajectory(db, user, traj_id)[0]


def _trajectory_arrays(request: Request, t, ds, traj_id: int) -> dict[str, np.ndarray]:
    """The arrays behind a trajectory row: its run's artifact (`<kind>/<run_id>`), or for a
    stream of the dataset itself (`dataset:truth`, listed beside the runs) that stream's
    poses, timestamps and indices."""
    store = request.app.state.store
    path = t.artifact_path or ""
    if path.startswith("dataset:"):
        part = path.split(":", 1)[1]
        if part not in DATASET_PARTS:
            raise not_found(f"trajectory {traj_id}: {path!r} names no stream of a dataset "
                            f"(known: {', '.join(DATASET_PARTS)})")
        try:
            tr = getattr(store.read_dataset(ds.name, parts=[part]), part)
        except DatasetError as e:
            raise not_found(f"{part} of dataset {ds.name!r} for trajectory {traj_id} ({e})") from None
        if tr is None:
            raise not_found(f"trajectory {traj_id}: dataset {ds.name!r} in the store has no {part}")
        out = {"poses": tr.poses, "timestamps": tr.timestamps}
        if tr.indices is not None:
            out["indices"] = tr.indices
        return out
    kind, sep, run_id = path.partition("/")
    if not sep:
        raise not_found(f"trajectory {traj_id} has no stored arrays (its row names no artifact: {path!r})")
    try:
        arrays, _meta = store.read_artifact(ds.name, kind, run_id)
    except DatasetError as e:
        raise not_found(f"arrays of trajectory {traj_id} ({e})") from None
    return arrays


@router.get("/trajectories/{traj_id}/poses.bin", responses=BINARY_RESPONSE)
def trajectory_poses(traj_id: int, request: Request, user: CurrentUser, db: Db):
    """Poses (N, 7): t x y z roll pitch yaw, float64 (t = NaN where the run has no timestamps)."""
    t, ds = service.get_trajectory(db, user, traj_id)
    arrays = _trajectory_arrays(request, t, ds, traj_id)
    if "poses" not in arrays:
        raise not_found(f"poses of trajectory {traj_id} (its run has {', '.join(sorted(arrays))})")
    poses = np.asarray(arrays["poses"], dtype=np.float64)
    ts = np.asarray(arrays["timestamps"], dtype=np.float64) if "timestamps" in arrays else np.full(len(poses), np.nan)
    return array_response(request, np.column_stack([ts, poses]), "float64")


@router.get("/trajectories/{traj_id}/arrays", response_model=TrajectoryArraysOut)
def trajectory_array_names(traj_id: int, request: Request, user: CurrentUser, db: Db):
    """Names of the arrays behind a trajectory, each served at `arrays/{name}.bin`."""
    t, ds = service.get_trajectory(db, user, traj_id)
    return {"trajectory_id": traj_id, "arrays": sorted(_trajectory_arrays(request, t, ds, traj_id))}


# --- run artifacts (MCL particles, virtual scans, signals, SLAM histories, ...) ------------

# On a hidden dataset these kinds reveal the reference; only admins and supervisors see them.
SECRET_ARTIFACT_KINDS = {"mcl", "map-icp", "reference", "supervision", "scores", "truth"}


def _artifact_allowed(user, ds, kind: str, meta: dict | None) -> bool:
    from ..deps import sees_hidden

    if sees_hidden(user):
        return True
    if kind == "submission":
        return (meta or {}).get("user_id") == user.id
    if kind == "scores":
        return False  # anyone's per-scan errors: /api/scores/{id}/errors.bin checks whose they are
    return not (ds.hidden and kind in SECRET_ARTIFACT_KINDS)


@router.get("/datasets/{name}/artifacts")
def list_artifacts(name: str, request: Request, user: CurrentUser, db: Db, kind: str | None = None):
    """Stored runs of the dataset: [{kind, run_id, arrays}] (those the caller may see)."""
    ds = service.get_dataset(db, name)
    try:
        arts = request.app.state.store.list_artifacts(name, kind)
    except (DatasetError, FileNotFoundError):
        arts = []
    return [{"kind": a["kind"], "run_id": a["run_id"], "arrays": sorted(a["arrays"])}
            for a in arts if _artifact_allowed(user, ds, a["kind"], a.get("meta"))]


@router.get("/datasets/{name}/artifacts/{kind}/{run_id}/{array}.bin", responses=BINARY_RESPONSE)
def artifact_array(name: str, kind: str, run_id: str, array: str, request: Request, user: CurrentUser, db: Db,
                   scan: int | None = None, dtype: str | None = None):
    """One array of a run, raw. `scan` (1-based) cuts the rows of that scan out of a
    concatenated array that has an `<name>_offsets` / `<singular>_offsets` partner
    (virtual_scans, particles); `dtype=float32` halves float64 arrays for the UI."""
    ds = service.get_dataset(db, name)
    store = request.app.state.store
    try:
        arrays, meta = store.read_artifact(name, kind, run_id)
    except DatasetError as e:
        raise not_found(f"artifact {kind}/{run_id} ({e})") from None
    if not _artifact_allowed(user, ds, kind, meta):
        raise not_found(f"artifact {kind}/{run_id}")
    if array not in arrays:
        raise not_found(f"array {array!r} of {kind}/{run_id} (has {', '.join(sorted(arrays))})")
    a = np.asarray(arrays[array])
    if scan is not None:
        offsets = next((arrays[k] for k in (f"{array}_offsets", f"{array.rstrip('s')}_offsets",
                                            f"{array.removesuffix('s')}_offsets") if k in arrays),
                       None)
        if offsets is None:
            if not 1 <= scan <= len(a):
                raise bad_request(f"scan {scan} outside 1..{len(a)}", "scan")
            a = a[scan_index(scan)]
        else:
            offsets = np.asarray(offsets)
            if not 1 <= scan <= len(offsets) - 1:
                raise bad_request(f"scan {scan} outside 1..{len(offsets) - 1}", "scan")
            i = scan_index(scan)
            a = a[int(offsets[i]):int(offsets[i + 1])]
    if dtype not in (None, "float32"):
        raise bad_request("dtype: only float32", "dtype")
    out_dtype = np.float32 if dtype == "float32" and a.dtype.kind == "f" else a.dtype
    if a.dtype == np.bool_:
        out_dtype = np.uint8
    return array_response(request, a, out_dtype)


# Names the UI asks for -> names in the MCL artifact (signals are stored as signal_<name>).
ARRAY_ALIASES = {"virtual_points": "virtual_scans", "virtual_offsets": "virtual_scan_offsets"}


@router.get("/trajectories/{traj_id}/arrays/{array}.bin", responses=BINARY_RESPONSE)
def trajectory_array(traj_id: int, array: str, request: Request, user: CurrentUser, db: Db,
                     dtype: str | None = None):
    """Any array of the run behind a trajectory (MCL: landmarks, ess, n_modes, covariances,
    particles, weights, particle_offsets, virtual_points, virtual_offsets, the signals ...)."""
    t, ds = service.get_trajectory(db, user, traj_id)
    arrays = _trajectory_arrays(request, t, ds, traj_id)
    key = next((k for k in (array, ARRAY_ALIASES.get(array, ""), f"signal_{array}") if k in arrays), None)
    if key is None:
        raise not_found(f"array {array!r} of trajectory {traj_id} (has {', '.join(sorted(arrays))})")
    if dtype not in (None, "float32"):
        raise bad_request("dtype: only float32", "dtype")
    a = np.asarray(arrays[key])
    out = np.float32 if dtype == "float32" and a.dtype.kind == "f" else (np.uint8 if a.dtype == np.bool_ else a.dtype)
    return array_response(request, a, out)
