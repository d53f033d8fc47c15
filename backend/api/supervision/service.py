"""Supervision records: per (dataset, reference run, user) one annotation of labelled
scan ranges, moved through draft -> submitted -> approved | rejected.

Every change is a conditional UPDATE on the version the caller saw (optimistic lock)
and appends one event whose `seq` is the new version, so the event table is the exact,
append-only history: undo and redo are read from it and are themselves events.
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from ...db.base import utcnow
from ...db.models import Annotation, AnnotationEvent, DatasetRow, MaskRelease, TrajectoryRow, User
from ..errors import ApiError, bad_request, conflict, forbidden, not_found
from . import consensus as cons

RANGE_EVENTS = {"create", "update", "undo", "redo"}
# (from states) -> to state, per action
TRANSITIONS = {"submit": ({"draft"}, "submitted"), "approve": ({"submitted"}, "approved"),
               "reject": ({"submitted"}, "rejected"), "reopen": ({"submitted", "approved", "rejected"}, "draft")}
EDITABLE = {"draft", "rejected"}


def normalise_ranges(ranges: list[dict], n_scans: int) -> list[dict]:
    """Sorted, within 1..n_scans, not overlapping."""
    out = sorted((dict(r) for r in ranges), key=lambda r: (r["first"], r["last"]))
    for i, r in enumerate(out):
        if r["last"] > n_scans:
            raise bad_request(f"ranges[{i}] [{r['first']}, {r['last']}]: beyond the last scan {n_scans}", "ranges")
        if i and r["first"] <= out[i - 1]["last"]:
            p = out[i - 1]
            raise bad_request(f"ranges [{p['first']}, {p['last']}] and [{r['first']}, {r['last']}] overlap", "ranges")
    return out


def to_out(db: Session, a: Annotation, undo_redo_state: tuple[bool, bool] | None = None) -> dict:
    """The API view; `undo_redo_state` = (can_undo, can_redo) when the caller knows it
    (a write just made it), else it is replayed from the events."""
    if undo_redo_state is None:
        undo, redo = _stacks(db, a.id)
        undo_redo_state = bool(undo), bool(redo)
    user = db.get(User, a.user_id)  # usually in the session already (the caller)
    return {**{c: getattr(a, c) for c in ("id", "dataset_id", "trajectory_id", "user_id", "state", "version",
                                          "ranges", "reviewer_id", "review_comment", "created_at", "updated_at")},
            "username": user.username if user else "", "can_undo": undo_redo_state[0],
            "can_redo": undo_redo_state[1]}


def get_annotation(db: Session, annotation_id: int) -> Annotation:
    a = db.get(Annotation, annotation_id)
    if a is None:
        raise not_found(f"annotation {annotation_id}")
    return a


def get_annotation_and_n_scans(db: Session, annotation_id: int) -> tuple[Annotation, int]:
    """The annotation and its dataset's scan count in one query (the write path's only read)."""
    found = db.execute(sa.select(Annotation, DatasetRow.n_scans).join(DatasetRow, DatasetRow.id == Annotation.dataset_id)
                       .where(Annotation.id == annotation_id)).first()
    if found is None:
        raise not_found(f"annotation {annotation_id}")
    return found[0], found[1]


def reference_run(db: Session, ds: DatasetRow, trajectory_id: int) -> TrajectoryRow:
    t = db.get(TrajectoryRow, trajectory_id)
    if t is None or t.dataset_id != ds.id:
        raise not_found(f"trajectory {trajectory_id} of dataset {ds.name!r}")
    return t


def create(db: Session, user: User, ds: DatasetRow, trajectory_id: int, ranges: list[dict]) -> Annotation:
    reference_run(db, ds, trajectory_id)
    ranges = normalise_ranges(ranges, ds.n_scans)
    existing = db.scalar(sa.select(Annotation).where(Annotation.dataset_id == ds.id,
                                                     Annotation.trajectory_id == trajectory_id,
                                                     Annotation.user_id == user.id))
    if existing is not None:
        raise conflict("you already have an annotation of this run; update it", current=to_out(db, existing))
    a = Annotation(dataset_id=ds.id, trajectory_id=trajectory_id, user_id=user.id, ranges=ranges, version=1)
    db.add(a)
    try:
        db.flush()
    except sa.exc.IntegrityError:  # a concurrent create of the same (dataset, run, user)
        db.rollback()
        raise conflict("you already have an annotation of this run; update it") from None
    db.add(AnnotationEvent(annotation_id=a.id, user_id=user.id, seq=1, type="create",
                           payload={"before": [], "after": ranges}))
    db.commit()
    return a


def _apply(db: Session, a: Annotation, user: User, expected_version: int, event: str, payload: dict,
           **values) -> Annotation:
    """Write `values` if the row is still at `expected_version`, append the event; else 409."""
    new_version = expected_version + 1
    now = utcnow()
    ev = AnnotationEvent.__table__.c
    conn = db.connection()  # Core statements: no unit-of-work flush on the hot path
    upd = (sa.update(Annotation.__table__)
           .where(Annotation.__table__.c.id == a.id, Annotation.__table__.c.version == expected_version)
           .values(version=new_version, updated_at=now, **values))
    if conn.dialect.name == "postgresql":
        # One statement, one round trip: the event row is inserted from the UPDATE's
        # RETURNING, so it exists exactly when the conditional UPDATE matched.
        moved = upd.returning(Annotation.__table__.c.id).cte("moved")
        row = sa.select(moved.c.id, sa.cast(sa.literal(user.id), ev.user_id.type),
                        sa.cast(sa.literal(new_version), ev.seq.type), sa.cast(sa.literal(event), ev.type.type),
                        sa.cast(sa.literal(payload, ev.payload.type), ev.payload.type),
                        sa.cast(sa.literal(now, ev.created_at.type), ev.created_at.type))
        # (psycopg reports no rowcount for this form: the RETURNING row is the answer)
        ok = conn.execute(sa.insert(AnnotationEvent.__table__).from_select(
            ["annotation_id", "user_id", "seq", "type", "payload", "created_at"], row)
            .returning(ev.id)).first() is not None
    else:
        ok = conn.execute(upd).rowcount == 1
        if ok:
            conn.execute(sa.insert(AnnotationEvent.__table__).values(
                annotation_id=a.id, user_id=user.id, seq=new_version, type=event, payload=payload, created_at=now))
    if not ok:
        db.rollback()
        db.expire_all()
        current = db.get(Annotation, a.id)
        raise conflict(f"annotation {a.id} changed meanwhile: you sent version {expected_version}, "
                       f"it is at {current.version}; reload and apply your change again",
                       current=to_out(db, current))
    db.commit()
    # The row now holds exactly what was written: mirror it instead of reading it back.
    for k, v in {"version": new_version, "updated_at": now, **values}.items():
        set_committed_value(a, k, v)
    return a


def _check_version(db: Session, a: Annotation, version: int) -> None:
    # Checked before the state rules, so a stale client learns the current state first.
    if a.version != version:
        raise conflict(f"annotation {a.id} is at version {a.version}, you sent {version}; reload",
                       current=to_out(db, a))


def _owner_only(a: Annotation, user: User) -> None:
    if a.user_id != user.id:
        raise forbidden("only the annotation's author may change its ranges")


# An update pushes itself onto the undo stack and empties the redo stack (see _stacks),
# so after it the state is known without replaying the events.
AFTER_UPDATE = (True, False)


def update(db: Session, user: User, a: Annotation, version: int, ranges: list[dict], n_scans: int) -> Annotation:
    """Replace the ranges; afterwards the undo/redo state is AFTER_UPDATE."""
    _owner_only(a, user)
    _check_version(db, a, version)
    if a.state not in EDITABLE:
        raise conflict(f"annotation {a.id} is {a.state}; reopen it to edit", current=to_out(db, a))
    ranges = normalise_ranges(ranges, n_scans)
    return _apply(db, a, user, version, "update", {"before": a.ranges, "after": ranges,
                                                    "state_before": a.state}, ranges=ranges, state="draft")


def transition(db: Session, user: User, a: Annotation, action: str, version: int, comment: str = "") -> Annotation:
    sources, target = TRANSITIONS[action]
    if action in ("approve", "reject"):
        if user.role != "admin" and (user.role != "supervisor" or user.id == a.user_id):
            raise forbidden("approving or rejecting needs an admin or a second supervisor (not the author)")
    elif a.user_id != user.id and user.role != "admin":
        raise forbidden(f"only the author (or an admin) may {action} an annotation")
    _check_version(db, a, version)
    if a.state not in sources:
        raise conflict(f"cannot {action} an annotation that is {a.state}", current=to_out(db, a))
    values: dict = {"state": target}
    if action in ("approve", "reject"):
        values.update(reviewer_id=user.id, review_comment=comment)
    return _apply(db, a, user, version, action, {"from": a.state, "to": target, "comment": comment}, **values)


def events(db: Session, annotation_id: int) -> list[AnnotationEvent]:
    return list(db.scalars(sa.select(AnnotationEvent).where(AnnotationEvent.annotation_id == annotation_id)
                           .order_by(AnnotationEvent.seq)))


def _stacks(db: Session, annotation_id: int) -> tuple[list[AnnotationEvent], list[AnnotationEvent]]:
    """Undo and redo stacks replayed from the events (a new edit empties the redo stack)."""
    undo: list[AnnotationEvent] = []
    redo: list[AnnotationEvent] = []
    by_seq: dict[int, AnnotationEvent] = {}
    for e in events(db, annotation_id):
        by_seq[e.seq] = e
        if e.type in ("update",):
            undo.append(e)
            redo.clear()
        elif e.type == "undo":
            redo.append(by_seq[e.payload["target"]])
            undo.pop()
        elif e.type == "redo":
            undo.append(by_seq[e.payload["target"]])
            redo.pop()
    return undo, redo


def undo_redo(db: Session, user: User, a: Annotation, version: int, action: str) -> tuple[Annotation, tuple[bool, bool]]:
    """Undo or redo the last change of the ranges; returns the annotation and its
    (can_undo, can_redo) afterwards (known from the stacks replayed before the write)."""
    _owner_only(a, user)
    _check_version(db, a, version)
    if a.state not in EDITABLE:
        raise conflict(f"annotation {a.id} is {a.state}; reopen it to edit", current=to_out(db, a))
    undo, redo = _stacks(db, a.id)
    stack = undo if action == "undo" else redo
    if not stack:
        raise conflict(f"nothing to {action}", current=to_out(db, a))
    target = stack[-1]
    ranges = target.payload["before"] if action == "undo" else target.payload["after"]
    after = (len(undo) > 1, True) if action == "undo" else (True, len(redo) > 1)
    return _apply(db, a, user, version, action, {"target": target.seq, "before": a.ranges, "after": ranges},
                  ranges=ranges, state="draft"), after


# --- consensus and releases ---------------------------------------------------------------

def annotations_of_run(db: Session, ds: DatasetRow, trajectory_id: int, states: set[str]) -> list[Annotation]:
    return list(db.scalars(sa.select(Annotation).where(Annotation.dataset_id == ds.id,
                                                       Annotation.trajectory_id == trajectory_id,
                                                       Annotation.state.in_(sorted(states)))
                           .order_by(Annotation.id)))


def consensus_of(db: Session, ds: DatasetRow, trajectory_id: int, quorum: int, states: set[str]) -> dict:
    reference_run(db, ds, trajectory_id)
    anns = annotations_of_run(db, ds, trajectory_id, states)
    out = cons.consensus([a.ranges for a in anns], ds.n_scans, quorum)
    return {**out, "trajectory_id": trajectory_id, "states": sorted(states), "annotation_ids": [a.id for a in anns],
            "_annotations": anns}


def release(db: Session, user: User, ds: DatasetRow, trajectory_id: int, quorum: int, note: str,
            ranges: list[list[int]] | None = None) -> MaskRelease:
    """Freeze a new mask version: the consensus of the approved annotations (or, for an
    admin, explicitly given valid ranges)."""
    if ranges is not None:
        if user.role != "admin":
            raise forbidden("only an admin may release explicitly given ranges")
        reference_run(db, ds, trajectory_id)
        from ...algorithms.ranges import mask_from_ranges, ranges_from_mask

        try:
            mask = mask_from_ranges([tuple(r) for r in ranges], ds.n_scans)
        except (ValueError, TypeError) as e:
            raise bad_request(f"ranges: {e}", "ranges") from None
        valid = [list(r) for r in ranges_from_mask(mask)]
        sources, agreement = [], {"source": "explicit ranges by an admin"}
    else:
        c = consensus_of(db, ds, trajectory_id, quorum, {"approved"})
        if len(c["annotation_ids"]) < quorum:
            raise ApiError(409, f"quorum {quorum} needs at least {quorum} approved annotation(s); "
                                f"run {trajectory_id} has {len(c['annotation_ids'])}", "quorum")
        valid, agreement = c["ranges"], c["agreement"]
        sources = [{"id": a.id, "version": a.version, "user_id": a.user_id} for a in c["_annotations"]]
    for _attempt in range(3):  # two releases at once: the unique (dataset, version) decides
        version = (db.scalar(sa.select(sa.func.max(MaskRelease.version)).where(MaskRelease.dataset_id == ds.id))
                   or 0) + 1
        m = MaskRelease(dataset_id=ds.id, trajectory_id=trajectory_id, version=version, ranges=valid,
                        n_scans=ds.n_scans, frozen=True, quorum=quorum, source_annotations=sources,
                        agreement=agreement, note=note, created_by=user.id)
        db.add(m)
        try:
            db.commit()
            return m
        except sa.exc.IntegrityError:
            db.rollback()
    raise conflict("another release was made at the same time; try again")


def current_release(db: Session, ds: DatasetRow) -> MaskRelease | None:
    return db.scalar(sa.select(MaskRelease).where(MaskRelease.dataset_id == ds.id)
                     .order_by(MaskRelease.version.desc()).limit(1))
