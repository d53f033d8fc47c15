"""Supervision records: per (dataset, reference run, user) one annotation of labelled
scan ranges, moved through draft -> submitted -> approved | rejected.

Every change is a conditional UPDATE on the version the caller saw (optimistic lock)
and appends one event whose `seq` is the new version, so the event table is the exact,
append-only history: undo and redo are read from it and are themselves events.
"""

from __future__ import annotations

import functools
from datetime import UTC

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


_AN, _EV = Annotation.__table__, AnnotationEvent.__table__
_EVENT_COLUMNS = ("annotation_id", "user_id", "seq", "type", "payload", "created_at")


@functools.lru_cache(maxsize=64)
def _write_statements(dialect, keys: tuple[str, ...]) -> tuple[sa.TextClause, sa.TextClause | None]:
    """The conditional UPDATE of `keys` and its event INSERT, as typed text statements
    made once per dialect and set of columns: building and cache-keying the equivalent
    Core expression on every write cost more CPU than the database's work (profiled)."""
    sets = ("version", "updated_at", *keys)
    update = (f"UPDATE {_AN.name} SET {', '.join(f'{k} = :{k}' for k in sets)} "
              "WHERE id = :annotation_id AND version = :expected_version")
    binds = [sa.bindparam(k, type_=_AN.c[k].type) for k in sets]
    binds += [sa.bindparam("annotation_id", type_=sa.Integer), sa.bindparam("expected_version", type_=sa.Integer)]
    ev_binds = [sa.bindparam(k, type_=_EV.c[k].type) for k in _EVENT_COLUMNS[1:]]
    if dialect.name == "postgresql":
        # One statement, one round trip: the event row is inserted from the UPDATE's
        # RETURNING, so it exists exactly when the conditional UPDATE matched.
        casts = ", ".join(f"CAST(:{k} AS {_EV.c[k].type.compile(dialect=dialect)})" for k in _EVENT_COLUMNS[1:])
        sql = (f"WITH moved AS ({update} RETURNING id) INSERT INTO {_EV.name} ({', '.join(_EVENT_COLUMNS)}) "
               f"SELECT id, {casts} FROM moved RETURNING id")
        return sa.text(sql).bindparams(*binds, *ev_binds), None
    insert = (f"INSERT INTO {_EV.name} ({', '.join(_EVENT_COLUMNS)}) "
              f"VALUES ({', '.join(':' + k for k in _EVENT_COLUMNS)})")
    return (sa.text(update).bindparams(*binds),
            sa.text(insert).bindparams(sa.bindparam("annotation_id", type_=sa.Integer), *ev_binds))


def _write(db: Session, annotation_id: int, user_id: int, expected_version: int, event: str, payload: dict,
           now, values: dict) -> bool:
    """The conditional UPDATE (still at `expected_version`?) and its event, no
    unit-of-work flush; True when it matched."""
    conn = db.connection()
    keys = tuple(sorted(values))
    update, insert = _write_statements(conn.dialect, keys)
    params = {**values, "version": expected_version + 1, "updated_at": now, "annotation_id": annotation_id,
              "expected_version": expected_version, "user_id": user_id, "seq": expected_version + 1,
              "type": event, "payload": payload, "created_at": now}
    if insert is None:  # PostgreSQL (psycopg reports no rowcount for this form: the RETURNING row is the answer)
        return conn.execute(update, params).first() is not None
    if conn.execute(update, params).rowcount != 1:
        return False
    conn.execute(insert, params)
    return True


def _changed_meanwhile(db: Session, annotation_id: int, expected_version: int) -> ApiError:
    db.rollback()
    db.expire_all()
    current = db.get(Annotation, annotation_id)
    return conflict(f"annotation {annotation_id} changed meanwhile: you sent version {expected_version}, "
                    f"it is at {current.version}; reload and apply your change again", current=to_out(db, current))


def _apply(db: Session, a: Annotation, user: User, expected_version: int, event: str, payload: dict,
           **values) -> Annotation:
    """Write `values` if the row is still at `expected_version`, append the event; else 409."""
    now = utcnow()
    if not _write(db, a.id, user.id, expected_version, event, payload, now, values):
        raise _changed_meanwhile(db, a.id, expected_version)
    db.commit()
    # The row now holds exactly what was written: mirror it instead of reading it back.
    for k, v in {"version": expected_version + 1, "updated_at": now, **values}.items():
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


_COLUMNS = ("id", "dataset_id", "trajectory_id", "user_id", "state", "version", "ranges", "reviewer_id",
            "review_comment", "created_at", "updated_at")


@functools.cache
def _read_statement() -> sa.TextualSelect:
    """The annotation's columns and its dataset's scan count (made once, as `_write_statements`)."""
    ds = DatasetRow.__table__
    return (sa.text(f"SELECT {', '.join('a.' + c for c in _COLUMNS)}, d.n_scans FROM {_AN.name} a "
                    f"JOIN {ds.name} d ON d.id = a.dataset_id WHERE a.id = :annotation_id")
            .bindparams(sa.bindparam("annotation_id", type_=sa.Integer))
            .columns(*(_AN.c[c] for c in _COLUMNS), ds.c.n_scans))


def update_ranges(sessions, user, annotation_id: int, version: int, ranges: list[dict]) -> dict:
    """Replace the ranges (the author only; `version` must be the current one) and return
    the API view (the hot path: on PostgreSQL straight through the driver)."""
    engine = sessions.kw["bind"]
    if engine.dialect.name == "postgresql":
        out = _update_ranges_pg(engine, user, annotation_id, version, ranges)
        if out is not None:
            return out
    return _update_ranges(sessions, user, annotation_id, version, ranges)


def _pg_sql() -> tuple[str, str]:
    ds = DatasetRow.__table__.name
    read = (f"SELECT {', '.join('a.' + c for c in _COLUMNS)}, d.n_scans FROM {_AN.name} a "
            f"JOIN {ds} d ON d.id = a.dataset_id WHERE a.id = %(annotation_id)s")
    write = (f"WITH moved AS (UPDATE {_AN.name} SET version = %(version)s::integer, "
             "updated_at = %(now)s::timestamptz, ranges = %(ranges)s::json, state = %(state)s::text "
             "WHERE id = %(annotation_id)s::integer AND version = %(expected_version)s::integer RETURNING id) "
             f"INSERT INTO {_EV.name} ({', '.join(_EVENT_COLUMNS)}) SELECT id, %(user_id)s::integer, "
             "%(version)s::integer, %(type)s::text, %(payload)s::json, %(now)s::timestamptz FROM moved RETURNING id")
    return read, write


_PG_READ, _PG_WRITE = _pg_sql()


def _update_ranges_pg(engine, user, annotation_id: int, version: int, ranges: list[dict]) -> dict | None:
    """`_update_ranges` on PostgreSQL through the pooled psycopg connection itself: the
    same read, conditional write with its event (one statement) and commit, without
    SQLAlchemy's per-statement work, which cost more CPU than the database's (profiled).
    Only the success path: anything else (not found, not the author, a version or state
    conflict, a concurrent writer) returns None and the caller takes the general path,
    which re-reads and answers exactly as every other change does."""
    from psycopg import InterfaceError as DriverInterfaceError
    from psycopg import OperationalError as DriverOperationalError
    from psycopg.types.json import Json

    raw = engine.raw_connection()  # down database: SQLAlchemy's OperationalError, a 503
    try:
        conn = raw.driver_connection
        try:
            with conn.cursor() as cur:
                row = cur.execute(_PG_READ, {"annotation_id": annotation_id}).fetchone()
                if row is None:
                    return None
                found = dict(zip((*_COLUMNS, "n_scans"), row, strict=True))
                if found["user_id"] != user.id or found["version"] != version or found["state"] not in EDITABLE:
                    return None
                ranges = normalise_ranges(ranges, found["n_scans"])
                now = utcnow()
                payload = {"before": found["ranges"], "after": ranges, "state_before": found["state"]}
                moved = cur.execute(_PG_WRITE, {
                    "version": version + 1, "now": now, "ranges": Json(ranges), "state": "draft",
                    "annotation_id": annotation_id, "expected_version": version, "user_id": user.id,
                    "type": "update", "payload": Json(payload)}).fetchone()
            if moved is None:
                return None
            conn.commit()
        except DriverOperationalError as e:  # the connection died: drop it, answer 503 as elsewhere
            raw.invalidate()
            raise sa.exc.OperationalError(_PG_WRITE, {}, e) from e
        except DriverInterfaceError as e:  # e.g. the connection was closed under us: also a 503
            raw.invalidate()
            raise sa.exc.InterfaceError(_PG_WRITE, {}, e) from e
    finally:
        raw.close()  # back to the pool, which rolls back an unfinished transaction
    found.pop("n_scans")
    found.update(version=version + 1, updated_at=now, ranges=ranges, state="draft",
                 created_at=found["created_at"].astimezone(UTC))
    return {**found, "username": user.username, "can_undo": AFTER_UPDATE[0], "can_redo": AFTER_UPDATE[1]}


def _update_ranges(sessions, user, annotation_id: int, version: int, ranges: list[dict]) -> dict:
    """`update_ranges`' general path (SQLite; on PostgreSQL every answer but success). One
    transaction: one read (the row and its dataset's scan count), the conditional UPDATE
    with its event, the commit; nothing read back (after an update the undo/redo state is
    AFTER_UPDATE). `user` needs `id` and `username` (a `User` or an auth `Principal`).
    The checks and their order are the same as for every other change (`_owner_only`,
    `_check_version`, the state), so are the 409 bodies."""
    with sessions() as db:
        row = db.execute(_read_statement(), {"annotation_id": annotation_id}).first()
        if row is None:
            raise not_found(f"annotation {annotation_id}")
        if row.user_id != user.id:
            raise forbidden("only the annotation's author may change its ranges")
        if row.version != version or row.state not in EDITABLE:
            a = get_annotation(db, annotation_id)  # the slow, rare path: the ORM's checks and 409 bodies
            _check_version(db, a, version)
            raise conflict(f"annotation {a.id} is {a.state}; reopen it to edit", current=to_out(db, a))
        ranges = normalise_ranges(ranges, row.n_scans)
        now = utcnow()
        values = {"ranges": ranges, "state": "draft"}
        if not _write(db, annotation_id, user.id, version, "update",
                      {"before": row.ranges, "after": ranges, "state_before": row.state}, now, values):
            raise _changed_meanwhile(db, annotation_id, version)
        db.commit()
    out = {c: getattr(row, c) for c in _COLUMNS}
    out.update(version=version + 1, updated_at=now, **values)
    return {**out, "username": user.username, "can_undo": AFTER_UPDATE[0], "can_redo": AFTER_UPDATE[1]}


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

def annotations_of(db: Session, ds: DatasetRow, trajectory_id: int | None = None,
                   state: str | None = None) -> list[Annotation]:
    """The dataset's annotations by id, maybe of one run and in one state only."""
    q = sa.select(Annotation).where(Annotation.dataset_id == ds.id).order_by(Annotation.id)
    if trajectory_id is not None:
        q = q.where(Annotation.trajectory_id == trajectory_id)
    if state is not None:
        q = q.where(Annotation.state == state)
    return list(db.scalars(q))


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


def release_and_rescore(db: Session, user: User, ds: DatasetRow, trajectory_id: int, quorum: int, note: str,
                        ranges: list[list[int]] | None, executor) -> MaskRelease:
    """`release`, then the rescoring of results made with an older mask: every score cites
    a mask version, so they are recomputed."""
    m = release(db, user, ds, trajectory_id, quorum, note, ranges)
    from ..results.service import rescore_stale

    rescore_stale(db, ds, executor, user.id)
    return m


def releases(db: Session, ds: DatasetRow) -> list[MaskRelease]:
    """The dataset's released masks, oldest version first."""
    return db.scalars(sa.select(MaskRelease).where(MaskRelease.dataset_id == ds.id)
                      .order_by(MaskRelease.version)).all()


def current_release(db: Session, ds: DatasetRow) -> MaskRelease | None:
    return db.scalar(sa.select(MaskRelease).where(MaskRelease.dataset_id == ds.id)
                     .order_by(MaskRelease.version.desc()).limit(1))
