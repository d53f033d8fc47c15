"""Load: 50 supervisors annotate the same dataset at once for 60 s against a real
`refpath serve` on PostgreSQL, while submitters upload trajectories to be scored. Verdict:
zero lost updates (every acknowledged write is the event of its version and the final
state is the replay of the events), conflicts answered 409, no 5xx, every submission scored.

Each supervisor works in two browser tabs on their own annotation, as the UI does: read the
annotation's version, save the ranges with it; on 409 re-read and save again. The two tabs
race, so conflicts are real. Submitter clients upload TUM trajectories in a loop and wait
for their score. The database is a throwaway `refpath_load_<pid>_<random>`, dropped at the end.

    .venv/bin/python -m bench reliability_load
    .venv/bin/python -m bench.reliability_load [--supervisors 50] [--tabs 2] [--seconds 60] [--think 0.5]
                                               [--submitters 2]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.bench_server import N_SCANS, pct, setup
from bench.reliability_faults import Server, bearer, check_annotations, load_average, throwaway_database


def _ms(xs: list[float]) -> dict:
    if not xs:
        return {"n": 0}
    ms = [x * 1000 for x in xs]
    return {"n": len(ms), "median_ms": round(statistics.median(ms), 1), "p95_ms": round(pct(ms, 95), 1),
            "max_ms": round(max(ms), 1)}


async def supervisors(base: str, tokens: list[str], aids: list[int], tabs: int, seconds: float, think: float,
                      log: list) -> None:
    import httpx

    deadline = time.monotonic() + seconds
    limits = httpx.Limits(max_connections=len(tokens) * tabs + 5, max_keepalive_connections=len(tokens) * tabs + 5)
    async with httpx.AsyncClient(base_url=base, timeout=60, limits=limits) as c:

        async def call(method: str, path: str, h: dict, op: str, aid: int, tag: str, **kw):
            t0 = time.monotonic()
            try:
                r = await c.request(method, path, headers=h, **kw)
                status = r.status_code
            except httpx.TransportError as e:
                r, status = None, f"transport:{type(e).__name__}"
            rec = {"aid": aid, "tag": tag, "op": op, "status": status, "t": t0, "dt": time.monotonic() - t0}
            if r is not None and r.status_code >= 500:
                rec["detail"] = r.text[:160]
            log.append(rec)  # one event loop: no lock needed
            return r, rec

        async def tab(token: str, aid: int, tag: str):
            h = bearer(token)
            rnd = random.Random(tag)
            version = None
            k = 0
            while time.monotonic() < deadline:
                if version is None:  # (re-)read the annotation, as the UI does on load and after a 409
                    r, _rec = await call("GET", f"/api/annotations/{aid}", h, "read", aid, tag)
                    if r is not None and r.status_code == 200:
                        version = r.json()["version"]
                    else:
                        await asyncio.sleep(0.2)
                    continue
                k += 1
                first = rnd.randint(2, N_SCANS - 150)
                ranges = [{"first": 1, "last": first - 1, "label": "valid", "comment": ""},
                          {"first": first, "last": first + rnd.randint(0, 100), "label": "invalid",
                           "comment": f"{tag} edit {k}"}]
                r, rec = await call("PUT", f"/api/annotations/{aid}", h, "write", aid, tag,
                                    json={"version": version, "ranges": ranges})
                rec.update(sent_version=version, ranges=ranges, version=None)
                if r is not None and r.status_code == 200:
                    rec["version"] = version = r.json()["version"]
                    await asyncio.sleep(think * rnd.uniform(0.5, 1.5))
                elif r is not None and r.status_code == 409:
                    version = None  # re-read, then save the edit again
                else:
                    version = None
                    await asyncio.sleep(0.5)

        await asyncio.gather(*(tab(t, a, f"sup{i}-tab{j}") for i, (t, a) in enumerate(zip(tokens, aids))
                               for j in range(tabs)))


def submitter(base: str, token: str, ds, idx: int, stop: threading.Event, out: list, lock: threading.Lock) -> None:
    import httpx

    from backend.algorithms.trajectory import Trajectory
    from backend.formats.trajectories import write_trajectory

    rng = np.random.default_rng(idx)
    h = {"Authorization": f"Bearer {token}", "Content-Type": "application/octet-stream"}
    with tempfile.TemporaryDirectory() as tmp, httpx.Client(base_url=base, timeout=60) as c:
        k = 0
        while not stop.is_set():
            k += 1
            poses = ds.truth.poses.copy()
            poses[:, :2] += np.cumsum(rng.normal(0, 0.05, (N_SCANS, 2)), axis=0)
            path = write_trajectory(Trajectory(ds.truth.timestamps, poses), Path(tmp) / f"s{idx}-{k}.tum", fmt="tum")
            t0 = time.monotonic()
            rec = {"status": None, "upload": None}
            try:
                r = c.post("/api/datasets/bench/submissions", headers=h, content=path.read_bytes(),
                           params={"method": f"load-{idx}-{k}", "filename": path.name})
                rec["upload"] = r.status_code
                if r.status_code in (200, 201, 202):
                    sid = r.json()["id"]
                    for _ in range(1200):  # at most ~2 min per submission
                        s = c.get(f"/api/submissions/{sid}", headers=h)
                        if s.status_code >= 500:
                            rec["poll_5xx"] = rec.get("poll_5xx", 0) + 1
                        elif s.json()["status"] in ("scored", "failed"):
                            rec["status"] = s.json()["status"]
                            rec["error"] = s.json().get("error")
                            if rec["status"] == "failed" and s.json().get("job_id"):
                                job = c.get(f"/api/jobs/{s.json()['job_id']}", headers=h)
                                if job.status_code == 200:
                                    rec["job_error"] = (job.json().get("error") or "")[-1500:]
                            break
                        time.sleep(0.1)
                else:
                    rec["error"] = r.text[:300]
            except httpx.TransportError as e:
                rec["upload"] = f"transport:{type(e).__name__}"
            rec["dt"] = time.monotonic() - t0
            with lock:
                out.append(rec)
            time.sleep(0.5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--supervisors", type=int, default=50)
    ap.add_argument("--tabs", type=int, default=2, help="concurrent tabs per supervisor (they race: 409s)")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--think", type=float, default=0.5, help="mean pause of a tab after a saved edit (s)")
    ap.add_argument("--submitters", type=int, default=2)
    args = ap.parse_args()

    import httpx

    out: dict = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_average_start": load_average(),
                 "supervisors": args.supervisors, "tabs": args.tabs, "seconds": args.seconds, "think_s": args.think,
                 "submitters": args.submitters}
    with tempfile.TemporaryDirectory(prefix="refpath-load-") as tmp, throwaway_database("refpath_load") as url:
        tokens, sub_token, ref_id, ds = setup(url, Path(tmp), args.supervisors)
        srv = Server(url, Path(tmp))
        try:
            srv.start()
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                aids = []
                for t in tokens:
                    r = c.post("/api/datasets/bench/annotations", headers=bearer(t),
                               json={"trajectory_id": ref_id, "ranges": []})
                    r.raise_for_status()
                    aids.append(r.json()["id"])
            log: list = []
            subs: list = []
            stop, lock = threading.Event(), threading.Lock()
            sub_threads = [threading.Thread(target=submitter, args=(srv.base, sub_token, ds, i, stop, subs, lock),
                                            daemon=True) for i in range(args.submitters)]
            t0 = time.monotonic()
            for th in sub_threads:
                th.start()
            asyncio.run(supervisors(srv.base, tokens, aids, args.tabs, args.seconds, args.think, log))
            stop.set()
            elapsed = time.monotonic() - t0
            for th in sub_threads:
                th.join(180)
            out["load_average_end"] = load_average()
        finally:
            srv.stop()
        check = check_annotations(url, log)
        # the final row is the last acknowledged write of its annotation (when every write was answered)
        import sqlalchemy as sa

        eng = sa.create_engine(url)
        with eng.connect() as conn:
            final = {r.id: (r.version, r.ranges) for r in conn.execute(sa.text("select id, version, ranges "
                                                                               "from annotations"))}
        eng.dispose()
    writes = [x for x in log if x["op"] == "write"]
    acked = [x for x in writes if x["status"] == 200]
    last_acked = {}
    for a in acked:
        if a["version"] > last_acked.get(a["aid"], (0, None))[0]:
            last_acked[a["aid"]] = (a["version"], a["ranges"])
    final_mismatch = [aid for aid, (v, rg) in last_acked.items() if final[aid] != (v, rg)]
    statuses: dict[str, int] = {}
    for x in log:
        statuses[f"{x['op']} {x['status']}"] = statuses.get(f"{x['op']} {x['status']}", 0) + 1
    errors = [x for x in log if x["status"] not in (200, 409)]
    five = [x for x in errors if isinstance(x["status"], int) and x["status"] >= 500]
    scored = [s for s in subs if s["status"] == "scored"]
    sub_bad = [s for s in subs if s["status"] != "scored"]
    out.update({
        "elapsed_s": round(elapsed, 1),
        "writes_per_s": round(len(acked) / elapsed, 1),
        "write_attempts": len(writes), "acknowledged": len(acked),
        "conflicts_409": sum(1 for x in writes if x["status"] == 409),
        "errors": len(errors), "errors_5xx": len(five), "responses": statuses,
        "error_details": sorted({str(x.get("detail") or x["status"]) for x in errors})[:5],
        "write_latency": _ms([x["dt"] for x in writes]),
        "acknowledged_write_latency": _ms([x["dt"] for x in acked]),
        "read_latency": _ms([x["dt"] for x in log if x["op"] == "read"]),
        "submissions": len(subs), "submissions_scored": len(scored),
        "submission_failures": [{k: s.get(k) for k in ("upload", "status", "error", "job_error")}
                                for s in sub_bad][:5],
        "submission_latency": _ms([s["dt"] for s in scored]),
        "lost_updates": check["lost"], "lost_examples": check["lost_examples"],
        "event_chain_broken": check["chain_broken"], "replay_mismatch": check["replay_mismatch"],
        "unacknowledged_but_committed": check["unacknowledged_but_committed"],
        "final_state_not_last_acknowledged": final_mismatch,
    })
    ok = (check["lost"] == 0 and not check["chain_broken"] and not check["replay_mismatch"]
          and not final_mismatch and not errors and not sub_bad and len(acked) > 0
          and (len(scored) > 0 or args.submitters == 0))
    out["verdict"] = "PASS" if ok else "FAIL"
    print(json.dumps(out, indent=2, default=str))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
