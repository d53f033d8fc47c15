"""The dataset store: datasets and per-run artifacts as folders of `.npy` arrays.

Layout of one dataset (folder `<root>/<name>/`, or the same under an fsspec URL)::

    manifest.json                  Manifest (name, crs, offset, n_scans, sensors, provenance, ...)
    scan_timestamps.npy            (n,) float64
    scans/points.npy               (M, 3) float32, all scans concatenated (memory-mapped on load)
    scans/offsets.npy              (n+1,) int64: scan i is points[offsets[i]:offsets[i+1]]
    scans/classes.npy              (M,) uint8        optional
    scans/intensity.npy            (M,) float32      optional
    odometry/ odometry_gyro/ truth/   timestamps.npy (K,) float64, poses.npy (K, 6) float64,
                                      indices.npy (K,) int64 optional, meta.json (name, meta)
    scan_odometry/                 the same, one pose per scan in recording order (indices required)
    imu/                           timestamps.npy, angular_velocity.npy (K, 3)
    gps/                           timestamps, xy, latlon, altitude, quality (int8), hdop
    map/                           segments.npy (S, 4) float64, building_ids.npy (S,) int32,
                                   building_heights.npy (B,) float64 optional
    artifacts/<kind>/<run_id>/     run results: `.npy` arrays + meta.json

Every write goes to a hidden temporary sibling folder, is fsynced, and is then renamed
into place, so a reader never sees half a dataset and a failed write leaves nothing.
Loading checks every file's shape, dtype and finiteness against the manifest and names
the offending file in the DatasetError.

One job per module, each importing only the ones after it: `store` (the Store and the
dataset names), `atomic` (the folder writer), `fs` (local and fsspec file systems),
`arrays` (`.npy` headers and checks). Callers import from `backend.store`.
"""

from .arrays import NpyHeader, _load_checked, _read_header, _Spec, parse_npy_header
from .atomic import _FolderWriter, atomic_output_dir
from .fs import _LocalFS
from .store import Store, is_dataset_dir, open_store, resolve_dataset, validate_name

# The underscored names are for the tests, which reach into the writer and the readers.
__all__ = [
    "NpyHeader", "Store", "_FolderWriter", "_LocalFS", "_Spec", "_load_checked", "_read_header",
    "atomic_output_dir", "is_dataset_dir", "open_store", "parse_npy_header", "resolve_dataset", "validate_name",
]
