"""The Store: datasets and per-run artifacts under one root folder (path or fsspec URL),
written through the atomic writer and read back through the array checks."""

from __future__ import annotations

import json
import os
import re
import uuid

import numpy as np

from ..algorithms.trajectory import Trajectory
from ..dataset import FORMAT_VERSION, Dataset, GpsFixes, Imu, Manifest, ReferenceMap, Scans
from ..errors import DatasetError
from ..json_values import json_default
from .arrays import _load_checked, _read_header, _Spec
from .atomic import _OLD_PREFIX, _TMP_PREFIX, _atomic_folder, _FolderWriter, _writer_dead
from .fs import _filesystem

MANIFEST = "manifest.json"
ARTIFACTS = "artifacts"
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+@=-]{0,127}$")
_TRAJECTORY_PARTS = ("odometry", "odometry_gyro", "truth", "scan_odometry")


def validate_name(name: str, what: str = "dataset name") -> str:
    """A name that is safe as one path component: letters, digits and `_ . + @ = -`."""
    if not isinstance(name, str) or not _NAME_RE.match(name) or ".." in name:
        raise DatasetError(
            f"invalid {what} {name!r}: use 1-128 letters, digits and _ . + @ = - "
            "(no '/', no '..', not starting with '.' or '-')")
    return name


class Store:
    """Datasets under one root folder (path or fsspec URL, default: the settings' datasets_dir).

    durable: fsync every file and folder before the rename that publishes a write, so a
    power cut leaves the old or the new version (default on; REFPATH_STORE_FSYNC=0 turns
    it off for scratch stores, where it costs most of a small write's time).
    """

    def __init__(self, root=None, durable: bool | None = None):
        if root is None:
            from ..settings import get_settings

            root = get_settings().datasets_dir
        self.url = os.fspath(root)
        self.fs, self.root = _filesystem(root, durable)

    def __repr__(self) -> str:
        return f"Store({self.url!r})"

    # -- names and paths -------------------------------------------------------------

    def path(self, name: str) -> str:
        return self.fs.join(self.root, validate_name(name))

    def _file(self, name: str, rel: str) -> str:
        return self.fs.join(self.path(name), *rel.split("/"))

    def exists(self, name: str) -> bool:
        return self.fs.isfile(self._file(name, MANIFEST))

    def names(self) -> list[str]:
        """Folder names that hold a manifest (temporary and hidden folders excluded)."""
        out = []
        for n in self.fs.listdir(self.root):
            if n.startswith(".") or not _NAME_RE.match(n) or ".." in n:
                continue
            if self.fs.isfile(self.fs.join(self.root, n, MANIFEST)):
                out.append(n)
        return out

    # -- datasets ---------------------------------------------------------------------

    def write_dataset(self, ds: Dataset, overwrite: bool = False) -> str:
        """Validate `ds` and write it atomically as dataset `ds.manifest.name`; returns its path."""
        name = validate_name(ds.manifest.name)
        try:
            ds.validate()
        except DatasetError as e:
            raise DatasetError(f"dataset {name!r} not written: {e}") from None
        target = self.path(name)
        if not overwrite and self.fs.exists(target):
            raise DatasetError(f"{target}: dataset {name!r} already exists (use overwrite)")
        manifest = Manifest(**{**vars(ds.manifest), "sensors": ds.present_parts(), "format_version": FORMAT_VERSION})

        def fill(w: _FolderWriter) -> None:
            w.array("scan_timestamps.npy", np.asarray(ds.scan_timestamps, np.float64))
            if ds.scans is not None:
                s = ds.scans
                w.array("scans/offsets.npy", np.asarray(s.offsets, np.int64))
                w.array("scans/points.npy", np.asarray(s.points, np.float32))
                if s.classes is not None:
                    w.array("scans/classes.npy", np.asarray(s.classes, np.uint8))
                if s.intensity is not None:
                    w.array("scans/intensity.npy", np.asarray(s.intensity, np.float32))
            for part in _TRAJECTORY_PARTS:
                t: Trajectory | None = getattr(ds, part)
                if t is not None:
                    w.array(f"{part}/timestamps.npy", t.timestamps)
                    w.array(f"{part}/poses.npy", t.poses)
                    if t.indices is not None:
                        w.array(f"{part}/indices.npy", t.indices)
                    w.json(f"{part}/meta.json", {"name": t.name, "meta": t.meta}, f"{part}.meta")
            if ds.imu is not None:
                w.array("imu/timestamps.npy", np.asarray(ds.imu.timestamps, np.float64))
                w.array("imu/angular_velocity.npy", np.asarray(ds.imu.angular_velocity, np.float64))
            if ds.gps is not None:
                g = ds.gps
                w.array("gps/timestamps.npy", np.asarray(g.timestamps, np.float64))
                w.array("gps/xy.npy", np.asarray(g.xy, np.float64))
                w.array("gps/latlon.npy", np.asarray(g.latlon, np.float64))
                w.array("gps/altitude.npy", np.asarray(g.altitude, np.float64))
                w.array("gps/quality.npy", np.asarray(g.quality, np.int8))
                w.array("gps/hdop.npy", np.asarray(g.hdop, np.float64))
            if ds.map is not None:
                m = ds.map
                w.array("map/segments.npy", np.asarray(m.segments, np.float64))
                w.array("map/building_ids.npy", np.asarray(m.building_ids, np.int32))
                if m.building_heights is not None:
                    w.array("map/building_heights.npy", np.asarray(m.building_heights, np.float64))
            # the manifest last: a folder with a manifest is complete
            w.json(MANIFEST, manifest.to_json(), MANIFEST)

        return _atomic_folder(self.fs, target, fill, overwrite)

    def read_manifest(self, name: str) -> Manifest:
        return self._manifest_at(self.path(name), expect_name=name)

    def set_start_pose(self, name: str, pose, source: str) -> Manifest:
        """Record the dataset's known start pose (3 or 6 values, radians) in its manifest.

        The manifest is rewritten beside itself and renamed over the old one: readers see the
        old or the new file, never half of one. Returns the new manifest."""
        m = self.read_manifest(name)
        m.extra = {**m.extra, "start_pose": [float(v) for v in pose], "start_pose_source": source}
        m.start_pose()  # refuses a malformed pose before anything is written
        text = json.dumps(m.to_json(), indent=2, default=json_default, allow_nan=False) + "\n"
        final = self.fs.join(self.path(name), MANIFEST)
        tmp = self.fs.join(self.path(name), f"{_TMP_PREFIX}{MANIFEST}-{uuid.uuid4().hex[:12]}")
        with self.fs.open(tmp, "wb") as f:
            f.write(text.encode())
            self.fs.sync_file(f)
        self.fs.replace_file(tmp, final)
        self.fs.sync_dir(self.path(name))
        return m

    def _manifest_at(self, folder: str, expect_name: str | None = None) -> Manifest:
        p = self.fs.join(folder, MANIFEST)
        try:
            with self.fs.open(p, "rb") as f:
                d = json.loads(f.read().decode("utf-8"))
        except FileNotFoundError:
            if not self.fs.isdir(folder):
                raise DatasetError(f"{folder}: no such dataset in store {self.url}") from None
            raise DatasetError(f"{p}: missing file (not a dataset folder)") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{p}: bad JSON: {e}") from None
        if not isinstance(d, dict):
            raise DatasetError(f"{p}: expected a JSON object, got {type(d).__name__}")
        m = Manifest.from_json(d, source=p)
        if m.format_version > FORMAT_VERSION:
            raise DatasetError(f"{p}: format_version {m.format_version} is newer than this refpath "
                               f"supports ({FORMAT_VERSION})")
        if m.n_scans < 0:
            raise DatasetError(f"{p}: n_scans {m.n_scans} is negative")
        if len(m.offset) != 2 or not all(np.isfinite(m.offset)):
            raise DatasetError(f"{p}: offset must be two finite numbers (easting, northing), got {list(m.offset)}")
        unknown = set(m.sensors) - set(Dataset.PARTS)
        if unknown:
            raise DatasetError(f"{p}: unknown sensors {sorted(unknown)}; known: {list(Dataset.PARTS)}")
        if expect_name is not None:
            m.name = expect_name  # the folder name is the dataset's name (a copied folder keeps working)
        return m

    def read_dataset(self, name: str, parts=None, mmap: bool = True) -> Dataset:
        """Load dataset `name`. `parts`: names from Dataset.PARTS to load (default all);
        parts not asked for or absent are None. Points, classes and intensity are
        memory-mapped (read-only) when `mmap` and the store is local."""
        folder = self.path(name)
        m = self.read_manifest(name)
        wanted = _parse_parts(parts)
        have = set(m.sensors)
        n = m.n_scans
        f = lambda rel: self.fs.join(folder, *rel.split("/"))
        load = lambda rel, dtype, shape, **kw: _load_checked(
            self.fs, f(rel), _Spec(rel, np.dtype(dtype), shape, **kw), mmap)
        opt = lambda rel: self.fs.isfile(f(rel))

        ds = Dataset(manifest=m, scan_timestamps=load("scan_timestamps.npy", np.float64, (n,)))
        if n > 1 and np.any(np.diff(ds.scan_timestamps) < 0):
            raise DatasetError(f"{f('scan_timestamps.npy')}: not sorted in time")

        if "scans" in wanted and "scans" in have:
            offsets = load("scans/offsets.npy", np.int64, (n + 1,))
            if len(offsets) and (offsets[0] != 0 or np.any(np.diff(offsets) < 0)):
                raise DatasetError(f"{f('scans/offsets.npy')}: must start at 0 and never decrease")
            total = int(offsets[-1]) if len(offsets) else 0
            pts = load("scans/points.npy", np.float32, (total, 3), mmap=True)
            classes = load("scans/classes.npy", np.uint8, (total,), mmap=True) if opt("scans/classes.npy") else None
            inten = load("scans/intensity.npy", np.float32, (total,), mmap=True) \
                if opt("scans/intensity.npy") else None
            ds.scans = Scans(pts, offsets, classes, inten)
        for part in _TRAJECTORY_PARTS:
            if part in wanted and part in have:
                ts = load(f"{part}/timestamps.npy", np.float64, (n,) if part in ("truth", "scan_odometry") else (None,))
                k = len(ts)
                poses = load(f"{part}/poses.npy", np.float64, (k, 6))
                idx = load(f"{part}/indices.npy", np.int64, (k,)) if opt(f"{part}/indices.npy") else None
                meta = self._json(f(f"{part}/meta.json")) if opt(f"{part}/meta.json") else {}
                ds_t = Trajectory(ts, poses, idx, name=str(meta.get("name", part)), meta=dict(meta.get("meta", {})))
                setattr(ds, part, ds_t)
        if "imu" in wanted and "imu" in have:
            ts = load("imu/timestamps.npy", np.float64, (None,))
            ds.imu = Imu(ts, load("imu/angular_velocity.npy", np.float64, (len(ts), 3)))
        if "gps" in wanted and "gps" in have:
            ts = load("gps/timestamps.npy", np.float64, (None,))
            k = len(ts)
            ds.gps = GpsFixes(  # NaN marks "no fix" in the position columns
                ts, load("gps/xy.npy", np.float64, (k, 2), finite=False),
                load("gps/latlon.npy", np.float64, (k, 2), finite=False),
                load("gps/altitude.npy", np.float64, (k,), finite=False),
                load("gps/quality.npy", np.int8, (k,)),
                load("gps/hdop.npy", np.float64, (k,), finite=False))
        if "map" in wanted and "map" in have:
            seg = load("map/segments.npy", np.float64, (None, 4))
            ids = load("map/building_ids.npy", np.int32, (len(seg),))
            heights = load("map/building_heights.npy", np.float64, (None,), finite=False) \
                if opt("map/building_heights.npy") else None
            ds.map = ReferenceMap(seg, ids, heights)
        try:
            ds.validate()  # cross-part consistency, the same rules as on write
        except DatasetError as e:
            raise DatasetError(f"{folder}: {e}") from None
        return ds

    def _json(self, path: str):
        try:
            with self.fs.open(path, "rb") as fh:
                return json.loads(fh.read().decode("utf-8"))
        except FileNotFoundError:
            raise DatasetError(f"{path}: missing file") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{path}: bad JSON: {e}") from None

    def list_entries(self) -> list[tuple[str, Manifest | DatasetError]]:
        """Every dataset folder with its manifest, or the error that stops reading it."""
        out = []
        for n in self.names():
            try:
                out.append((n, self.read_manifest(n)))
            except DatasetError as e:
                out.append((n, e))
        return out

    def list_datasets(self) -> list[Manifest]:
        """Manifests of the readable datasets, sorted by name (broken ones: see list_entries)."""
        return [m for _, m in self.list_entries() if isinstance(m, Manifest)]

    def describe(self, name: str) -> dict:
        """The manifest plus the path and, per array file, its shape and dtype (headers only)."""
        m = self.read_manifest(name)
        folder = self.path(name)
        arrays = {}
        size = 0
        for rel in self._array_files(folder):
            p = self.fs.join(folder, *rel.split("/"))
            h = _read_header(self.fs, p)
            arrays[rel[:-4]] = {"shape": list(h.shape), "dtype": str(h.dtype)}
            size += self.fs.size(p)
        n_points = arrays.get("scans/points", {}).get("shape", [0])[0]
        n_segments = arrays.get("map/segments", {}).get("shape", [0])[0]
        return {**m.to_json(), "path": folder, "n_points": int(n_points), "n_segments": int(n_segments),
                "arrays": arrays, "bytes": int(size),
                "artifacts": [{"kind": a["kind"], "run_id": a["run_id"]} for a in self.list_artifacts(name)]}

    def _array_files(self, folder: str) -> list[str]:
        out = []
        for e in self.fs.listdir(folder):
            if e.endswith(".npy"):
                out.append(e)
            elif e not in (ARTIFACTS,) and self.fs.isdir(self.fs.join(folder, e)):
                out += [f"{e}/{x}" for x in self.fs.listdir(self.fs.join(folder, e)) if x.endswith(".npy")]
        return out

    def delete(self, name: str) -> None:
        """Remove dataset `name` (and its artifacts): renamed away first, so it vanishes at once."""
        target = self.path(name)
        if not self.fs.exists(target):
            raise DatasetError(f"{target}: no such dataset in store {self.url}")
        old = self.fs.join(self.root, f"{_OLD_PREFIX}{name}-{uuid.uuid4().hex[:12]}")
        self.fs.rename(target, old)
        self.fs.rmtree(old)

    def cleanup(self, dead_writers_only: bool = False) -> list[str]:
        """Remove leftovers of interrupted writes (hidden .tmp-/.old- folders of datasets and
        artifacts); returns their paths relative to the root. Only when no write is running,
        or with `dead_writers_only`: then only those of processes of this host that died."""
        gone = []

        def sweep(folder: str, rel: str) -> None:
            for n in self.fs.listdir(folder):
                if n.startswith((_TMP_PREFIX, _OLD_PREFIX)) and (not dead_writers_only or _writer_dead(n)):
                    self.fs.rmtree(self.fs.join(folder, n))
                    gone.append(f"{rel}{n}")

        sweep(self.root, "")
        for name in self.names():
            base = self.fs.join(self.path(name), ARTIFACTS)
            for kind in self.fs.listdir(base):
                sweep(self.fs.join(base, kind), f"{name}/{ARTIFACTS}/{kind}/")
        return gone

    # -- artifacts --------------------------------------------------------------------

    def artifact_path(self, dataset: str, kind: str, run_id: str) -> str:
        return self.fs.join(self.path(dataset), ARTIFACTS, validate_name(kind, "artifact kind"),
                            validate_name(str(run_id), "run id"))

    def write_artifact(self, dataset: str, kind: str, run_id: str, arrays: dict[str, np.ndarray],
                       meta: dict | None = None, overwrite: bool = False) -> str:
        """Write the arrays (each `<key>.npy`) and meta.json of one run, atomically; returns the folder."""
        if not self.exists(dataset):
            raise DatasetError(f"{self.path(dataset)}: no such dataset in store {self.url}")
        target = self.artifact_path(dataset, kind, run_id)
        if not overwrite and self.fs.exists(target):
            raise DatasetError(f"{target}: artifact already exists (use overwrite)")
        checked = {}
        for key, a in arrays.items():
            validate_name(key, "artifact array name")
            a = np.asarray(a)
            if a.dtype.kind not in "biufc":
                raise DatasetError(f"{target}: array {key!r} has dtype {a.dtype}; only numeric arrays are stored")
            checked[key] = a

        def fill(w: _FolderWriter) -> None:
            for key, a in checked.items():
                w.array(f"{key}.npy", a)
            w.json("meta.json", {"kind": kind, "run_id": str(run_id), "dataset": dataset, "meta": meta or {}},
                   f"{target}/meta.json")

        return _atomic_folder(self.fs, target, fill, overwrite)

    def read_artifact(self, dataset: str, kind: str, run_id: str, mmap: bool = True,
                      keys=None) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays by name, meta) of one run; `keys` limits which arrays are loaded."""
        folder = self.artifact_path(dataset, kind, run_id)
        meta_path = self.fs.join(folder, "meta.json")
        if not self.fs.isfile(meta_path):
            raise DatasetError(f"{folder}: no such artifact (dataset {dataset!r}, kind {kind!r}, run {run_id!r})")
        doc = self._json(meta_path)
        if not isinstance(doc, dict) or not isinstance(doc.get("meta", {}), dict):
            raise DatasetError(f"{meta_path}: expected a JSON object with a 'meta' object")
        names = [e[:-4] for e in self.fs.listdir(folder) if e.endswith(".npy")]
        if keys is not None:
            missing = set(keys) - set(names)
            if missing:
                raise DatasetError(f"{folder}: no array(s) {sorted(missing)}; has {names}")
            names = [k for k in names if k in set(keys)]
        arrays = {}
        for k in names:
            p = self.fs.join(folder, f"{k}.npy")
            h = _read_header(self.fs, p)
            arrays[k] = _load_checked(self.fs, p, _Spec(f"{k}.npy", h.dtype, h.shape, finite=False, mmap=True),
                                      mmap)
        return arrays, doc.get("meta", {})

    def list_artifacts(self, dataset: str, kind: str | None = None) -> list[dict]:
        """[{kind, run_id, path, arrays, meta}] of a dataset's runs, sorted by kind then run id."""
        base = self.fs.join(self.path(dataset), ARTIFACTS)
        kinds = [validate_name(kind, "artifact kind")] if kind is not None else self.fs.listdir(base)
        out = []
        for k in kinds:
            if k.startswith("."):
                continue
            for r in self.fs.listdir(self.fs.join(base, k)):
                folder = self.fs.join(base, k, r)
                meta_path = self.fs.join(folder, "meta.json")
                if r.startswith(".") or not self.fs.isfile(meta_path):
                    continue  # temporary folder of a write in progress
                try:
                    meta = self._json(meta_path).get("meta", {})
                except (DatasetError, AttributeError):
                    meta = None
                out.append({"kind": k, "run_id": r, "path": folder, "meta": meta,
                            "arrays": [e[:-4] for e in self.fs.listdir(folder) if e.endswith(".npy")]})
        return out

    def delete_artifact(self, dataset: str, kind: str, run_id: str) -> None:
        folder = self.artifact_path(dataset, kind, run_id)
        if not self.fs.exists(folder):
            raise DatasetError(f"{folder}: no such artifact")
        old = self.fs.join(self.fs.parent(folder), f"{_OLD_PREFIX}{run_id}-{uuid.uuid4().hex[:12]}")
        self.fs.rename(folder, old)
        self.fs.rmtree(old)


def _parse_parts(parts) -> set[str]:
    if parts is None:
        return set(Dataset.PARTS)
    if isinstance(parts, str):
        parts = [parts]
    parts = set(parts)
    unknown = parts - set(Dataset.PARTS)
    if unknown:
        raise DatasetError(f"unknown dataset part(s) {sorted(unknown)}; known: {list(Dataset.PARTS)}")
    return parts


def open_store() -> Store:
    """The store of the settings (REFPATH_DATA_DIR/datasets)."""
    return Store()


def is_dataset_dir(path) -> bool:
    """True if `path` (folder or fsspec URL) holds a dataset manifest."""
    try:
        fs, p = _filesystem(path)
        return fs.isfile(fs.join(p, MANIFEST))
    except (OSError, ValueError, ImportError):
        return False


def resolve_dataset(arg, store: Store | None = None) -> tuple[Store, str]:
    """A CLI dataset argument -> (store, name): a path/URL of a dataset folder, or a store name."""
    s = os.fspath(arg)
    looks_like_path = "/" in s or os.sep in s or "://" in s or s in (".", "..")
    if looks_like_path or (os.path.isdir(s) and is_dataset_dir(s)):
        if not is_dataset_dir(s):
            raise DatasetError(f"{s}: not a dataset folder (no {MANIFEST})")
        fs, p = _filesystem(s)
        parent, name = fs.parent(p), fs.basename(p)
        if "://" in s and not fs.local:
            parent = s.rstrip("/").rsplit("/", 1)[0]
        validate_name(name, f"dataset folder name (of {s})")
        return Store(parent), name
    store = store or open_store()
    validate_name(s)
    if not store.exists(s):
        known = store.names()
        hint = f"; known: {', '.join(known[:20])}" if known else " (the store is empty)"
        raise DatasetError(f"no dataset {s!r} in store {store.url}{hint}")
    return store, s

