"""The report of a dataset: every trajectory scored against every reference, as tables and figures.

References: the exact truth of simulated data ("truth") and the supervised MCL reference
path when an MCL run is stored ("MCL", the paper's reference). Trajectories: the baselines
computed from the dataset's streams (Odometry, OdometryGyro, GPS; backend.algorithms.
baselines) and every stored run artifact that holds a `poses` array (SLAM strategies).
Tables I/II score them against each reference; Tables III/IV (the journal version's
reference validation) score the reference methods, MCL and the map ICP variants of
`refpath run map-icp` artifacts (`<variant>_poses` over `scan_index`, covered scans only),
against the other references.

Artifact convention read here: arrays `poses` ((n, 6) x y z roll pitch yaw, or (n, 3)
x y yaw; an MCL run's `estimates` (n, 3) serve too), optional `indices` (0-based scan
indices, default 0..n-1) and `timestamps` (default the scans' timestamps); meta may name the
method (`name` or `strategy`) and its frame (`frame`: "map" for paths already in the map
frame, which are then not moved; MCL runs are in the map frame). Paths in their own frame
are moved by the known start pose, as in the paper.

The validity mask of the MCL reference, first found of: the `valid` argument (the
supervised ranges, e.g. from the CLI's --valid), an artifact of kind `supervision` with a
`valid` array, the MCL run's own `valid` array, the complement of its automatic
`suggested_invalid` (said so in the notes: not a human decision), else all scans.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ..algorithms import metrics, ranges
from ..algorithms.trajectory import Trajectory
from . import figures, tables

REFERENCE_KINDS = ("mcl",)
VALIDATION_KINDS = ("mcl",)
MAP_ICP_KINDS = ("map-icp", "map_icp")
MAP_ICP_VARIANTS = {"map": "map ICP", "metascan": "metascan map ICP",
                    "metascan_noground": "metascan map ICP without ground points"}
BASELINE_NAMES = {"odometry": "Odometry", "odometry-gyro": "OdometryGyro", "gps": "GPS"}


@dataclass
class Reference:
    name: str
    trajectory: Trajectory
    valid: np.ndarray  # (n_scans,) bool over the reference's poses

    @property
    def invalid_ranges(self) -> list[tuple[int, int]]:
        return ranges.ranges_from_mask(~self.valid)


@dataclass
class Report:
    dataset: str
    scores: dict[str, dict[str, dict]]  # reference -> method -> paper_scores result
    tables: dict[str, tables.Table] = field(default_factory=dict)  # file stem -> table
    figures: dict[str, object] = field(default_factory=dict)  # file stem -> matplotlib Figure
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """The scores without per-scan arrays: JSON-ready, for the CLI, the API and the UI."""
        keep = ("rms_pos", "max_pos", "mean_pos", "median_pos", "rms_yaw_deg", "max_yaw_deg", "mean_yaw_deg",
                "median_yaw_deg", "n", "n_valid", "coverage", "wrap_yaw")
        out = {}
        for ref, by_method in self.scores.items():
            out[ref] = {}
            for m, s in by_method.items():
                row = {}
                for k in keep:
                    v = s[k]
                    row[k] = None if isinstance(v, float) and not np.isfinite(v) else v
                row["alignment"] = s["alignment"]["method"]
                out[ref][m] = row
        return {"dataset": self.dataset, "scores": out, "tables": sorted(self.tables),
                "figures": sorted(self.figures), "notes": list(self.notes)}

    def per_scan_csv(self, reference: str) -> str:
        """Per-scan errors against one reference: scan, valid, then e_pos/e_yaw_deg per method."""
        by_method = self.scores[reference]
        n = max((int(s["ref_index"].max()) + 1 for s in by_method.values() if len(s["ref_index"])), default=0)
        cols, header = [], ["scan", "valid"]
        valid = np.zeros(n, bool)
        for name, s in by_method.items():
            pos, yaw = np.full(n, np.nan), np.full(n, np.nan)
            pos[s["ref_index"]], yaw[s["ref_index"]] = s["e_pos"], np.degrees(s["e_yaw"])
            valid[s["ref_index"][s["valid"]]] = True
            cols += [pos, yaw]
            header += [f"{name} e_pos [m]", f"{name} e_yaw [deg]"]
        lines = [",".join(f'"{h}"' if "," in h else h for h in header)]
        for i in range(n):
            vals = [str(ranges.scan_number(i)), "1" if valid[i] else "0"]
            vals += ["" if not np.isfinite(c[i]) else f"{c[i]:.6f}" for c in cols]
            lines.append(",".join(vals))
        return "\n".join(lines) + "\n"


def frame_alignment(traj: Trajectory) -> str:
    """'none' for paths already in the map frame, else the paper's start-pose alignment."""
    return "none" if traj.meta.get("frame") == "map" else "start"


def score_all(reference: Reference, methods: Mapping[str, Trajectory], wrap_yaw: bool = True) -> dict[str, dict]:
    out = {}
    for name, t in methods.items():
        try:
            out[name] = metrics.paper_scores(reference.trajectory, t, reference.valid, wrap_yaw=wrap_yaw,
                                             align_method=frame_alignment(t), by="index")
        except ValueError as e:  # no common scans: say so in the notes, keep the others
            out[name] = {"error": str(e)}
    return out


def assemble(dataset: str, refs: list[Reference], methods: Mapping[str, Trajectory], segments=None,
             validation: Mapping[str, Trajectory] | None = None, wrap_yaw: bool = True) -> Report:
    """Scores, tables and figures from in-memory trajectories (no store needed)."""
    rep = Report(dataset, {})
    for ref in refs:
        # A reference is not scored against itself.
        ms = {k: v for k, v in methods.items() if k != ref.name}
        sc = score_all(ref, ms, wrap_yaw)
        for k in [k for k, v in sc.items() if "error" in v]:
            rep.notes.append(f"{k} vs {ref.name}: {sc.pop(k)['error']}")
        rep.scores[ref.name] = sc
        slug = tables._slug(ref.name)
        rep.tables[f"table1-position-{slug}"] = tables.position_table(sc, ref.name, extended=True)
        rep.tables[f"table2-orientation-{slug}"] = tables.orientation_table(sc, ref.name, extended=True)
        col = figures.colours(list(methods))
        idx = ref.trajectory.indices

        def num(s, idx=idx):  # 1-based scan numbers of the scored reference poses
            return ranges.scan_number(idx[s["ref_index"]] if idx is not None else s["ref_index"])

        rep.figures[f"fig-position-errors-{slug}"] = figures.error_figure(
            {k: (num(s), s["e_pos"]) for k, s in sc.items()}, ref.invalid_ranges,
            "position error [m]", f"Position errors (Euclidean distance to {ref.name})", col)
        rep.figures[f"fig-orientation-errors-{slug}"] = figures.error_figure(
            {k: (num(s), np.degrees(s["e_yaw"])) for k, s in sc.items()}, ref.invalid_ranges,
            "orientation error [deg]", f"Orientation errors against {ref.name}", col)
        paths = {ref.name: ref.trajectory.xyz[:, :2], **{k: s["aligned_xy"] for k, s in sc.items()}}
        rep.figures[f"fig-trajectories-{slug}"] = figures.trajectory_figure(
            segments, paths, reference=ref.name, title=f"Trajectories over the building map ({ref.name})",
            colour_of=col)
    # Tables III/IV (journal version): the reference methods (MCL, map ICP variants) scored
    # against each other reference: map ICP against MCL, and everything against exact truth.
    for ref in refs:
        vs = {k: v for k, v in (validation or {}).items() if k != ref.name}
        sc = {k: v for k, v in score_all(ref, vs, wrap_yaw).items() if "error" not in v}
        if sc:
            slug = tables._slug(ref.name)
            rep.scores[f"{ref.name} (reference validation)"] = sc
            t3, t4 = tables.validation_tables(sc, ref.name)
            rep.tables[f"table3-validation-position-{slug}"] = t3
            rep.tables[f"table4-validation-orientation-{slug}"] = t4
    return rep


# --------------------------------------------------------------------------- from the store

POSE_KEYS = ("poses", "estimates")


def _pose_key(arrays) -> str | None:
    return next((k for k in POSE_KEYS if k in arrays), None)


def _artifact_trajectory(arrays: dict, meta: dict, scan_times: np.ndarray, name: str) -> Trajectory:
    poses = np.asarray(arrays[_pose_key(arrays)], float)
    if poses.ndim != 2 or poses.shape[1] not in (3, 6):
        raise ValueError(f"{name}: 'poses' must be (n, 6) or (n, 3), got {poses.shape}")
    if poses.shape[1] == 3:
        p = np.zeros((len(poses), 6))
        p[:, :2], p[:, 5] = poses[:, :2], poses[:, 2]
        poses = p
    idx = np.asarray(arrays["indices"], np.int64) if "indices" in arrays else np.arange(len(poses))
    if "timestamps" in arrays:
        ts = np.asarray(arrays["timestamps"], float)
    elif len(idx) and idx.max() < len(scan_times):
        ts = scan_times[idx]
    else:
        ts = idx.astype(float)
    return Trajectory(ts, poses, indices=idx, name=name, meta=dict(meta))


def _map_icp_trajectories(st, dataset: str, art: dict, scan_times: np.ndarray) -> dict[str, Trajectory]:
    """The variants of a `refpath run map-icp` artifact (`<variant>_poses` over `scan_index`),
    each restricted to the scans the map covers (`<variant>_covered`)."""
    arrays, meta = st.read_artifact(dataset, art["kind"], art["run_id"])
    idx = np.asarray(arrays.get("scan_index", np.arange(0)), np.int64)
    out = {}
    for key in sorted(k[:-6] for k in arrays if k.endswith("_poses")):
        poses = np.asarray(arrays[f"{key}_poses"], float)
        if not len(idx):
            idx = np.arange(len(poses))
        ok = np.asarray(arrays.get(f"{key}_covered", np.ones(len(poses), bool)), bool) & np.all(np.isfinite(poses), 1)
        label = f"{MAP_ICP_VARIANTS.get(key, key.replace('_', ' ') + ' map ICP')} ({art['run_id']})"
        sub = {"poses": poses[ok], "indices": idx[ok]}
        out[label] = _artifact_trajectory(sub, {**meta, "frame": "map"}, scan_times, label)
    return out


def _method_name(kind: str, run_id: str, meta: dict) -> str:
    base = meta.get("name") or meta.get("strategy") or kind
    return f"{base} ({run_id})"


@dataclass
class Runs:
    """A dataset's references and stored trajectories, as the report scores them."""

    dataset: str
    refs: list[Reference]
    methods: dict[str, Trajectory]  # label -> trajectory (baselines and run artifacts)
    kinds: dict[str, str]  # label -> artifact kind ("baseline" for the computed baselines)
    validation: dict[str, Trajectory]
    segments: object
    notes: list[str]


REFERENCE_POSES = {"mcl": None, "refined": "refined_poses"}  # --reference: the MCL run's array to take


def load_runs(dataset_arg, progress: Callable[[str], None] | None = None, store=None,
              valid: np.ndarray | None = None, reference: str = "mcl") -> Runs:
    """Load a dataset (store name or folder) with its references and runs (no scoring).

    valid: optional (n_scans,) bool mask of the supervised scans for the MCL reference.
    reference: "mcl" (the MCL estimates) or "refined" (the run's `refined_poses` from
    `refpath run mcl --refine`) as the "MCL" reference path."""
    if reference not in REFERENCE_POSES:
        raise ValueError(f"reference {reference!r}: choose from {', '.join(REFERENCE_POSES)}")
    from ..store import resolve_dataset

    say = progress or (lambda msg: None)
    st, name = resolve_dataset(dataset_arg, store)
    parts = [p for p in ("odometry", "odometry_gyro", "gps", "map", "truth")]
    ds = st.read_dataset(name, parts=parts)
    n = ds.manifest.n_scans
    say(f"dataset {name}: {n} scans")
    methods: dict[str, Trajectory] = {}
    kinds: dict[str, str] = {}
    try:
        from ..algorithms import baselines
    except ImportError:  # the baselines module belongs to another part of the project
        baselines = None
    if baselines is not None:
        for key, label in BASELINE_NAMES.items():
            try:
                methods[label] = baselines.baseline(ds, key)
                kinds[label] = "baseline"
            except ValueError as e:
                say(f"no {label}: {e}")
    refs: list[Reference] = []
    validation: dict[str, Trajectory] = {}
    supervision = None
    arts = st.list_artifacts(name)
    for a in arts:
        if a["kind"] == "supervision" and "valid" in a["arrays"]:
            arrays, _ = st.read_artifact(name, a["kind"], a["run_id"], keys=["valid"])
            supervision = np.asarray(arrays["valid"], bool)
    mcl = None
    for a in arts:
        if a["kind"] in MAP_ICP_KINDS:
            for label, t in _map_icp_trajectories(st, name, a, ds.scan_timestamps).items():
                say(f"run {a['kind']}/{a['run_id']}: {label}, {len(t)} registered scans")
                validation[label] = t
            continue
        pk = _pose_key(a["arrays"])
        if a["kind"] in REFERENCE_KINDS and REFERENCE_POSES[reference] is not None:
            pk = REFERENCE_POSES[reference]
            if pk not in a["arrays"]:
                say(f"run {a['kind']}/{a['run_id']}: no {pk} (not refined), skipped")
                continue
        if pk is None or (pk == "estimates" and a["kind"] not in REFERENCE_KINDS):
            continue
        keys = [k for k in (pk, "indices", "timestamps", "valid", "suggested_invalid") if k in a["arrays"]]
        arrays, meta = st.read_artifact(name, a["kind"], a["run_id"], keys=keys)
        if pk not in POSE_KEYS:  # the refined reference: read as the run's poses
            arrays = {**{k: v for k, v in arrays.items() if k != pk}, "poses": arrays[pk]}
        if a["kind"] in REFERENCE_KINDS:
            meta = {"frame": "map", **meta}
        label = _method_name(a["kind"], a["run_id"], meta)
        t = _artifact_trajectory(arrays, meta, ds.scan_timestamps, label)
        say(f"run {a['kind']}/{a['run_id']}: {len(t)} poses")
        methods[label] = t
        kinds[label] = a["kind"]
        if a["kind"] in VALIDATION_KINDS:
            validation[label] = t
        if a["kind"] in REFERENCE_KINDS:
            auto = arrays.get("suggested_invalid")
            mcl = (label, t, arrays.get("valid"), None if auto is None else ~np.asarray(auto, bool))
            # the last (newest run id) wins
    if ds.truth is not None:
        truth = Trajectory(ds.truth.timestamps, ds.truth.poses,
                           ds.truth.indices if ds.truth.indices is not None else np.arange(len(ds.truth)),
                           name="truth", meta={"frame": "map"})
        refs.append(Reference("truth", truth, np.ones(len(truth), bool)))
    notes = []
    if mcl is not None:
        label, t, own_valid, suggested = mcl
        mask = next((m for m in (valid, supervision, own_valid) if m is not None), None)
        if mask is None and suggested is not None:
            mask = suggested
            notes.append(f"MCL validity: the automatic suggestion of run {label}, not a human supervision "
                         "(give the supervised ranges with --valid)")
        mask = np.ones(len(t), bool) if mask is None else np.asarray(mask, bool)
        if len(mask) == n and len(t) != n:
            mask = mask[t.indices]
        if len(mask) != len(t):
            raise ValueError(f"{label}: valid mask has {len(mask)} entries for {len(t)} poses")
        methods.pop(label)
        kinds.pop(label)
        validation_t = validation.get(label)
        refs.append(Reference("MCL", Trajectory(t.timestamps, t.poses, t.indices, "MCL", {"frame": "map"}), mask))
        if validation_t is not None:
            validation["MCL"] = validation.pop(label)
    if not refs:
        raise ValueError(f"dataset {name}: no reference to score against (no truth and no MCL run)")
    segments = ds.map.segments if ds.map is not None else None
    for r in refs:
        if r.invalid_ranges:
            notes.append(f"{r.name}: scans {', '.join(f'{a}-{b}' for a, b in r.invalid_ranges)} not valid, not scored")
    return Runs(name, refs, methods, kinds, validation, segments, notes)


def build_report(dataset_arg, wrap_yaw: bool = True, progress: Callable[[str], None] | None = None,
                 store=None, valid: np.ndarray | None = None) -> Report:
    """Load a dataset (store name or folder) with its runs and build its report.

    valid: optional (n_scans,) bool mask of the supervised scans for the MCL reference."""
    runs = load_runs(dataset_arg, progress, store, valid)
    rep = assemble(runs.dataset, runs.refs, runs.methods, runs.segments, runs.validation, wrap_yaw)
    rep.notes += runs.notes
    return rep
