"""`refpath ape`, `refpath rpe`, `refpath relations`, `refpath report`: scores on the command line."""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from ._common import err_console, parse_ranges, print_json, user_errors

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse", "n")
FORMATS_HELP = "tum|kitti|csv|frames|pose (default: detected from the file)"


def _stats(s: dict) -> dict:
    return {k: s[k] for k in STAT_KEYS}


def _print_stats(title: str, stats: dict, unit: str) -> None:
    typer.echo(title)
    for k in STAT_KEYS:
        v = stats[k]
        u = f"{unit}^2" if k == "sse" else unit
        typer.echo(f"  {k:>7}  {v}" if k == "n" else f"  {k:>7}  {v:.6f} {u}")


DEFAULT_MIN_MATCHED = 0.5  # metrics.MIN_MATCHED, not imported here: the command starts without numpy
MIN_MATCHED_HELP = ("least share of the shorter trajectory's poses the association must pair, else an error "
                    "(0 accepts any)")


def _print_counts(r: dict, what: str = "poses") -> None:
    typer.echo(f"{what}: {r['n']} scored; paired {r.get('n_matched', r['n'])} of the reference's {r['n_ref']} "
               f"and the estimate's {r['n_est']} poses")


@contextmanager
def _association_hint(by: str):
    """The CLI's way out of a too-thin association: the flags that change it."""
    from ..algorithms.metrics import AssociationError

    try:
        yield
    except AssociationError as e:
        other = "--by index" if by == "time" else "--by time"
        share = math.floor(100 * e.n_matched / max(min(e.n_ref, e.n_est), 1)) / 100  # down: the value must pass
        raise ValueError(f"{e} Try {other}, or --min-matched {share:g} to score these pairs anyway.") from None


def _read(path: Path, fmt: str | None):
    from ..formats.trajectories import read_trajectory

    return read_trajectory(path, fmt)


def register(app: typer.Typer) -> None:
    @app.command()
    def ape(
        ref: Annotated[Path, typer.Argument(help="reference trajectory file (or 3DTK folder)")],
        est: Annotated[Path, typer.Argument(help="estimated trajectory file (or 3DTK folder)")],
        ref_format: Annotated[str | None, typer.Option("--ref-format", help=FORMATS_HELP)] = None,
        est_format: Annotated[str | None, typer.Option("--est-format", help=FORMATS_HELP)] = None,
        align: Annotated[str, typer.Option("--align", help="start|se2|se3|sim3|none (start = the paper's way: "
                                           "move the estimate so that its first pose is the reference's)")] = "se3",
        by: Annotated[str, typer.Option("--by", help="associate poses by 'time' or scan 'index'")] = "time",
        max_diff: Annotated[float, typer.Option("--max-diff", help="max. time difference for association (s)")] = 0.01,
        n_to_align: Annotated[int, typer.Option("--n-to-align", help="use only the first N poses for Umeyama")] = -1,
        rotation: Annotated[bool, typer.Option("--rotation", help="also the rotation part (angle, degrees)")] = False,
        min_matched: Annotated[float, typer.Option("--min-matched", help=MIN_MATCHED_HELP)] = DEFAULT_MIN_MATCHED,
        as_json: Annotated[bool, typer.Option("--json", help="one JSON object on stdout")] = False,
    ) -> None:
        """Absolute pose error (evo's APE): translation part in metres, rotation angle in degrees."""
        from ..algorithms import metrics

        with user_errors(), _association_hint(by):
            r = metrics.ape(_read(ref, ref_format), _read(est, est_format), align, by, max_diff,
                            None if n_to_align < 0 else n_to_align, rotation=rotation, min_matched=min_matched)
        al = r["alignment"]
        out = dict(_stats(r["translation"]), n_ref=r["n_ref"], n_est=r["n_est"], unit="m", align=align,
                   scale=al["scale"], alignment_matrix=al["matrix"], max_diff=max_diff, by=by,
                   min_matched=min_matched)
        if rotation:
            out["rotation"] = dict(_stats(r["rotation_deg"]), unit="deg")
        if as_json:
            print_json(out)
            return
        _print_counts(r)
        _print_stats(f"APE, translation part ({align} alignment)", r["translation"], "m")
        if rotation:
            _print_stats("APE, rotation angle", r["rotation_deg"], "deg")

    @app.command()
    def rpe(
        ref: Annotated[Path, typer.Argument(help="reference trajectory")],
        est: Annotated[Path, typer.Argument(help="estimated trajectory")],
        ref_format: Annotated[str | None, typer.Option("--ref-format", help=FORMATS_HELP)] = None,
        est_format: Annotated[str | None, typer.Option("--est-format", help=FORMATS_HELP)] = None,
        delta: Annotated[float, typer.Option("--delta", help="pose distance of a pair")] = 1.0,
        delta_unit: Annotated[str, typer.Option("--delta-unit", help="frames|m")] = "frames",
        all_pairs: Annotated[bool, typer.Option("--all-pairs", help="every pair at that distance, not consecutive")] = False,
        align: Annotated[str, typer.Option("--align", help="start|se2|se3|sim3|none")] = "none",
        by: Annotated[str, typer.Option("--by", help="time|index")] = "time",
        max_diff: Annotated[float, typer.Option("--max-diff", help="max. time difference for association (s)")] = 0.01,
        min_matched: Annotated[float, typer.Option("--min-matched", help=MIN_MATCHED_HELP)] = DEFAULT_MIN_MATCHED,
        as_json: Annotated[bool, typer.Option("--json")] = False,
    ) -> None:
        """Relative pose error (evo's RPE): translation (m) and rotation angle (deg) of pose pairs."""
        from ..algorithms import metrics

        with user_errors(), _association_hint(by):
            r = metrics.rpe(_read(ref, ref_format), _read(est, est_format), delta, delta_unit, all_pairs,
                            align_method=align, by=by, max_diff=max_diff, min_matched=min_matched)
        # n counts pose pairs; n_matched the associated poses they come from
        out = dict(_stats(r["translation"]), n_matched=r["n_matched"], n_ref=r["n_ref"], n_est=r["n_est"], unit="m",
                   rotation=dict(_stats(r["rotation_deg"]), unit="deg"), delta=delta, delta_unit=delta_unit,
                   all_pairs=all_pairs, align=align, by=by, min_matched=min_matched)
        if as_json:
            print_json(out)
            return
        _print_counts(r, "pose pairs")
        _print_stats(f"RPE, translation part (delta {delta} {delta_unit})", r["translation"], "m")
        _print_stats("RPE, rotation angle", r["rotation_deg"], "deg")

    @app.command()
    def relations(
        log: Annotated[Path, typer.Argument(help="CARMEN log (.clf, .gz, .bz2): its timestamps and odometry")],
        relations_file: Annotated[Path, typer.Argument(metavar="RELATIONS", help="Kümmerle et al. relations file")],
        trajectory: Annotated[Path | None, typer.Option("--trajectory", help="score this trajectory "
                                                  "instead of the log's odometry")] = None,
        traj_format: Annotated[str | None, typer.Option("--traj-format", help=FORMATS_HELP)] = None,
        lookup: Annotated[str, typer.Option("--lookup", help="interpolate|nearest: the pose at t1, t2")] = "interpolate",
        max_diff: Annotated[float, typer.Option("--max-diff", help="for --lookup nearest (s)")] = 0.01,
        as_json: Annotated[bool, typer.Option("--json")] = False,
    ) -> None:
        """The relation metric of Kümmerle et al. 2009 for the log's odometry or a given trajectory."""
        from ..algorithms import metrics
        from ..formats.carmen import read_carmen, read_relations

        with user_errors():
            rel = read_relations(relations_file)
            if trajectory is None:
                lg = read_carmen(log)
                # The laser records carry the odometry pose at the scan's own timestamp, the
                # timestamps the relations refer to.
                traj = metrics.planar_trajectory(lg.laser_timestamps, lg.robot_poses, name="odometry")
                source = "log odometry (laser records)"
            else:
                traj = _read(trajectory, traj_format)
                source = str(trajectory)
            r = metrics.relation_errors(traj, rel, lookup=lookup, max_diff=max_diff)
        out = {k: v for k, v in r.items() if k not in ("trans_errors", "rot_errors_deg")}
        out["trajectory"] = source
        if as_json:
            print_json(out)
            return
        typer.echo(f"relations: {r['n']} scored ({r['n_skipped']} outside the trajectory), {source}")
        typer.echo(f"  translational error  {r['trans_mean']:.6f} ± {r['trans_std']:.6f} m")
        typer.echo(f"  rotational error     {r['rot_mean_deg']:.6f} ± {r['rot_std_deg']:.6f} deg")
        typer.echo(f"  squared translational {r['trans2_mean']:.6f} ± {r['trans2_std']:.6f} m^2")
        typer.echo(f"  squared rotational   {r['rot2_mean_deg2']:.6f} ± {r['rot2_std_deg2']:.6f} deg^2")

    @app.command()
    def report(
        dataset: Annotated[str, typer.Argument(help="dataset: store name or dataset folder")],
        out: Annotated[Path, typer.Option("--out", help="folder for the tables and figures")],
        wrap_yaw: Annotated[bool, typer.Option("--wrap-yaw/--no-wrap-yaw", help="yaw errors in [0, 180] deg, "
                                      "or followed continuously (the paper's maxima exceed 180)")] = True,
        valid: Annotated[str | None, typer.Option("--valid", help="supervised valid scan ranges of the MCL "
                                                  "reference, 1-based inclusive, e.g. 1-197,242-924")] = None,
        factor: Annotated[float, typer.Option("--factor", help="a method is resolvable when its error against "
                                              "the MCL reference is at least this x the reference's predicted "
                                              "error over the same scans (the paper: 10)")] = 10.0,
        reference: Annotated[str, typer.Option("--reference", help="the MCL reference path: mcl (the MCL "
                                               "estimates) or refined (of `refpath run mcl --refine`)")] = "mcl",
        as_json: Annotated[bool, typer.Option("--json", help="print the scores as one JSON object")] = False,
    ) -> None:
        """Score every trajectory of a dataset against its reference; write tables and plots."""
        from ..formats.report_files import write_report
        from ..runs import build_report

        with user_errors():
            mask = None
            if valid is not None:
                from ..algorithms.ranges import mask_from_ranges
                from ..store import resolve_dataset

                st, name = resolve_dataset(dataset)
                mask = mask_from_ranges(parse_ranges(valid, "--valid"), st.read_manifest(name).n_scans)
            rep = build_report(dataset, wrap_yaw=wrap_yaw, valid=mask, reference=reference, factor=factor,
                               progress=lambda msg: err_console.print(msg, highlight=False))
            verdicts = rep.reference_error
            written = write_report(rep, out)
        if as_json:
            print_json(dict(rep.summary(), files=[str(p) for p in written],
                            **({"reference_error": verdicts} if verdicts is not None else {})))
            return
        for p in written:
            typer.echo(str(p))
        for name, v in (verdicts or {}).get("methods", {}).items():
            word = {True: "resolvable", False: "NOT resolvable", None: "n/a"}
            err_console.print(f"{name}: {v['sigma_m']:.3f} m vs the reference's predicted {v['reference_sigma_m']:.3f} m"
                              f": {word[v['resolvable']]} (yaw: {word[v['resolvable_yaw']]})", highlight=False)

