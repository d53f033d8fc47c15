from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

RANGE_EXAMPLE = [{"first": 1, "last": 197, "label": "valid", "comment": ""},
                 {"first": 198, "last": 241, "label": "invalid", "comment": "MCL lost track under the trees"},
                 {"first": 242, "last": 924, "label": "valid", "comment": ""}]


class ScanRange(BaseModel):
    """Inclusive 1-based scan range with a label."""

    first: int = Field(ge=1)
    last: int = Field(ge=1)
    label: Literal["valid", "invalid"]
    comment: str = Field("", max_length=2000)

    @model_validator(mode="after")
    def _ordered(self):
        if self.first > self.last:
            raise ValueError(f"range [{self.first}, {self.last}]: first after last")
        return self


class AnnotationIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"trajectory_id": 4, "ranges": RANGE_EXAMPLE}]})
    trajectory_id: int = Field(description="the reference run being supervised")
    ranges: list[ScanRange] = []


class AnnotationUpdate(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"version": 3, "ranges": RANGE_EXAMPLE}]})
    version: int = Field(description="the version this change is based on (optimistic lock)")
    ranges: list[ScanRange]


class Transition(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"version": 4, "comment": "looks right"}]})
    version: int
    comment: str = Field("", max_length=2000)


class AnnotationOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 2, "dataset_id": 1, "trajectory_id": 4, "user_id": 3, "username": "ann", "state": "submitted",
        "version": 5, "ranges": RANGE_EXAMPLE, "reviewer_id": None, "review_comment": "",
        "created_at": "2026-12-14T01:00:00Z", "updated_at": "2026-12-14T01:05:00Z",
        "can_undo": True, "can_redo": False}]})
    id: int
    dataset_id: int
    trajectory_id: int
    user_id: int
    username: str = ""
    state: str
    version: int
    ranges: list[dict[str, Any]]
    reviewer_id: int | None
    review_comment: str
    created_at: datetime
    updated_at: datetime
    can_undo: bool = False
    can_redo: bool = False


class EventOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    seq: int
    type: str
    user_id: int | None
    payload: dict[str, Any]
    created_at: datetime


class ConsensusOut(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "trajectory_id": 4, "quorum": 2, "n_scans": 924, "n_valid": 880, "states": ["approved"],
        "ranges": [[1, 197], [242, 924]], "annotation_ids": [2, 5],
        "agreement": {"n_annotations": 2, "unanimous_fraction": 0.97, "pairwise_mean": 0.97,
                      "fleiss_kappa": 0.91, "contested_ranges": [[195, 199]]}}]})
    trajectory_id: int
    quorum: int
    n_scans: int
    n_valid: int
    states: list[str]
    ranges: list[list[int]]
    annotation_ids: list[int]
    agreement: dict[str, Any]
    votes_valid: list[int] | None = None
    votes_invalid: list[int] | None = None


class ReleaseIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"trajectory_id": 4, "quorum": 2,
                                                               "note": "after review round 1"}]})
    trajectory_id: int
    quorum: int | None = Field(None, ge=1, description="default: the server's quorum")
    note: str = Field("", max_length=2000)
    ranges: list[list[int]] | None = Field(
        None, description="admin only: release these valid ranges as given instead of the consensus")


class MaskReleaseOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 1, "dataset_id": 1, "trajectory_id": 4, "version": 1, "ranges": [[1, 197], [242, 924]],
        "n_scans": 924, "frozen": True, "quorum": 2, "source_annotations": [{"id": 2, "version": 6}],
        "agreement": {"n_annotations": 2}, "note": "", "created_by": 1, "created_at": "2026-12-14T01:00:00Z"}]})
    id: int
    dataset_id: int
    trajectory_id: int | None
    version: int
    ranges: list[list[int]]
    n_scans: int
    frozen: bool
    quorum: int
    source_annotations: list[dict[str, Any]]
    agreement: dict[str, Any]
    note: str
    created_by: int | None
    created_at: datetime
