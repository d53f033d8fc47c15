"""The reference's predicted error beside a score: can the score tell a SLAM run from the reference?

A SLAM run's error is *resolvable* when it is at least `factor` times the reference's predicted
error over the same valid scans (the paper's premise: a reference ten times more accurate than
what it scores); otherwise the score is mostly the reference's own error and ranks nothing.
The predicted error is the per-scan covariance an MCL run stores (`predicted_covariances`, or
`refined_predicted_covariances` for the refined reference; docs/reference-error.md).
"""

from __future__ import annotations

import numpy as np

from ..algorithms import reference_error as re_

FACTOR = 10.0
ARRAY = {"mcl": "predicted_covariances", "refined": "refined_predicted_covariances"}  # in the MCL artifact


def verdict(slam_sigma_m: float, slam_sigma_yaw_deg: float, ref_sigma_m: float, ref_sigma_yaw_deg: float,
            factor: float = FACTOR) -> dict:
    """resolvable (position) and resolvable_yaw: the SLAM error >= factor x the reference's predicted one."""
    if factor <= 0:
        raise ValueError(f"factor must be positive, got {factor}")

    def ok(a, b):
        if not (np.isfinite(a) and np.isfinite(b)):
            return None
        return bool(a >= factor * b)

    return {"resolvable": ok(slam_sigma_m, ref_sigma_m), "resolvable_yaw": ok(slam_sigma_yaw_deg, ref_sigma_yaw_deg)}


def add_to_comparison(result: dict, covariances, valid, factor: float = FACTOR, run_id: str | None = None) -> dict:
    """reference_accuracy.compare's result with the reference's predicted sigma over its valid
    scans and, per method, the verdict beside its ratios. covariances None: verdicts null, a note."""
    ref = result["reference"]
    if covariances is None:
        ref["predicted_sigma_m"] = ref["predicted_sigma_yaw_deg"] = None
        for m in result["methods"].values():
            m.update(resolvable=None, resolvable_yaw=None)
        result.setdefault("notes", []).append(
            f"reference run {run_id}: no predicted error stored (made before the error model): run "
            "`refpath run mcl` again for the resolvable verdicts")
        return result
    C = np.asarray(covariances, np.float64)
    v = np.asarray(valid, bool)
    if len(v) != len(C):
        raise ValueError(f"reference run {run_id}: {len(C)} predicted covariances for {len(v)} poses")
    s_m, s_yaw = re_.rms_sigma(C, v)
    ref.update(predicted_sigma_m=s_m, predicted_sigma_yaw_deg=s_yaw, predicted_run=run_id, resolve_factor=factor)
    for m in result["methods"].values():
        m.update(verdict(m["rms_pos"], m["rms_yaw_deg"], s_m, s_yaw, factor))
    return result


def markdown(result: dict) -> str:
    """The verdict lines under the comparison table."""
    ref = result["reference"]
    if ref.get("predicted_sigma_m") is None:
        return ""
    f = ref["resolve_factor"]
    lines = [(f"reference's predicted error over its valid scans: {ref['predicted_sigma_m']:.3f} m, "
              f"{ref['predicted_sigma_yaw_deg']:.3f} deg (resolvable: a method's error >= {f:g}x that)")]
    for name, s in sorted(result["methods"].items(), key=lambda kv: kv[1]["rms_pos"]):
        def word(v):
            return "n/a" if v is None else ("resolvable" if v else "NOT resolvable")
        lines.append(f"- {name}: position {word(s['resolvable'])}, yaw {word(s['resolvable_yaw'])}")
    return "\n".join(lines) + "\n"


def score_verdicts(scores: dict, covariances, factor: float = FACTOR) -> dict:
    """Per method scored against the reference (paper_scores results with `ref_index` and
    `valid`): its sigma, the reference's predicted sigma over exactly the scans it was scored on,
    and the verdict. Methods whose scans fall outside the covariances are left out."""
    C = np.asarray(covariances, np.float64)
    out = {}
    for name, s in scores.items():
        if "ref_index" not in s or "valid" not in s:
            continue
        idx = np.asarray(s["ref_index"])[np.asarray(s["valid"], bool)]
        if len(idx) == 0 or idx.max() >= len(C):
            continue
        s_m, s_yaw = re_.rms_sigma(C[idx])
        out[name] = {"sigma_m": float(s["rms_pos"]), "sigma_yaw_deg": float(s["rms_yaw_deg"]),
                     "reference_sigma_m": s_m, "reference_sigma_yaw_deg": s_yaw, "n": len(idx),
                     **verdict(float(s["rms_pos"]), float(s["rms_yaw_deg"]), s_m, s_yaw, factor)}
    return out
