"""A real `refpath serve` for browser tests and the UI benchmark: a temp REFPATH_DATA_DIR
holding a simulated dataset, a reference run registered as the MCL job would register it
(the jobs API is not there yet), users made with `refpath user add`."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
REFPATH = ROOT / ".venv" / "bin" / "refpath"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
PASSWORD = "correct horse battery"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def add_reference_run(data_dir: Path, dataset: str, run_id: str = "ui-ref", jump: tuple[int, int] | None = None,
                      seed: int = 0) -> None:
    """Store a reference path artifact: the truth plus small noise, optionally displaced by
    1.5 m over the 1-based scans `jump` (a localisation failure to be found and marked)."""
    from backend.store import Store

    store = Store(data_dir / "datasets")
    ds = store.read_dataset(dataset, parts=["truth"])
    poses = np.array(ds.truth.poses, dtype=np.float64)
    rng = np.random.default_rng(seed)
    poses[:, :2] += rng.normal(0.0, 0.03, (len(poses), 2))
    if jump is not None:
        poses[jump[0] - 1:jump[1], 0] += 1.5
    store.write_artifact(dataset, "mcl", run_id, {"poses": poses, "timestamps": np.asarray(ds.truth.timestamps)},
                         {"method": "mcl", "note": "truth + noise stand-in for an MCL run (UI tests)"},
                         overwrite=True)


def run_mcl(env: dict, data_dir: Path, dataset: str, run_id: str, scans: int | None = None) -> None:
    """A real MCL run (virtual 2D scans, particles, signals) stored as mcl/<run_id>
    (of the first `scans` scans only, when given)."""
    subprocess.run([str(REFPATH), "run", "mcl", dataset, "--run-id", run_id, "--quiet",
                    *(["--scans", str(scans)] if scans else [])], env=env, check=True, capture_output=True)


def register_trajectory(db_url: str, dataset: str, run_id: str = "ui-ref", kind: str = "reference",
                        method: str = "mcl") -> int:
    """The trajectory row the MCL job would write (the jobs API does not exist yet)."""
    import sqlalchemy as sa

    from backend.db import create_engine, session_scope
    from backend.db.models import DatasetRow, TrajectoryRow

    eng = create_engine(db_url)
    try:
        with session_scope(eng) as s:
            ds = s.scalar(sa.select(DatasetRow).where(DatasetRow.name == dataset))
            t = TrajectoryRow(dataset_id=ds.id, kind=kind, method=method, run_id=run_id,
                              artifact_path=f"mcl/{run_id}", n_poses=ds.n_scans, meta={})
            s.add(t)
            s.flush()
            return t.id
    finally:
        eng.dispose()


@dataclass
class Server:
    url: str
    data_dir: Path
    env: dict
    proc: subprocess.Popen
    trajectory_id: int
    db_url: str = ""

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def start_server(data_dir: Path, dataset_src: Path, users: dict[str, str], jump=(50, 60),
                 link: bool = False, log: Path | None = None, jobs: bool = False,
                 reference_run: str | None = None, database_url: str | None = None) -> Server:
    """Copy (or symlink, for big benchmark data) the dataset into data_dir, add the reference
    run and users, start the server and wait for it. `reference_run`: register that stored
    MCL artifact (mcl/<run>, a real run with virtual scans and particles) as the reference
    instead of the truth-plus-noise stand-in. `database_url`: an empty database for the
    server (e.g. PostgreSQL); default the SQLite file in data_dir."""
    target = data_dir / "datasets" / dataset_src.name
    target.parent.mkdir(parents=True, exist_ok=True)
    if not target.exists():
        if link:
            target.mkdir()
            for p in dataset_src.iterdir():
                (target / p.name).symlink_to(p.resolve())
        else:
            shutil.copytree(dataset_src, target)
    if reference_run is None:
        add_reference_run(data_dir, dataset_src.name, jump=jump)
    env = {**os.environ, "REFPATH_DATA_DIR": str(data_dir), "REFPATH_SCHEDULER": ""}
    env.pop("REFPATH_DATABASE_URL", None)
    if database_url:
        env["REFPATH_DATABASE_URL"] = database_url
    port = free_port()
    out = open(log, "wb") if log else subprocess.DEVNULL  # noqa: SIM115 (the server keeps writing to it)
    cmd = [str(REFPATH), "serve", "--port", str(port), "--log-level", "warning"] + ([] if jobs else ["--no-jobs"])
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while True:
        try:
            urllib.request.urlopen(url + "/api/health", timeout=2).read()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError(f"refpath serve did not come up (exit {proc.poll()}); see {log}") from None
            time.sleep(0.3)
    # The server has migrated the database: add the users side by side.
    adds = [subprocess.Popen([str(REFPATH), "user", "add", name, "--role", role, "--password", PASSWORD],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            for name, role in users.items()]
    for a in adds:
        _, err = a.communicate(timeout=120)
        if a.returncode:
            proc.kill()
            raise RuntimeError(f"refpath user add failed: {err.decode()[-500:]}")
    db_url = database_url or f"sqlite:///{(data_dir / 'refpath.db').resolve()}"
    traj = register_trajectory(db_url, dataset_src.name, run_id=reference_run or "ui-ref")
    return Server(url, data_dir, env, proc, traj, db_url)


def write_submission(data_dir: Path, dataset: str, path: Path, noise: float = 0.1, seed: int = 1) -> Path:
    """A TUM file of the truth plus noise: what a participant would upload."""
    from backend.algorithms.trajectory import Trajectory
    from backend.formats.trajectories import write_trajectory
    from backend.store import Store

    ds = Store(data_dir / "datasets").read_dataset(dataset, parts=["truth"])
    poses = np.array(ds.truth.poses, dtype=np.float64)
    poses[:, :2] += np.random.default_rng(seed).normal(0.0, noise, (len(poses), 2))
    write_trajectory(Trajectory(np.asarray(ds.truth.timestamps), poses, name="my-slam"), path)
    return path


def launch_browser(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def login(page, server: Server, username: str, dataset: str | None = None, hash_: str = "") -> None:
    page.goto(server.url + "/")
    page.fill("input[name=username]", username)
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_selector("[data-testid=whoami]")
    if dataset:
        page.goto(f"{server.url}/?page=workspace&ds={dataset}{hash_}")


if __name__ == "__main__":  # a manual server for looking at the UI
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="refpath-ui-"))
    srv = start_server(d, Path(sys.argv[1] if len(sys.argv) > 1 else "/work/sim-data/campus-mini"),
                       {"ann": "supervisor", "bob": "supervisor", "admin": "admin"}, log=d / "serve.log")
    print(srv.url, d, flush=True)
    try:
        srv.proc.wait()
    finally:
        srv.stop()
