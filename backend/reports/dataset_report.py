"""The report of a dataset: every trajectory scored against every reference, as tables and figures.

References: the exact truth of simulated data ("truth") and the supervised MCL reference
path when an MCL run is stored ("MCL", the paper's reference). Trajectories: the baselines
computed from the dataset's streams (Odometry, OdometryGyro, GPS; backend.algorithms.
baselines) and every stored run artifact that holds a `poses` array (SLAM strategies).
Tables I/II score them against each reference; Tables III/IV (the journal version's
reference validation) score the reference methods, MCL and the map ICP variants of
`refpath run map-icp` artifacts (`<variant>_poses` over `scan_index`, covered scans only),
against the other references.

Artifact convention (read by backend/runs.py): arrays `poses` ((n, 6) x y z roll pitch yaw, or (n, 3)
x y yaw; an MCL run's `estimates` (n, 3) serve too), optional `indices` (0-based scan
indices, default 0..n-1) and `timestamps` (default the scans' timestamps); meta may name the
method (`name` or `strategy`) and its frame (`frame`: "map" for paths already in the map
frame, which are then not moved; MCL runs are in the map frame). Paths in their own frame
are moved by the known start pose, as in the paper.

The paper's Figures 3 and 4 (`fig3-position-errors`, `fig4-yaw-errors`, first in the
report): every method's position and yaw error over the scan number against the paper's
reference, the MCL path (the exact truth when there is no MCL run), with the scans outside
its validity mask shaded. Their specs (the plotted data) are kept in Report.figure_specs.

The validity mask of the MCL reference, first found of: the `valid` argument (the
supervised ranges, e.g. from the CLI's --valid), an artifact of kind `supervision` with a
`valid` array, the MCL run's own `valid` array, the complement of its automatic
`suggested_invalid` (said so in the notes: not a human decision), else all scans.
"""

from __future__ import annotations

from collections.abc import Mapping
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
# The paper's Figures 3 and 4: file stem -> (what, the score's per-scan key).
PAPER_FIGURES = {"fig3-position-errors": ("position", "e_pos"), "fig4-yaw-errors": ("yaw", "e_yaw")}
PAPER_REFERENCE = "MCL"  # the paper's reference path; the exact truth stands in without an MCL run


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
    # file stem -> what an error figure plots (figures.ErrorFigureSpec), for checks and the summary
    figure_specs: dict[str, figures.ErrorFigureSpec] = field(default_factory=dict)
    # the reference's predicted error and each method's verdict (runs.build_report), None without one
    reference_error: dict | None = None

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
                "figures": sorted(self.figures), "notes": list(self.notes),
                "paper_figures": {stem: self.figure_specs[stem].summary() for stem in PAPER_FIGURES
                                  if stem in self.figure_specs}}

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


def score_all(reference: Reference, methods: Mapping[str, Trajectory], wrap_yaw: bool = True,
              start: metrics.StartPose | None = None) -> dict[str, dict]:
    """The paper's scores of each method; paths in their own frame are moved by the known
    `start` pose (metrics.paper_alignment), never by the reference's own first estimate."""
    out = {}
    for name, t in methods.items():
        try:
            out[name] = metrics.paper_scores(reference.trajectory, t, reference.valid, wrap_yaw=wrap_yaw,
                                             by="index", start=start)
        except ValueError as e:  # no common scans: say so in the notes, keep the others
            out[name] = {"error": str(e)}
    return out


def assemble(dataset: str, refs: list[Reference], methods: Mapping[str, Trajectory], segments=None,
             validation: Mapping[str, Trajectory] | None = None, wrap_yaw: bool = True,
             start: metrics.StartPose | None = None, titles: Mapping[str, str] | None = None) -> Report:
    """Scores, tables and figures from in-memory trajectories (no store needed).

    titles: reference name -> how captions and figure titles name it (e.g. "MCL" -> "MCL refined"
    for `--reference refined`); the scores, table and figure stems keep the name."""
    rep = Report(dataset, {})
    title = dict(titles or {})
    rep.notes.append("alignment: " + (f"paths in their own frame moved by the known start pose ({start.source})"
                                      if start is not None else
                                      f"no start pose known: paths in their own frame moved by an SE(2) fit on "
                                      f"the first {metrics.N_FIRST_ALIGN} valid reference poses (se2-first)"))
    col = figures.colours(list(methods))  # one colour per method in every figure
    for ref in refs:
        # A reference is not scored against itself.
        ms = {k: v for k, v in methods.items() if k != ref.name}
        sc = score_all(ref, ms, wrap_yaw, start)
        for k in [k for k, v in sc.items() if "error" in v]:
            rep.notes.append(f"{k} vs {ref.name}: {sc.pop(k)['error']}")
        rep.scores[ref.name] = sc
        slug = tables._slug(ref.name)
        name = title.get(ref.name, ref.name)
        scope = _scope(ref, refs)
        rep.tables[f"table1-position-{slug}"] = tables.position_table(sc, name + scope, extended=True)
        rep.tables[f"table2-orientation-{slug}"] = tables.orientation_table(sc, name + scope, extended=True)
        idx = ref.trajectory.indices

        def num(s, idx=idx):  # 1-based scan numbers of the scored reference poses
            return ranges.scan_number(idx[s["ref_index"]] if idx is not None else s["ref_index"])

        specs = {
            f"fig-position-errors-{slug}": figures.error_spec(
                {k: (num(s), s["e_pos"]) for k, s in sc.items()}, ref.invalid_ranges,
                "position error [m]", f"Position errors (Euclidean distance to {name})", col, name),
            f"fig-orientation-errors-{slug}": figures.error_spec(
                {k: (num(s), np.degrees(s["e_yaw"])) for k, s in sc.items()}, ref.invalid_ranges,
                "orientation error [deg]", f"Orientation errors against {name}", col, name),
        }
        for stem, spec in specs.items():
            rep.figure_specs[stem] = spec
            rep.figures[stem] = figures.draw_error_figure(spec)
        paths = {name: ref.trajectory.xyz[:, :2], **{k: s["aligned_xy"] for k, s in sc.items()}}
        rep.figures[f"fig-trajectories-{slug}"] = figures.trajectory_figure(
            segments, paths, reference=name, title=f"Trajectories over the building map ({name})",
            colour_of=col)
        same = _truth_over_valid_scans(ref, refs)
        if same is not None:  # the truth's tables again, over exactly the scans the MCL tables score
            sc_v = {k: v for k, v in score_all(same, ms, wrap_yaw, start).items() if "error" not in v}
            key = f"{ref.name} ({PAPER_REFERENCE} valid scans)"
            rep.scores[key] = sc_v
            what = (f"{name}, over the {int(same.valid.sum())} scans valid in {title.get(PAPER_REFERENCE, PAPER_REFERENCE)}"
                    f" (the scans of the tables against it)")
            rep.tables[f"table1-position-{slug}-{tables._slug(PAPER_REFERENCE)}-valid"] = tables.position_table(
                sc_v, what, extended=True)
            rep.tables[f"table2-orientation-{slug}-{tables._slug(PAPER_REFERENCE)}-valid"] = tables.orientation_table(
                sc_v, what, extended=True)
    paper_figures(rep, refs, methods, title)
    # Tables III/IV (journal version): the reference methods (MCL, map ICP variants) scored
    # against each other reference: map ICP against MCL, and everything against exact truth.
    for ref in refs:
        vs = {k: v for k, v in (validation or {}).items() if k != ref.name}
        sc = {k: v for k, v in score_all(ref, vs, wrap_yaw, start).items() if "error" not in v}
        if sc:
            slug = tables._slug(ref.name)
            rep.scores[f"{ref.name} (reference validation)"] = sc
            t3, t4 = tables.validation_tables(sc, ref.name)
            rep.tables[f"table3-validation-position-{slug}"] = t3
            rep.tables[f"table4-validation-orientation-{slug}"] = t4
    return rep


def _scope(ref: Reference, refs: list[Reference]) -> str:
    """How many scans a reference's tables score: said beside the truth's all-scan tables when an
    MCL reference scores fewer, so that the two are not read side by side as like for like."""
    if _truth_over_valid_scans(ref, refs) is None:
        return ""
    return f", all {len(ref.valid)} scans"


def _truth_over_valid_scans(ref: Reference, refs: list[Reference]) -> Reference | None:
    """The truth restricted to the scans valid in the MCL reference (carried by scan index, as
    reference_accuracy.compare does); None for other references or when MCL masks no scan out."""
    mcl = next((r for r in refs if r.name == PAPER_REFERENCE), None)
    if ref.name != "truth" or mcl is None or mcl.valid.all():
        return None
    m_idx = mcl.trajectory.indices if mcl.trajectory.indices is not None else np.arange(len(mcl.valid))
    t_idx = ref.trajectory.indices if ref.trajectory.indices is not None else np.arange(len(ref.valid))
    keep = np.isin(np.asarray(t_idx), np.asarray(m_idx)[mcl.valid]) & ref.valid
    return Reference(ref.name, ref.trajectory, keep)


def add_reference_error(rep: Report, verdicts: Mapping[str, dict], factor: float, reference: str = PAPER_REFERENCE,
                        run_id: str | None = None) -> None:
    """The reference's predicted error and the resolvable verdicts (reference_error.score_verdicts,
    docs/reference-error.md "Every score carries it") as columns of the tables against it."""
    slug = tables._slug(reference)
    word = {True: "yes", False: "NOT resolvable", None: "n/a"}
    for stem, what, sig, ref_sig, ok in ((f"table1-position-{slug}", "position", "sigma_m", "reference_sigma_m",
                                          "resolvable"),
                                         (f"table2-orientation-{slug}", "yaw", "sigma_yaw_deg",
                                          "reference_sigma_yaw_deg", "resolvable_yaw")):
        t = rep.tables.get(stem)
        if t is None:
            continue
        cols = tables.reference_error_columns(what, factor)
        t.columns = t.columns[:2] + cols + t.columns[2:]
        for row in t.rows:
            v = verdicts.get(row["method"])
            if v is None:
                continue
            ratio = v[sig] / v[ref_sig] if v[ref_sig] > 0 else float("nan")
            row.update({cols[0].key: v[ref_sig], cols[1].key: ratio, cols[2].key: word[v[ok]]})
        t.notes.append(f"ref. predicted: the reference's own predicted error (RMS of its per-scan covariances"
                       f"{'' if run_id is None else f' of run {run_id}'}) over the scans each method is scored on; "
                       f"resolvable: the method's error is at least {factor:g}x that, so the score measures the "
                       "method rather than the reference (docs/reference-error.md).")


def paper_figures(rep: Report, refs: list[Reference], methods: Mapping[str, Trajectory],
                  titles: Mapping[str, str] | None = None) -> None:
    """The paper's Figures 3 and 4 against the paper's reference (MCL, else the first one, the
    truth): every method scored against it on one position-error and one yaw-error plot over
    the scan number, the scans outside its mask shaded; first among the report's figures."""
    ref = next((r for r in refs if r.name == PAPER_REFERENCE), refs[0] if refs else None)
    if ref is None or ref.name not in rep.scores:
        return
    sc = rep.scores[ref.name]
    name = (titles or {}).get(ref.name, ref.name)
    col = figures.colours(list(methods))  # the colours of the report's other figures
    idx = ref.trajectory.indices

    def num(s):  # 1-based scan numbers of the scored reference poses
        return ranges.scan_number(idx[s["ref_index"]] if idx is not None else s["ref_index"])

    shaded = ", ".join(f"{a}-{b}" for a, b in ref.invalid_ranges) or "none"
    made = {}
    for number, (stem, (what, key)) in enumerate(PAPER_FIGURES.items(), start=3):
        yaw = what == "yaw"
        spec = figures.error_spec(
            {k: (num(s), np.degrees(s[key]) if yaw else s[key]) for k, s in sc.items()}, ref.invalid_ranges,
            "yaw error [deg]" if yaw else "position error [m]",
            f"Fig. {number}: {what} errors of every method against {name}", col, name)
        rep.figure_specs[stem] = spec
        made[stem] = figures.draw_error_figure(spec)
        rep.notes.append(f"Figure {number} ({stem}.png, .svg): the {what} error of {len(spec.series)} method(s) "
                         f"against {name} over the scan number; scans outside its mask shaded: {shaded}")
    rep.figures = {**made, **rep.figures}


# --------------------------------------------------------------------------- the stored runs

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
    start: metrics.StartPose | None = None  # the dataset's known start pose
