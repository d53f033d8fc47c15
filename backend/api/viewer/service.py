"""3D viewers owned by the API process: one viser server per (user, trajectory, scan
range), bound to 127.0.0.1 on a free port, reached only through the session-gated proxy
in router.py, and stopped when nobody has used it for `idle_s` seconds."""

from __future__ import annotations

import logging
import secrets
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy.orm import Session

from ...db.models import DatasetRow, TrajectoryRow, User
from ...viewer3d import LOOPBACK, SceneData, scene_data, show
from ..artifacts import missing_as_404
from ..datasets import service as datasets
from ..errors import bad_request

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViewerKey:
    user_id: int
    trajectory_id: int
    first: int
    last: int
    extra: tuple[int, ...] = ()


@dataclass
class Viewer:
    id: str
    key: ViewerKey
    dataset: str
    port: int
    n_points: int
    server: object  # viser.ViserServer
    created: float = field(default_factory=time.monotonic)
    last_seen: float = field(default_factory=time.monotonic)
    connections: int = 0  # open websockets: a viewer in use is never idle

    def touch(self) -> None:
        self.last_seen = time.monotonic()

    def idle_for(self, now: float) -> float:
        return 0.0 if self.connections else now - self.last_seen


class ViewerRegistry:
    """The running viewers. Thread-safe: requests arrive on the thread pool and the
    event loop, the reaper runs on its own thread."""

    def __init__(self, idle_s: float = 600.0, max_per_user: int = 2, max_total: int = 6,
                 max_points: int = 1_500_000):
        self.idle_s, self.max_per_user, self.max_total, self.max_points = idle_s, max_per_user, max_total, max_points
        self._viewers: dict[str, Viewer] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reaper: threading.Thread | None = None

    # --- lookup ---------------------------------------------------------------------
    def get(self, viewer_id: str) -> Viewer | None:
        with self._lock:
            return self._viewers.get(viewer_id)

    def of_user(self, user_id: int) -> list[Viewer]:
        with self._lock:
            return [v for v in self._viewers.values() if v.key.user_id == user_id]

    def find(self, key: ViewerKey) -> Viewer | None:
        with self._lock:
            return next((v for v in self._viewers.values() if v.key == key), None)

    # --- life cycle -----------------------------------------------------------------
    def start(self, key: ViewerKey, dataset: str, data: SceneData) -> Viewer:
        """A new viser server showing `data`; the user's oldest viewers (and, over the
        global cap, the least recently used) are stopped to make room."""
        server = show(data, port=0, host=LOOPBACK, verbose=False)
        v = Viewer(secrets.token_urlsafe(12), key, dataset, server.get_port(), len(data.points), server)
        with self._lock:
            self._viewers[v.id] = v
            mine = sorted((x for x in self._viewers.values() if x.key.user_id == key.user_id), key=lambda x: x.created)
            evict = mine[:-self.max_per_user] if len(mine) > self.max_per_user else []
            rest = sorted((x for x in self._viewers.values() if x not in evict and x is not v), key=lambda x: x.last_seen)
            over = len(self._viewers) - len(evict) - self.max_total
            evict += rest[:max(0, over)]
        for x in evict:
            self.stop(x.id)
        self._ensure_reaper()
        log.info("viewer %s for user %s on %s:%d (%d points)", v.id, key.user_id, LOOPBACK, v.port, v.n_points)
        return v

    def stop(self, viewer_id: str) -> bool:
        with self._lock:
            v = self._viewers.pop(viewer_id, None)
        if v is None:
            return False
        try:
            v.server.stop()
        except Exception:  # a server that died on its own is stopped already
            log.exception("stopping viewer %s", viewer_id)
        return True

    def reap(self, now: float | None = None) -> list[str]:
        """Stop viewers idle for longer than idle_s; their ids."""
        now = time.monotonic() if now is None else now
        with self._lock:
            idle = [v.id for v in self._viewers.values() if v.idle_for(now) > self.idle_s]
        for vid in idle:
            self.stop(vid)
        return idle

    def stop_all(self) -> None:
        self._stop.set()
        with self._lock:
            ids = list(self._viewers)
        for vid in ids:
            self.stop(vid)

    def _ensure_reaper(self) -> None:
        with self._lock:
            if self._reaper is not None and self._reaper.is_alive():
                return
            self._stop.clear()
            self._reaper = threading.Thread(target=self._reap_loop, name="viewer3d-reaper", daemon=True)
            self._reaper.start()

    def _reap_loop(self) -> None:
        while not self._stop.wait(max(0.2, min(30.0, self.idle_s / 3))):
            self.reap()
            with self._lock:
                if not self._viewers:
                    self._reaper = None
                    return


def per_scan_poses(poses: np.ndarray, indices: np.ndarray | None, n_scans: int) -> np.ndarray:
    """(n_scans, 6) poses by 0-based scan index, NaN where the run has none (runs over a
    subset of the scans carry their scan indices)."""
    poses = np.asarray(poses, dtype=np.float64)
    if indices is None:
        if len(poses) > n_scans:
            raise ValueError(f"the trajectory has {len(poses)} poses for {n_scans} scans and no scan indices")
        out = np.full((n_scans, poses.shape[1]), np.nan)
        out[:len(poses)] = poses
        return out
    idx = np.asarray(indices, dtype=np.int64)
    ok = (idx >= 0) & (idx < n_scans)
    out = np.full((n_scans, poses.shape[1]), np.nan)
    out[idx[ok]] = poses[ok]
    return out


def points_per_scan(registry: ViewerRegistry, first: int, last: int, default: int = 8000) -> int:
    """Subsample long ranges so one viewer stays under the registry's point budget."""
    return max(500, min(default, registry.max_points // (last - first + 1)))


def registry(app) -> ViewerRegistry:
    """The app's running viewers (`app.state.viewers`, made on first use; app.py stops them)."""
    reg = getattr(app.state, "viewers", None)
    if reg is None:
        reg = app.state.viewers = ViewerRegistry()
    return reg


MAX_SCANS = 400  # one viewer's range; longer ranges make the browser crawl


def _poses(store, ds: DatasetRow, traj: TrajectoryRow) -> np.ndarray:
    from ...jobs.results import load_trajectory

    with missing_as_404(f"poses of trajectory {traj.id}", ValueError, KeyError):
        t = load_trajectory(store, ds.name, traj)
    idx = t.indices if t.indices is not None and len(t.indices) == len(t.poses) else None
    return per_scan_poses(t.poses, idx, ds.n_scans)


def open_viewer(db: Session, store, reg: ViewerRegistry, user: User, trajectory_id: int, first: int, last: int,
                extra_trajectory_ids: list[int]) -> tuple[Viewer, bool]:
    """(the viewer of scans first..last at the trajectory's poses, whether it was running
    already): the same user asking for the same view gets the running one back."""
    traj, ds = datasets.get_trajectory(db, user, trajectory_id)
    if not first <= last <= ds.n_scans:
        raise bad_request(f"first, last: scan range [{first}, {last}] outside 1..{ds.n_scans}", "last")
    if last - first + 1 > MAX_SCANS:
        raise bad_request(f"first, last: at most {MAX_SCANS} scans per 3D view (asked for {last - first + 1})", "last")
    key = ViewerKey(user.id, traj.id, first, last, tuple(sorted(set(extra_trajectory_ids))))
    running = reg.find(key)
    if running is not None:
        running.touch()
        return running, True
    poses = _poses(store, ds, traj)
    paths = {f"{traj.method or traj.kind} #{traj.id}": poses}
    for tid in key.extra:
        if tid == traj.id:
            continue
        other, other_ds = datasets.get_trajectory(db, user, tid)
        if other_ds.id != ds.id:
            raise bad_request(f"extra_trajectory_ids: trajectory {tid} belongs to another dataset", "extra_trajectory_ids")
        paths[f"{other.method or other.kind} #{other.id}"] = _poses(store, ds, other)
    try:
        with missing_as_404(f"scans of dataset {ds.name!r}"):
            scans = store.read_dataset(ds.name, parts=["scans"])
            data = scene_data(scans, poses, first, last, paths,
                              max_points_per_scan=points_per_scan(reg, first, last))
    except ValueError as e:
        raise bad_request(f"first: {e}", "first") from None
    return reg.start(key, ds.name, data), False
