"""The demo's pass through the paper's supervision loop, so that a new user finds a released mask.

Two demo supervisors annotate the demo's MCL run from its suggested invalid ranges, submit, approve
each other's annotation, and the consensus is released as mask version 1, through the same service
functions the API calls. A user can still open a new review round in the UI (reopen, edit, release).
"""

from __future__ import annotations

import sqlalchemy as sa

SUPERVISORS = ("alice", "bob")
NOTE = "demo: the suggested invalid ranges, annotated by alice and bob and approved by each other"


def ranges_from_suggestion(suggested: list, n_scans: int) -> list[dict]:
    """Labelled ranges covering scans 1..n_scans: the suggested invalid ones, valid between them."""
    out, nxt = [], 1
    for first, last in sorted((int(a), int(b)) for a, b in suggested):
        first, last = max(first, nxt), min(last, n_scans)
        if first > last:
            continue
        if first > nxt:
            out.append({"first": nxt, "last": first - 1, "label": "valid", "comment": ""})
        out.append({"first": first, "last": last, "label": "invalid", "comment": "suggested by the MCL signals"})
        nxt = last + 1
    if nxt <= n_scans:
        out.append({"first": nxt, "last": n_scans, "label": "valid", "comment": ""})
    return out


def release_demo_mask(sessions, dataset: str) -> dict | None:
    """Annotate, review and release the dataset's newest MCL run; None when a mask exists already."""
    from ..api.auth.service import get_user
    from ..api.supervision import service as sup
    from ..db.models import DatasetRow, TrajectoryRow

    with sessions() as db:
        ds = db.scalar(sa.select(DatasetRow).where(DatasetRow.name == dataset))
        if ds is None or sup.current_release(db, ds) is not None:
            return None
        run = db.scalar(sa.select(TrajectoryRow).where(TrajectoryRow.dataset_id == ds.id,
                                                       TrajectoryRow.kind == "reference", TrajectoryRow.method == "mcl")
                        .order_by(TrajectoryRow.id.desc()).limit(1))
        if run is None:
            raise ValueError(f"dataset {dataset!r} has no MCL run to supervise")
        ranges = ranges_from_suggestion(run.meta.get("suggested_invalid") or [], ds.n_scans)
        users = [get_user(db, name) for name in SUPERVISORS]
        anns = {}
        for u in users:
            a = next((a for a in sup.annotations_of_run(db, ds, run.id, {"draft", "submitted", "approved", "rejected"})
                      if a.user_id == u.id), None) or sup.create(db, u, ds, run.id, ranges)
            if a.state == "draft":
                a = sup.transition(db, u, a, "submit", a.version)
            anns[u.username] = a
        for author, reviewer in ((users[0], users[1]), (users[1], users[0])):
            a = anns[author.username]
            if a.state == "submitted":
                anns[author.username] = sup.transition(db, reviewer, a, "approve", a.version,
                                                       "demo: checked against the suggested ranges")
        m = sup.release(db, users[0], ds, run.id, len(users), NOTE)
        return {"version": m.version, "trajectory_id": run.id, "ranges": m.ranges,
                "invalid": [[r["first"], r["last"]] for r in ranges if r["label"] == "invalid"]}
