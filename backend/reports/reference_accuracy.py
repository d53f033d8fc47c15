"""Is the reference accurate enough to judge SLAM with? (Wulf et al. 2008's requirement)

The paper asks of a reference that it be at least an order of magnitude more accurate than
the SLAM algorithms under test. On simulated data both can be measured against the exact
truth: the MCL reference path and every stored SLAM run are scored with the paper's metric
(sigma = RMS 2D position error, sigma_theta = RMS yaw error) over the same scans, the ones
where the reference is valid ("there"), and the ratio of the best strategy's sigma to the
reference's sigma is compared with the required factor (10), for position and for yaw.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..algorithms import metrics
from ..algorithms.trajectory import Trajectory
from .dataset_report import Reference, Runs

FACTOR = 10.0
MIN_COVERAGE = 0.95  # a run over a part of the scans is shown but does not compete for "best"
SLAM_KINDS = ("slam",)  # artifact kinds that count as strategies under test


def _score(truth: Trajectory, t: Trajectory, valid: np.ndarray, wrap_yaw: bool,
           start: metrics.StartPose | None) -> dict:
    s = metrics.paper_scores(truth, t, valid, wrap_yaw=wrap_yaw, by="index", start=start)
    return {"rms_pos": float(s["rms_pos"]), "rms_yaw_deg": float(s["rms_yaw_deg"]), "max_pos": float(s["max_pos"]),
            "n": int(s["n"]), "coverage": float(s["coverage"])}


def _ratio(a: float, b: float) -> float:
    if not np.isfinite(a) or not np.isfinite(b):
        return float("nan")
    return float("inf") if b == 0 else a / b


def compare(truth: Trajectory, reference: Reference, strategies: Mapping[str, Trajectory],
            others: Mapping[str, Trajectory] | None = None, factor: float = FACTOR, wrap_yaw: bool = True,
            min_coverage: float = MIN_COVERAGE, start: metrics.StartPose | None = None) -> dict:
    """Reference and strategies against the truth over the reference's valid scans.

    `reference.valid` is over the reference's poses; it is carried to the truth by scan
    index. `others` (e.g. the odometry baselines) are scored for context only; the verdict
    is on the best of `strategies` (lowest sigma; position and yaw each on their own best)
    among those that cover at least `min_coverage` of the valid scans (a run over the first
    150 scans is not comparable with the reference over all of them).
    """
    if not strategies:
        raise ValueError("no SLAM run to compare with: store one with `refpath run slam DATASET --strategy ...`")
    if factor <= 0:
        raise ValueError(f"factor must be positive, got {factor}")
    t_idx = truth.indices if truth.indices is not None else np.arange(len(truth))
    r_idx = reference.trajectory.indices if reference.trajectory.indices is not None else np.arange(len(reference.trajectory))
    valid_scans = set(np.asarray(r_idx)[np.asarray(reference.valid, bool)].tolist())
    mask = np.array([int(i) in valid_scans for i in t_idx], bool)
    if not mask.any():
        raise ValueError(f"{reference.name}: no valid scan in common with the truth")
    ref = _score(truth, reference.trajectory, mask, wrap_yaw, start)
    rows = {}
    for kind, group in (("strategy", strategies), ("baseline", others or {})):
        for name, t in group.items():
            s = _score(truth, t, mask, wrap_yaw, start)
            s.update(kind=kind, ratio_pos=_ratio(s["rms_pos"], ref["rms_pos"]),
                     ratio_yaw=_ratio(s["rms_yaw_deg"], ref["rms_yaw_deg"]))
            rows[name] = s
    for v in rows.values():
        v["partial"] = bool(v["coverage"] < min_coverage)
    strat = {k: v for k, v in rows.items() if v["kind"] == "strategy" and not v["partial"]}
    if not strat:
        raise ValueError(f"no SLAM run covers {min_coverage:.0%} of the reference's valid scans "
                         f"(runs: {', '.join(strategies)}); run one over the whole dataset")
    best_pos = min(strat, key=lambda k: strat[k]["rms_pos"])
    best_yaw = min(strat, key=lambda k: strat[k]["rms_yaw_deg"])
    ratio_pos, ratio_yaw = strat[best_pos]["ratio_pos"], strat[best_yaw]["ratio_yaw"]
    return {
        "reference": {"name": reference.name, **ref, "valid_scans": int(mask.sum())},
        "methods": rows, "factor": factor, "min_coverage": min_coverage,
        "best_position": best_pos, "ratio_position": ratio_pos, "met_position": bool(ratio_pos >= factor),
        "best_yaw": best_yaw, "ratio_yaw": ratio_yaw, "met_yaw": bool(ratio_yaw >= factor),
        "met": bool(ratio_pos >= factor and ratio_yaw >= factor),
    }


def compare_runs(runs: Runs, factor: float = FACTOR, wrap_yaw: bool = True, min_coverage: float = MIN_COVERAGE) -> dict:
    """`compare` on a dataset's stored runs (backend.runs.load_runs): MCL against its SLAM runs."""
    by_name = {r.name: r for r in runs.refs}
    if "truth" not in by_name:
        raise ValueError(f"dataset {runs.dataset}: no truth, so the accuracy of the reference cannot be measured")
    if "MCL" not in by_name:
        raise ValueError(f"dataset {runs.dataset}: no MCL run: store one with `refpath run mcl {runs.dataset}`")
    strategies = {k: t for k, t in runs.methods.items() if runs.kinds.get(k) in SLAM_KINDS}
    others = {k: t for k, t in runs.methods.items() if runs.kinds.get(k) == "baseline"}
    out = compare(by_name["truth"].trajectory, by_name["MCL"], strategies, others, factor, wrap_yaw, min_coverage,
                  runs.start)
    out["dataset"] = runs.dataset
    out["reference"]["invalid_ranges"] = [list(r) for r in by_name["MCL"].invalid_ranges]
    out["notes"] = list(runs.notes)
    return out


def to_json(result: dict) -> dict:
    """The result with non-finite ratios (a reference with zero error) as null."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return None if isinstance(v, float) and not np.isfinite(v) else v

    return clean(result)


def markdown(result: dict) -> str:
    """The comparison as a Markdown table with the verdict under it."""
    ref = result["reference"]
    head = (f"Reference {ref['name']} against the truth over its {ref['valid_scans']} valid scans: "
            f"sigma {ref['rms_pos']:.3f} m, sigma_theta {ref['rms_yaw_deg']:.3f} deg")
    lines = [head, "",
             "| method | kind | sigma [m] | sigma / reference | sigma_theta [deg] | sigma_theta / reference | coverage |",
             "|---|---|---|---|---|---|---|"]
    for name, s in sorted(result["methods"].items(), key=lambda kv: (kv[1]["kind"] != "strategy", kv[1]["rms_pos"])):
        kind = s["kind"] + (" (partial, not compared)" if s["partial"] else "")
        lines.append(f"| {name} | {kind} | {s['rms_pos']:.3f} | {s['ratio_pos']:.1f} | {s['rms_yaw_deg']:.3f} | "
                     f"{s['ratio_yaw']:.1f} | {s['coverage']:.2f} |")
    f = result["factor"]

    def verdict(what, best, ratio, met):
        return f"{what}: best strategy {best}, {ratio:.1f}x the reference's error: {'met' if met else 'NOT met'} (>= {f:g}x)"

    lines += ["", verdict("position", result["best_position"], result["ratio_position"], result["met_position"]),
              verdict("yaw", result["best_yaw"], result["ratio_yaw"], result["met_yaw"]),
              f"reference at least {f:g}x more accurate than the best SLAM strategy: {'yes' if result['met'] else 'NO'}"]
    return "\n".join(lines) + "\n"
