"""Annotations (labelled scan ranges), their review, history and undo; the consensus
mask and its frozen releases."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request

from ...db.models import User
from ..datasets.service import get_dataset
from ..deps import Config, CurrentUser, Db, Executor, FastSupervisor, Supervisor, in_db_thread, require
from ..errors import bad_request, not_found
from . import service
from .schemas import (
    AnnotationIn,
    AnnotationOut,
    AnnotationUpdate,
    ConsensusOut,
    EventOut,
    MaskReleaseOut,
    ReleaseIn,
    Transition,
)

router = APIRouter(prefix="/api", tags=["supervision"])
Reader = Annotated[User, Depends(require("supervisor", "viewer"))]

CONFLICT = {409: {"description": "version conflict or wrong state; the body's `current` is the annotation now"}}


@router.get("/datasets/{name}/annotations", response_model=list[AnnotationOut])
def list_annotations(name: str, user: Reader, db: Db, trajectory_id: int | None = None,
                     state: str | None = None):
    return [service.to_out(db, a) for a in service.annotations_of(db, get_dataset(db, name), trajectory_id, state)]


@router.post("/datasets/{name}/annotations", response_model=AnnotationOut, status_code=201, responses=CONFLICT)
def create_annotation(name: str, body: AnnotationIn, user: Supervisor, db: Db):
    """Start your annotation of a reference run (one per dataset, run and user)."""
    ds = get_dataset(db, name)
    a = service.create(db, user, ds, body.trajectory_id, [r.model_dump() for r in body.ranges])
    return service.to_out(db, a)


@router.get("/annotations/{annotation_id}", response_model=AnnotationOut)
def get_annotation(annotation_id: int, user: Reader, db: Db):
    return service.to_out(db, service.get_annotation(db, annotation_id))


# The hot path (the UI saves after every marking) has a router of its own, included first:
# FastAPI matches routes one by one, router by router, and that cost CPU on every request.
hot_router = APIRouter(prefix="/api", tags=["supervision"])


@hot_router.put("/annotations/{annotation_id}", response_model=AnnotationOut, responses=CONFLICT)
async def update_annotation(annotation_id: int, body: AnnotationUpdate, request: Request, user: FastSupervisor):
    """Replace the ranges; `version` must be the current one (else 409 with the current state)."""
    # The caller from the principal cache on the event loop, then one thread-pool hop for
    # the whole database transaction. The session factory straight from app.state, not as a
    # dependency (`Sessions`): each level of FastAPI's dependency tree costs CPU per request.
    return await in_db_thread(request.app, service.update_ranges, request.app.state.sessions, user, annotation_id,
                              body.version, [r.model_dump() for r in body.ranges])


def _transition(action: str):
    def endpoint(annotation_id: int, body: Transition, user: Supervisor, db: Db):
        a = service.transition(db, user, service.get_annotation(db, annotation_id), action, body.version,
                               body.comment)
        return service.to_out(db, a)

    endpoint.__name__ = f"{action}_annotation"
    endpoint.__doc__ = {"submit": "Hand in for review (author).",
                        "approve": "Accept (an admin or a supervisor other than the author).",
                        "reject": "Send back with a comment (an admin or a supervisor other than the author).",
                        "reopen": "Back to draft for editing (author or admin)."}[action]
    return endpoint


for _action in ("submit", "approve", "reject", "reopen"):
    router.add_api_route(f"/annotations/{{annotation_id}}/{_action}", _transition(_action), methods=["POST"],
                         response_model=AnnotationOut, responses=CONFLICT, summary=f"{_action.capitalize()} annotation")


@router.post("/annotations/{annotation_id}/undo", response_model=AnnotationOut, responses=CONFLICT)
def undo(annotation_id: int, body: Transition, user: Supervisor, db: Db):
    """Take back the last change of the ranges (recorded as an event, so it can be redone)."""
    a, state = service.undo_redo(db, user, service.get_annotation(db, annotation_id), body.version, "undo")
    return service.to_out(db, a, state)


@router.post("/annotations/{annotation_id}/redo", response_model=AnnotationOut, responses=CONFLICT)
def redo(annotation_id: int, body: Transition, user: Supervisor, db: Db):
    a, state = service.undo_redo(db, user, service.get_annotation(db, annotation_id), body.version, "redo")
    return service.to_out(db, a, state)


@router.get("/annotations/{annotation_id}/history", response_model=list[EventOut])
def history(annotation_id: int, user: Reader, db: Db):
    """Every change of the annotation, oldest first (seq = the version it produced)."""
    service.get_annotation(db, annotation_id)
    return service.events(db, annotation_id)


@router.get("/datasets/{name}/consensus", response_model=ConsensusOut)
def consensus(name: str, user: Reader, db: Db, config: Config, trajectory_id: int,
              quorum: int | None = Query(None, ge=1), include_submitted: bool = False, per_scan: bool = False):
    """The consensus mask of a run's approved (optionally also submitted) annotations."""
    ds = get_dataset(db, name)
    states = {"approved", "submitted"} if include_submitted else {"approved"}
    c = service.consensus_of(db, ds, trajectory_id, quorum or config.quorum, states)
    c.pop("_annotations")
    if not per_scan:
        c.pop("votes_valid"), c.pop("votes_invalid")
    return c


@router.post("/datasets/{name}/masks", response_model=MaskReleaseOut, status_code=201,
             responses={409: {"description": "fewer approved annotations than the quorum"}})
def release_mask(name: str, body: ReleaseIn, user: Supervisor, db: Db, config: Config, executor: Executor):
    """Freeze the consensus of the approved annotations as the dataset's next mask version
    (and queue the rescoring of results made with an older one)."""
    ds = get_dataset(db, name)
    if body.ranges is not None and any(len(r) != 2 for r in body.ranges):
        raise bad_request("ranges: pairs [first, last]", "ranges")
    return service.release_and_rescore(db, user, ds, body.trajectory_id, body.quorum or config.quorum, body.note,
                                       body.ranges, executor)


@router.get("/datasets/{name}/masks", response_model=list[MaskReleaseOut])
def list_masks(name: str, user: CurrentUser, db: Db):
    return service.releases(db, get_dataset(db, name))


@router.get("/datasets/{name}/masks/current", response_model=MaskReleaseOut)
def current_mask(name: str, user: CurrentUser, db: Db):
    m = service.current_release(db, get_dataset(db, name))
    if m is None:
        raise not_found(f"released mask of dataset {name!r}")
    return m
