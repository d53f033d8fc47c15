"""The dataset store: bit-exact round trips, mmap slicing, validation naming the file,
atomic writes, artifacts, fsspec URLs, names and resolve_dataset."""

from __future__ import annotations

import json
import os
import uuid

import numpy as np
import pytest

from backend.algorithms.trajectory import Trajectory
from backend.dataset import Dataset, GpsFixes, Imu, Manifest, ReferenceMap, Scans
from backend.errors import DatasetError
from backend.store import Store, is_dataset_dir, open_store, resolve_dataset, validate_name


def make_dataset(name="campus", n=6, seed=0, parts=Dataset.PARTS) -> Dataset:
    rng = np.random.default_rng(seed)
    clouds = [rng.normal(scale=20, size=(int(rng.integers(0, 300)), 3)).astype(np.float32) for _ in range(n)]
    classes = [rng.integers(0, 4, len(c)).astype(np.uint8) for c in clouds]
    inten = [rng.random(len(c)).astype(np.float32) for c in clouds]
    t = np.sort(rng.random(n)) * 100
    k = 40
    gps_xy = rng.normal(size=(k, 2))
    gps_xy[3] = np.nan  # no fix
    ds = Dataset(
        manifest=Manifest(name=name, n_scans=n, provenance={"source": "unit test", "seed": seed}, simulated=True,
                          extra={"note": "ü"}),
        scan_timestamps=t,
        scans=Scans.from_list(clouds, classes, inten) if n else Scans.from_list(clouds),
        odometry=Trajectory(np.linspace(0, 100, k), rng.normal(size=(k, 6)), name="odo", meta={"rate_hz": 10}),
        odometry_gyro=Trajectory(np.linspace(0, 100, k), rng.normal(size=(k, 6))),
        imu=Imu(np.linspace(0, 100, 2 * k), rng.normal(size=(2 * k, 3))),
        gps=GpsFixes(np.linspace(0, 100, k), gps_xy, rng.normal(size=(k, 2)), rng.normal(size=k),
                     rng.integers(0, 3, k).astype(np.int8), rng.random(k)),
        map=ReferenceMap(rng.normal(size=(12, 4)), rng.integers(0, 3, 12).astype(np.int32),
                         np.array([10.0, np.nan, 14.5])),
        truth=Trajectory(t, rng.normal(size=(n, 6)), indices=np.arange(n)),
        scan_odometry=Trajectory(t[perm := rng.permutation(n)], rng.normal(size=(n, 6)), indices=perm),
    )
    for p in Dataset.PARTS:
        if p not in parts:
            setattr(ds, p, None)
    return ds


def assert_same(a: Dataset, b: Dataset) -> None:
    """Bit-exact equality of every part (NaN equal to NaN)."""
    assert a.present_parts() == b.present_parts()
    assert b.manifest.sensors == a.present_parts()
    for f in ("name", "n_scans", "crs", "offset", "provenance", "simulated", "scan_kind", "extra"):
        assert getattr(a.manifest, f) == getattr(b.manifest, f), f

    def eq(x, y, what):
        if x is None or y is None:
            assert x is None and y is None, what
            return
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.tobytes() == y.tobytes(), what

    eq(a.scan_timestamps, b.scan_timestamps, "scan_timestamps")
    if a.scans is not None:
        for f in ("points", "offsets", "classes", "intensity"):
            eq(getattr(a.scans, f), getattr(b.scans, f), f"scans.{f}")
        assert b.scans.points.dtype == np.float32 and b.scans.classes.dtype == np.uint8
    for p in ("odometry", "odometry_gyro", "truth", "scan_odometry"):
        ta, tb = getattr(a, p), getattr(b, p)
        if ta is not None:
            eq(ta.timestamps, tb.timestamps, p)
            eq(ta.poses, tb.poses, p)
            eq(ta.indices, tb.indices, p)
            assert (ta.name, ta.meta) == (tb.name, tb.meta)
    if a.imu is not None:
        eq(a.imu.timestamps, b.imu.timestamps, "imu.t")
        eq(a.imu.angular_velocity, b.imu.angular_velocity, "imu.w")
    if a.gps is not None:
        for f in ("timestamps", "xy", "latlon", "altitude", "quality", "hdop"):
            eq(getattr(a.gps, f), getattr(b.gps, f), f"gps.{f}")
        assert b.gps.quality.dtype == np.int8
    if a.map is not None:
        for f in ("segments", "building_ids", "building_heights"):
            eq(getattr(a.map, f), getattr(b.map, f), f"map.{f}")


@pytest.fixture
def store(tmp_path) -> Store:
    # fsync off: it is most of a small write's time on a busy disk; test_durable_store_fsyncs covers it
    return Store(tmp_path / "datasets", durable=False)


def test_durable_store_fsyncs_files_and_folders(tmp_path, monkeypatch):
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    st = Store(tmp_path / "datasets")
    assert st.fs.durable
    st.write_dataset(make_dataset(parts=("scans", "map")))
    # 6 array files + manifest + the folders (scans/, map/, the dataset, the root)
    assert len(synced) >= 7 + 4
    synced.clear()
    monkeypatch.setenv("REFPATH_STORE_FSYNC", "0")
    quick = Store(tmp_path / "datasets")
    assert not quick.fs.durable
    quick.write_dataset(make_dataset(parts=("scans", "map")), overwrite=True)
    assert synced == []
    assert_same(make_dataset(parts=("scans", "map")), quick.read_dataset("campus"))


def test_round_trip_every_part_bit_exact(store):
    ds = make_dataset()
    path = store.write_dataset(ds)
    assert os.path.isdir(path) and is_dataset_dir(path)
    back = store.read_dataset("campus")
    assert_same(ds, back)
    back.validate()


def test_round_trip_without_mmap_gives_writable_arrays(store):
    ds = make_dataset()
    store.write_dataset(ds)
    back = store.read_dataset("campus", mmap=False)
    assert not isinstance(back.scans.points, np.memmap)
    back.scans.points[0] = 0  # a private copy
    assert_same(ds, store.read_dataset("campus"))


@pytest.mark.parametrize("parts", [(), ("scans",), ("map", "truth"), ("gps", "imu", "odometry")])
def test_round_trip_subsets_of_parts(store, parts):
    ds = make_dataset(parts=parts)
    store.write_dataset(ds)
    assert_same(ds, store.read_dataset("campus"))


def test_map_only_dataset_with_zero_scans(store):
    ds = make_dataset(n=0, parts=("map",))
    ds.truth = None
    store.write_dataset(ds)
    back = store.read_dataset("campus")
    assert back.manifest.n_scans == 0 and back.scans is None and back.scan_timestamps.shape == (0,)
    assert_same(ds, back)


def test_scans_with_empty_clouds_and_no_points_at_all(store):
    ds = make_dataset(n=3, parts=("scans",))
    ds.scans = Scans.from_list([np.zeros((0, 3), np.float32)] * 3)
    store.write_dataset(ds)
    back = store.read_dataset("campus")
    assert back.scans.points.shape == (0, 3) and len(back.scans) == 3 and len(back.scans[1]) == 0


def test_points_are_memory_mapped_and_slice_per_scan(store):
    ds = make_dataset(n=8)
    store.write_dataset(ds)
    back = store.read_dataset("campus")
    assert isinstance(back.scans.points, np.memmap)
    assert isinstance(back.scans.classes, np.memmap) and isinstance(back.scans.intensity, np.memmap)
    assert not back.scans.points.flags.writeable
    for i in range(8):
        assert np.array_equal(back.scans[i], ds.scans[i])
        assert np.array_equal(back.scans.classes_of(i), ds.scans.classes_of(i))
    # a slice is a view into the mapped file, not a copy of everything
    assert np.shares_memory(back.scans[5], back.scans.points)


def test_parts_loads_only_what_is_asked(store):
    store.write_dataset(make_dataset())
    d = store.read_dataset("campus", parts=["truth", "map"])
    assert d.present_parts() == ["map", "truth"]
    assert d.scans is None and d.odometry is None
    assert store.read_dataset("campus", parts="scans").present_parts() == ["scans"]
    with pytest.raises(DatasetError, match="unknown dataset part"):
        store.read_dataset("campus", parts=["lidar"])


def test_parts_not_loaded_are_not_even_opened(store):
    store.write_dataset(make_dataset())
    os.remove(os.path.join(store.path("campus"), "scans", "points.npy"))
    assert store.read_dataset("campus", parts=["truth"]).truth is not None
    with pytest.raises(DatasetError, match=r"scans/points\.npy: missing file"):
        store.read_dataset("campus")


def test_missing_optional_part_is_none(store):
    store.write_dataset(make_dataset(parts=("scans", "odometry")))
    d = store.read_dataset("campus")
    assert d.gps is None and d.imu is None and d.map is None and d.truth is None and d.odometry_gyro is None


def test_write_validates_the_dataset_first(store):
    ds = make_dataset()
    ds.scans.points[2, 1] = np.inf
    with pytest.raises(DatasetError, match="scans.points: non-finite"):
        store.write_dataset(ds)
    assert not store.exists("campus") and not os.path.exists(store.root)


# -- validation errors name the file --------------------------------------------------


def _resave(store, rel, a):
    np.save(os.path.join(store.path("campus"), *rel.split("/")), a)


@pytest.mark.parametrize("rel, bad, message", [
    ("scans/points.npy", lambda a: a[:, :2].copy(), r"scans/points\.npy: shape \(\d+, 2\), expected \(\d+, 3\)"),
    ("scans/points.npy", lambda a: a.astype(np.float64), r"scans/points\.npy: dtype float64, expected float32"),
    ("scans/points.npy", lambda a: np.where(np.arange(len(a))[:, None] == 7, np.nan, a).astype(np.float32),
     r"scans/points\.npy: non-finite value \(first at row 7\)"),
    ("scans/classes.npy", lambda a: a.astype(np.int64), r"scans/classes\.npy: dtype int64, expected uint8"),
    ("scans/offsets.npy", lambda a: a[:-1], r"scans/offsets\.npy: shape \(6,\), expected \(7,\)"),
    ("scans/offsets.npy", lambda a: a[::-1].copy(), r"scans/offsets\.npy: must start at 0"),
    ("scan_timestamps.npy", lambda a: a[::-1].copy(), r"scan_timestamps\.npy: not sorted"),
    ("odometry/poses.npy", lambda a: a[:, :3].copy(), r"odometry/poses\.npy: shape \(40, 3\), expected \(40, 6\)"),
    ("odometry/timestamps.npy", lambda a: np.full_like(a, np.inf), r"odometry/timestamps\.npy: non-finite"),
    ("truth/poses.npy", lambda a: a[:-1], r"truth/poses\.npy: shape \(5, 6\), expected \(6, 6\)"),
    ("truth/timestamps.npy", lambda a: a[:-1], r"truth/timestamps\.npy: shape \(5,\), expected \(6,\)"),
    ("gps/quality.npy", lambda a: a.astype(np.float64), r"gps/quality\.npy: dtype float64, expected int8"),
    ("scan_odometry/poses.npy", lambda a: a[:-1], r"scan_odometry/poses\.npy: shape \(5, 6\), expected \(6, 6\)"),
    ("scan_odometry/indices.npy", lambda a: np.zeros_like(a), r"scan_odometry\.indices: must name each of the 6 scans"),
    ("map/building_ids.npy", lambda a: a[:3], r"map/building_ids\.npy: shape \(3,\), expected \(12,\)"),
    ("map/segments.npy", lambda a: a.reshape(-1), r"map/segments\.npy: shape \(48,\), expected \(\*, 4\)"),
    ("imu/angular_velocity.npy", lambda a: a.astype(np.float32), r"imu/angular_velocity\.npy: dtype float32"),
])
def test_bad_array_file_is_named(store, rel, bad, message):
    store.write_dataset(make_dataset())
    a = np.load(os.path.join(store.path("campus"), *rel.split("/")))
    _resave(store, rel, bad(a))
    with pytest.raises(DatasetError, match=message) as e:
        store.read_dataset("campus")
    assert store.path("campus") in str(e.value)


def test_gps_nan_is_allowed_where_there_is_no_fix(store):
    ds = make_dataset()
    store.write_dataset(ds)
    assert np.isnan(store.read_dataset("campus").gps.xy[3]).all()


def test_truncated_and_garbage_npy_files_are_named(store):
    store.write_dataset(make_dataset())
    p = os.path.join(store.path("campus"), "scans", "points.npy")
    with open(p, "r+b") as f:
        f.truncate(os.path.getsize(p) - 12)
    with pytest.raises(DatasetError, match=r"scans/points\.npy: truncated"):
        store.read_dataset("campus")
    with open(p, "wb") as f:
        f.write(b"not numpy at all")
    with pytest.raises(DatasetError, match=r"scans/points\.npy: not a valid \.npy file"):
        store.read_dataset("campus")


def test_pickled_object_array_is_refused(store):
    store.write_dataset(make_dataset())
    _resave(store, "map/segments.npy", np.array([[{"a": 1}] * 4] * 12, dtype=object))
    with pytest.raises(DatasetError, match=r"map/segments\.npy: dtype object"):
        store.read_dataset("campus")


def _edit_manifest(store, edit):
    p = os.path.join(store.path("campus"), "manifest.json")
    with open(p) as f:
        d = json.load(f)
    edit(d)
    with open(p, "w") as f:
        json.dump(d, f)
    return p


def test_missing_manifest_field_names_the_manifest(store):
    store.write_dataset(make_dataset())
    p = _edit_manifest(store, lambda d: d.pop("n_scans"))
    with pytest.raises(DatasetError, match=r"manifest\.json: missing field 'n_scans'") as e:
        store.read_dataset("campus")
    assert p in str(e.value)


def test_manifest_n_scans_disagreeing_with_arrays(store):
    store.write_dataset(make_dataset())
    _edit_manifest(store, lambda d: d.update(n_scans=9))
    with pytest.raises(DatasetError, match=r"scan_timestamps\.npy: shape \(6,\), expected \(9,\)"):
        store.read_dataset("campus")


def test_manifest_unknown_sensor_and_future_version(store):
    store.write_dataset(make_dataset())
    _edit_manifest(store, lambda d: d["sensors"].append("sonar"))
    with pytest.raises(DatasetError, match=r"manifest\.json: unknown sensors \['sonar'\]"):
        store.read_dataset("campus")
    _edit_manifest(store, lambda d: (d["sensors"].remove("sonar"), d.update(format_version=99)))
    with pytest.raises(DatasetError, match=r"manifest\.json: format_version 99 is newer"):
        store.read_dataset("campus")


def test_manifest_bad_offset(store):
    store.write_dataset(make_dataset())
    _edit_manifest(store, lambda d: d.update(offset=[1.0, 2.0, 3.0]))
    with pytest.raises(DatasetError, match=r"manifest\.json: offset must be two finite numbers"):
        store.read_dataset("campus")
    _edit_manifest(store, lambda d: d.update(offset="east"))
    with pytest.raises(DatasetError, match=r"manifest\.json: bad field value"):
        store.read_dataset("campus")


def test_sensor_listed_but_files_missing(store):
    store.write_dataset(make_dataset(parts=("scans",)))
    _edit_manifest(store, lambda d: d["sensors"].append("imu"))
    with pytest.raises(DatasetError, match=r"imu/timestamps\.npy: missing file"):
        store.read_dataset("campus")


def test_bad_json_manifest_is_named(store):
    store.write_dataset(make_dataset())
    p = os.path.join(store.path("campus"), "manifest.json")
    with open(p, "w") as f:
        f.write('{"name": "campus", ')
    with pytest.raises(DatasetError, match=r"manifest\.json: bad JSON") as e:
        store.read_dataset("campus")
    assert p in str(e.value)
    with open(p, "w") as f:
        f.write("[1, 2]")
    with pytest.raises(DatasetError, match=r"manifest\.json: expected a JSON object"):
        store.read_manifest("campus")
    # a broken dataset does not hide the others from the listing
    store.write_dataset(make_dataset(name="other"))
    assert [m.name for m in store.list_datasets()] == ["other"]
    entries = dict(store.list_entries())
    assert isinstance(entries["campus"], DatasetError)


def test_bad_trajectory_meta_json_is_named(store):
    store.write_dataset(make_dataset())
    with open(os.path.join(store.path("campus"), "odometry", "meta.json"), "w") as f:
        f.write("{")
    with pytest.raises(DatasetError, match=r"odometry/meta\.json: bad JSON"):
        store.read_dataset("campus")


def test_unknown_dataset_and_folder_without_manifest(store):
    with pytest.raises(DatasetError, match="no such dataset"):
        store.read_dataset("nope")
    os.makedirs(os.path.join(store.root, "halfway"))
    with pytest.raises(DatasetError, match=r"halfway/manifest\.json: missing file"):
        store.read_dataset("halfway")
    assert store.names() == []


# -- atomic writes ----------------------------------------------------------------------


def test_existing_dataset_needs_overwrite(store):
    store.write_dataset(make_dataset(seed=1))
    with pytest.raises(DatasetError, match="already exists"):
        store.write_dataset(make_dataset(seed=2))
    assert_same(make_dataset(seed=1), store.read_dataset("campus"))


def test_overwrite_replaces_the_whole_dataset(store):
    store.write_dataset(make_dataset(seed=1))
    new = make_dataset(seed=2, n=4, parts=("scans", "map"))
    store.write_dataset(new, overwrite=True)
    back = store.read_dataset("campus")
    assert_same(new, back)
    assert not os.path.exists(os.path.join(store.path("campus"), "gps"))  # no stale parts
    assert os.listdir(store.root) == ["campus"]  # no temporary or old folder left


def test_overwrite_from_its_own_memory_map(store):
    store.write_dataset(make_dataset(seed=1))
    d = store.read_dataset("campus")
    d.manifest.provenance = {"source": "rewritten"}
    store.write_dataset(d, overwrite=True)
    back = store.read_dataset("campus")
    assert back.manifest.provenance == {"source": "rewritten"}
    assert np.array_equal(back.scans.points, make_dataset(seed=1).scans.points)


class Boom(RuntimeError):
    pass


def _failing_save_after(monkeypatch, n_ok: int):
    real = np.save
    calls = {"n": 0}

    def save(*a, **kw):
        calls["n"] += 1
        if calls["n"] > n_ok:
            raise Boom("disk on fire")
        return real(*a, **kw)

    monkeypatch.setattr(np, "save", save)
    return calls


def test_interrupted_write_leaves_nothing(store, monkeypatch):
    calls = _failing_save_after(monkeypatch, 4)
    with pytest.raises(Boom):
        store.write_dataset(make_dataset())
    assert calls["n"] == 5
    assert not store.exists("campus")
    assert os.listdir(store.root) == []  # not even a temporary folder


def test_interrupted_overwrite_keeps_the_old_version(store, monkeypatch):
    old = make_dataset(seed=1)
    store.write_dataset(old)
    _failing_save_after(monkeypatch, 7)
    with pytest.raises(Boom):
        store.write_dataset(make_dataset(seed=2), overwrite=True)
    monkeypatch.undo()
    assert os.listdir(store.root) == ["campus"]
    assert_same(old, store.read_dataset("campus"))


def test_overwrite_never_leaves_a_moment_without_the_dataset(store, monkeypatch):
    from backend.store import fs as store_mod

    store.write_dataset(make_dataset(seed=1))
    if not store_mod._rename_exchange(store.path("campus"), store.path("campus")):
        pytest.skip("this kernel or file system has no renameat2 RENAME_EXCHANGE")
    real = os.rename
    monkeypatch.setattr(os, "rename", lambda *a: pytest.fail(f"two-step rename used: {a}"))
    store.write_dataset(make_dataset(seed=2), overwrite=True)
    monkeypatch.setattr(os, "rename", real)
    assert_same(make_dataset(seed=2), store.read_dataset("campus"))
    assert os.listdir(store.root) == ["campus"]


def test_failed_rename_into_place_restores_the_old_version(store, monkeypatch):
    from backend.store import fs as store_mod

    old = make_dataset(seed=1)
    store.write_dataset(old)
    monkeypatch.setattr(store_mod, "_rename_exchange", lambda a, b: False)  # the two-step fallback
    real = os.rename

    def rename(src, dst):
        if os.path.basename(src).startswith(".tmp-"):
            raise OSError("rename refused")
        return real(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OSError, match="rename refused"):
        store.write_dataset(make_dataset(seed=2), overwrite=True)
    monkeypatch.undo()
    assert os.listdir(store.root) == ["campus"]
    assert_same(old, store.read_dataset("campus"))


def test_leftover_temp_folders_are_invisible_and_cleaned(store):
    store.write_dataset(make_dataset())
    os.makedirs(os.path.join(store.root, ".tmp-campus-abc"))
    assert store.names() == ["campus"]
    os.makedirs(os.path.join(store.path("campus"), "artifacts", "mcl", ".tmp-r1-abc"))
    assert store.list_artifacts("campus") == []
    assert store.cleanup() == [".tmp-campus-abc", "campus/artifacts/mcl/.tmp-r1-abc"]
    assert os.listdir(store.root) == ["campus"]
    assert os.listdir(os.path.join(store.path("campus"), "artifacts", "mcl")) == []


def test_concurrent_writer_of_the_same_name_gets_a_clear_error(store, monkeypatch):
    from backend import store as store_mod

    real_commit = store_mod._FolderWriter.commit

    raced = []

    def commit(self, overwrite):
        # someone else finishes the same dataset between our check and our rename
        if not raced:
            raced.append(True)
            Store(store.root, durable=False).write_dataset(make_dataset(seed=9))
        return real_commit(self, overwrite)

    monkeypatch.setattr(store_mod._FolderWriter, "commit", commit)
    with pytest.raises(DatasetError, match="already exists"):
        store.write_dataset(make_dataset(seed=1))
    monkeypatch.undo()
    assert_same(make_dataset(seed=9), store.read_dataset("campus"))
    assert os.listdir(store.root) == ["campus"]


def test_delete(store):
    store.write_dataset(make_dataset())
    store.delete("campus")
    assert not store.exists("campus") and os.listdir(store.root) == []
    with pytest.raises(DatasetError, match="no such dataset"):
        store.delete("campus")


# -- listing and describing ------------------------------------------------------------


def test_list_and_describe(store):
    assert store.list_datasets() == []  # root does not even exist yet
    store.write_dataset(make_dataset(name="b", parts=("scans", "truth")))
    store.write_dataset(make_dataset(name="a", parts=("map",), n=0))
    assert [m.name for m in store.list_datasets()] == ["a", "b"]
    d = store.describe("b")
    assert d["name"] == "b" and d["n_scans"] == 6 and d["sensors"] == ["scans", "truth"] and d["simulated"]
    assert d["n_points"] == int(make_dataset().scans.offsets[-1])
    assert d["arrays"]["scans/points"] == {"shape": [d["n_points"], 3], "dtype": "float32"}
    assert d["arrays"]["truth/poses"] == {"shape": [6, 6], "dtype": "float64"}
    assert d["bytes"] > 0 and d["artifacts"] == []
    json.dumps(d)
    assert store.describe("a")["n_segments"] == 12


def test_renamed_folder_takes_the_folder_name(store):
    store.write_dataset(make_dataset())
    os.rename(store.path("campus"), os.path.join(store.root, "copy"))
    assert store.read_dataset("copy").manifest.name == "copy"


# -- artifacts -----------------------------------------------------------------------------


def test_artifact_round_trip_and_listing(store):
    store.write_dataset(make_dataset())
    rng = np.random.default_rng(3)
    arrays = {"particles": rng.normal(size=(6, 100, 3)).astype(np.float32), "weights": rng.random((6, 100)),
              "best": np.arange(6, dtype=np.int64)}
    p = store.write_artifact("campus", "mcl", "run-1", arrays, {"config": {"n": 100}, "score": np.float64(1.5)})
    assert p.endswith(os.path.join("campus", "artifacts", "mcl", "run-1"))
    got, meta = store.read_artifact("campus", "mcl", "run-1")
    assert meta == {"config": {"n": 100}, "score": 1.5}
    assert set(got) == set(arrays)
    for k, want in arrays.items():
        assert got[k].dtype == want.dtype and got[k].tobytes() == want.tobytes()
    got, _ = store.read_artifact("campus", "mcl", "run-1", keys=["weights"])
    assert list(got) == ["weights"]
    store.write_artifact("campus", "slam", "7", {"poses": np.zeros((6, 6))}, {})
    assert [(a["kind"], a["run_id"]) for a in store.list_artifacts("campus")] == [("mcl", "run-1"), ("slam", "7")]
    assert [a["run_id"] for a in store.list_artifacts("campus", kind="slam")] == ["7"]
    assert store.list_artifacts("campus", kind="none") == []
    assert store.describe("campus")["artifacts"] == [{"kind": "mcl", "run_id": "run-1"},
                                                     {"kind": "slam", "run_id": "7"}]
    # the dataset itself is unaffected by its artifacts folder
    store.read_dataset("campus")


def test_artifact_errors(store, monkeypatch):
    with pytest.raises(DatasetError, match="no such dataset"):
        store.write_artifact("campus", "mcl", "r", {"a": np.zeros(2)}, {})
    store.write_dataset(make_dataset())
    store.write_artifact("campus", "mcl", "r", {"a": np.zeros(2)}, {})
    with pytest.raises(DatasetError, match="artifact already exists"):
        store.write_artifact("campus", "mcl", "r", {"a": np.ones(2)}, {})
    store.write_artifact("campus", "mcl", "r", {"b": np.ones(2)}, {"v": 2}, overwrite=True)
    arrays, meta = store.read_artifact("campus", "mcl", "r")
    assert list(arrays) == ["b"] and meta == {"v": 2}
    with pytest.raises(DatasetError, match="not JSON serialisable"):
        store.write_artifact("campus", "mcl", "r2", {}, {"f": object()})
    with pytest.raises(DatasetError, match="only numeric arrays"):
        store.write_artifact("campus", "mcl", "r2", {"s": np.array(["x"])}, {})
    with pytest.raises(DatasetError, match="invalid artifact array name"):
        store.write_artifact("campus", "mcl", "r2", {"../x": np.zeros(1)}, {})
    with pytest.raises(DatasetError, match="invalid run id"):
        store.write_artifact("campus", "mcl", "a/b", {}, {})
    with pytest.raises(DatasetError, match="no such artifact"):
        store.read_artifact("campus", "mcl", "r2")
    _failing_save_after(monkeypatch, 1)
    with pytest.raises(Boom):
        store.write_artifact("campus", "mcl", "r3", {"a": np.zeros(1), "b": np.zeros(1)}, {})
    monkeypatch.undo()
    assert sorted(os.listdir(os.path.join(store.path("campus"), "artifacts", "mcl"))) == ["r"]
    store.delete_artifact("campus", "mcl", "r")
    assert store.list_artifacts("campus") == []


# -- names, URLs, resolve --------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["", ".", "..", "a/b", "../up", "a..b", ".hidden", "-x", "a b", "a\\b",
                                 "x" * 129, "é", "a\0b"])
def test_bad_names_are_refused(store, bad):
    with pytest.raises(DatasetError, match="invalid dataset name"):
        validate_name(bad)
    ds = make_dataset(name="ok")
    ds.manifest.name = bad
    with pytest.raises(DatasetError, match="invalid dataset name"):
        store.write_dataset(ds)


@pytest.mark.parametrize("good", ["campus", "aces-2009", "run_1.v2", "A+B", "x" * 128])
def test_good_names(good):
    assert validate_name(good) == good


def test_fsspec_memory_round_trip():
    root = f"memory://refpath-test-{uuid.uuid4().hex}/datasets"
    store = Store(root)
    ds = make_dataset()
    store.write_dataset(ds)
    assert store.exists("campus") and [m.name for m in store.list_datasets()] == ["campus"]
    assert_same(ds, store.read_dataset("campus"))
    with pytest.raises(DatasetError, match="already exists"):
        store.write_dataset(ds)
    store.write_dataset(make_dataset(seed=5), overwrite=True)
    assert_same(make_dataset(seed=5), store.read_dataset("campus"))
    store.write_artifact("campus", "slam", "r1", {"poses": np.ones((3, 6))}, {"k": 1})
    arrays, meta = store.read_artifact("campus", "slam", "r1")
    assert meta == {"k": 1} and arrays["poses"].sum() == 18
    assert store.fs.listdir(store.root) == ["campus"]
    assert is_dataset_dir(f"{root}/campus")
    s2, name = resolve_dataset(f"{root}/campus")
    assert name == "campus" and s2.exists("campus")
    store.delete("campus")
    assert store.names() == []


def test_fsspec_memory_interrupted_write_leaves_nothing(monkeypatch):
    store = Store(f"memory://refpath-test-{uuid.uuid4().hex}/datasets")
    _failing_save_after(monkeypatch, 3)
    with pytest.raises(Boom):
        store.write_dataset(make_dataset())
    assert store.fs.listdir(store.root) == []


def test_file_url_is_local(tmp_path):
    store = Store(f"file://{tmp_path}/ds", durable=False)
    store.write_dataset(make_dataset())
    assert store.fs.local and os.path.isfile(tmp_path / "ds" / "campus" / "manifest.json")
    assert isinstance(store.read_dataset("campus").scans.points, np.memmap)


def test_resolve_dataset_by_name_and_by_folder(store_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("REFPATH_STORE_FSYNC", "0")
    st = open_store()
    assert st.root == str((store_dir / "datasets").resolve())
    st.write_dataset(make_dataset())
    s, n = resolve_dataset("campus")
    assert n == "campus" and s.root == st.root
    other = Store(tmp_path / "elsewhere")
    path = other.write_dataset(make_dataset(name="far"))
    s, n = resolve_dataset(path)
    assert n == "far" and s.read_dataset(n, parts=["truth"]).truth is not None
    with pytest.raises(DatasetError, match=r"no dataset 'nope' in store .*known: campus"):
        resolve_dataset("nope")
    with pytest.raises(DatasetError, match="not a dataset folder"):
        resolve_dataset(str(tmp_path))
    with pytest.raises(DatasetError, match="invalid dataset name"):
        resolve_dataset("bad name")
