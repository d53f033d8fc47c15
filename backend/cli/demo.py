"""`refpath demo`: demo accounts, the simulated campus, every pipeline as a job, then the UI.

What `make demo` runs. The pipelines go through the same job system as the server
(rows in the database, executed on a Dask LocalCluster), so the UI shows them as any
other job; the demo only waits for them and prints what they made.
"""

from __future__ import annotations

import time

import typer

from ..pipelines.slam import BASELINES, STRATEGIES
from ._common import err_console, fail
from ._demo_supervision import release_demo_mask

# Demo accounts: (username, role, password). Printed at start; change them for real use.
DEMO_ACCOUNTS = (
    ("admin", "admin", "refpath-admin"),
    ("alice", "supervisor", "refpath-alice"),
    ("bob", "supervisor", "refpath-bob"),
    ("carol", "submitter", "refpath-carol"),
    ("dave", "viewer", "refpath-dave"),
)
PIPELINES = BASELINES + STRATEGIES  # the baselines first: they are quick and show in the UI at once


def ensure_accounts(sessions) -> list[tuple[str, str, str, bool]]:
    """Create the demo accounts that are missing; returns (user, role, password, created)."""
    from ..api.auth import service

    out = []
    with sessions() as db:
        for username, role, password in DEMO_ACCOUNTS:
            exists = service.get_user(db, username) is not None
            if not exists:
                service.create_user(db, username, role, password)
            out.append((username, role, password, not exists))
        db.commit()
    return out


def wait_for(sessions, job_ids: dict[str, int], poll_s: float = 0.5) -> dict[str, object]:
    """Show one progress bar per job until all have ended; return the Job rows by label."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ..db.models import Job

    ended = {}
    with Progress(TextColumn("{task.description:<16}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TextColumn("{task.fields[msg]}"), TimeElapsedColumn(), console=err_console) as bar:
        tasks = {label: bar.add_task(label, total=1.0, msg="queued") for label in job_ids}
        while len(ended) < len(job_ids):
            with sessions() as db:
                for label, jid in job_ids.items():
                    if label in ended:
                        continue
                    job = db.get(Job, jid)
                    bar.update(tasks[label], completed=job.progress or 0.0, msg=(job.message or job.status)[:48])
                    if job.status in ("succeeded", "failed", "cancelled"):
                        db.expunge(job)
                        ended[label] = job
                        bar.update(tasks[label], completed=1.0 if job.status == "succeeded" else job.progress,
                                   msg=job.status if job.status != "failed" else f"failed: {job.error}"[:60])
            time.sleep(poll_s)
    return ended


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(full: bool = typer.Option(False, "--full", help="the paper-scale campus (924 scans) instead of "
                                                             "campus-mini (about 120 scans)"),
             seed: int = typer.Option(0, help="seed of the simulation"),
             scans: int = typer.Option(None, help="simulate only the first N scans (a quick look; the dataset is "
                                                  "then named WORLD-N)"),
             host: str = typer.Option(None, help="address to serve on (default: settings, 127.0.0.1)"),
             port: int = typer.Option(None, help="port (default: settings, 8000)"),
             serve: bool = typer.Option(True, "--serve/--no-serve", help="serve the UI when the pipelines are done"),
             rerun: bool = typer.Option(False, "--rerun", help="run the pipelines again even if results exist")) -> None:
        """Create the demo accounts, simulate the campus if missing, run every pipeline as a job
        (baselines, MCL reference, map ICP, the four SLAM strategies, scores against truth), then serve the UI."""
        import sqlalchemy as sa

        from ..api.datasets.service import sync_datasets
        from ..db import create_engine, migrate, session_factory
        from ..db.models import DatasetRow, TrajectoryRow
        from ..jobs import service as jobs
        from ..jobs.executor import JobExecutor
        from ..settings import get_settings
        from ..store import Store

        on_dataset = DatasetRow.id == TrajectoryRow.dataset_id
        s = get_settings()
        world = "campus" if full else "campus-mini"
        name = world if scans is None else f"{world}-{scans}"
        s.data_dir.mkdir(parents=True, exist_ok=True)
        url = s.effective_database_url
        migrate.upgrade(url)
        engine = create_engine(url)
        sessions = session_factory(engine)
        store = Store(s.datasets_dir)

        err_console.print(f"[bold]refpath demo[/] — data in {s.data_dir.resolve()}, database {url}")
        for username, role, password, created in ensure_accounts(sessions):
            err_console.print(f"  account [cyan]{username:<6}[/] {role:<10} password [green]{password}[/]"
                              + ("" if created else "  (existed)"))

        executor = JobExecutor(url, s).start()
        try:
            def run(label_params: dict[str, tuple[str, dict]]) -> dict:
                with sessions() as db:
                    ids = {label: jobs.create_job(db, kind, params).id for label, (kind, params) in label_params.items()}
                for jid in ids.values():
                    executor.submit(jid)
                done = wait_for(sessions, ids)
                failed = {k: j.error for k, j in done.items() if j.status != "succeeded"}
                if failed:
                    fail("demo jobs failed: " + "; ".join(f"{k}: {e}" for k, e in failed.items()))
                return {k: j.result or {} for k, j in done.items()}

            if not store.exists(name):
                err_console.print(f"simulating [bold]{name}[/] (seed {seed}) ...")
                run({f"simulate {name}": ("simulate", {"world": world, "seed": seed, "n_scans": scans, "name": name})})
            with sessions() as db:
                sync_datasets(db, store)
                have = set(db.scalars(sa.select(TrajectoryRow.method).join(DatasetRow, on_dataset)
                                      .where(DatasetRow.name == name)))
            todo = {}
            if rerun or "mcl" not in have:
                todo["mcl"] = ("mcl", {"dataset": name})
            for strategy in PIPELINES:
                if rerun or strategy not in have:
                    todo[strategy] = ("slam", {"dataset": name, "strategy": strategy})
            results = run(todo) if todo else {}
            err_console.print(f"pipelines: {len(results)} run, {len(PIPELINES) + 1 - len(results)} already there")
            if rerun or not store.list_artifacts(name, "map-icp"):
                # Validates the reference just made: after the MCL job, not beside it.
                mi = run({"map-icp": ("map-icp", {"dataset": name})})["map-icp"]
                for variant, entry in mi.get("variants", {}).items():
                    d = entry["vs_mcl"]
                    err_console.print(f"  {variant} map ICP vs MCL: sigma {d['sigma_m']:.3f} m, max {d['max_m']:.3f} m, "
                                      f"yaw {d['sigma_yaw_deg']:.2f} deg over {entry['covered']} scans")

            with sessions() as db:
                rows = db.scalars(sa.select(TrajectoryRow).join(DatasetRow, on_dataset)
                                  .where(DatasetRow.name == name, TrajectoryRow.kind.in_(("reference", "slam", "baseline")))
                                  .order_by(TrajectoryRow.id)).all()
                latest = {r.method: r.id for r in rows}
            scored = run({f"score {m}": ("score", {"trajectory_id": tid, "against": "truth"})
                          for m, tid in latest.items()})
            _print_scores(name, scored, "against the simulated truth (all scans)")
            released = release_demo_mask(sessions, name)
            if released is not None:
                err_console.print(f"supervision: alice and bob annotated MCL run {released['trajectory_id']} "
                                  f"(invalid {released['invalid'] or 'none'}), approved each other, "
                                  f"released mask version {released['version']}")
            scored = run({f"score {m}": ("score", {"trajectory_id": tid, "against": "reference"})
                          for m, tid in latest.items() if m != "mcl"})
            _print_scores(name, scored, "against the released MCL reference (valid scans)")
        finally:
            if not serve:
                executor.close()
        if serve:
            import uvicorn

            from ..api.app import ApiConfig, create_app

            h, p = host or s.host, port or s.port
            err_console.print(f"\nserving the UI at [bold]http://{h}:{p}/[/] — log in with an account above; Ctrl+C stops")
            try:
                uvicorn.run(create_app(s, ApiConfig(executor=executor, score_in_subprocess=s.score_process,
                                                    build_routes_on_start=True)), host=h, port=p, log_level="warning")
            finally:
                executor.close()


def _print_scores(world: str, scored: dict, against: str) -> None:
    """The score table; against the released reference also the reference's predicted sigma
    over each score's scans and the verdict (resolvable: the error is >= 10x that)."""
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=f"{world}: the paper's metric {against}")
    # Against the truth a score has no reference, so its verdict fields are null: no columns then.
    verdicts = any(res.get("scores", {}).get("reference_sigma_m") is not None for res in scored.values())
    cols = ["method", "sigma [m]", "e_max [m]", "sigma_theta [deg]", "e_theta_max [deg]", "n"]
    if verdicts:
        cols += ["ref sigma [m]", "ref sigma_theta [deg]", "verdict (position / yaw)"]
    for col in cols:  # escaped: rich would take "[m]" for markup and drop the units
        t.add_column(escape(col), justify="right" if col not in ("method", "verdict (position / yaw)") else "left")
    for label, res in scored.items():
        sc = res.get("scores", {})
        # A score over no valid scan has null figures (n/a), not a crash.
        row = [label.removeprefix("score "), _num(sc.get("rms_pos"), 3), _num(sc.get("max_pos"), 3),
               _num(sc.get("rms_yaw_deg"), 2), _num(sc.get("max_yaw_deg"), 2), str(sc.get("n", ""))]
        if verdicts:
            row += [_num(sc.get("reference_sigma_m"), 3), _num(sc.get("reference_sigma_yaw_deg"), 3),
                    f"{_verdict(sc.get('resolvable'))} / {_verdict(sc.get('resolvable_yaw'))}"]
        t.add_row(*row)
    # Redirected to a log, rich would squeeze the nine columns into 80 and cut every label.
    width = err_console.width
    if not err_console.is_terminal:
        err_console.width = max(width, 170)
    try:
        err_console.print(t)
    finally:
        err_console.width = width
    if verdicts:
        factor = next((res["scores"]["resolve_factor"] for res in scored.values()
                       if res.get("scores", {}).get("resolve_factor") is not None), None)
        err_console.print("  verdict: resolvable when the error is at least "
                          f"{'the factor' if factor is None else f'{factor:g}x'} the reference's predicted sigma over "
                          "the same scans; not resolvable: the score is mostly the reference's own error")


def _num(v, digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _verdict(v) -> str:
    """A score's verdict; n/a where the reference run has no predicted error (made before the model)."""
    return "n/a" if v is None else ("resolvable" if v else "not resolvable")
