"""Typed views of the service's replies (docs/design.md §5.1, §5.2).

Each keeps the reply it was read from in ``raw``, so fields a newer server adds are not lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

__all__ = ["Action", "Dataset", "Job", "PolicyInfo", "PolicyVersion", "UploadReport"]

TERMINAL_STATUSES = ("succeeded", "failed", "cancelled")


@dataclass(frozen=True)
class Dataset:
    """A dataset: its schema, counts per action, bounds and size."""

    id: str
    name: str
    count: int
    counts_per_action: Dict[str, int]
    schema: Dict[str, Any]
    raw: Dict[str, Any] = field(repr=False)

    @classmethod
    def from_json(cls, body: Dict[str, Any]) -> "Dataset":
        return cls(
            id=body["id"],
            name=body["name"],
            count=int(body["count"]),
            counts_per_action={c["action"]: int(c["count"]) for c in body["counts_per_action"]},
            schema=body["schema"],
            raw=body,
        )


@dataclass(frozen=True)
class UploadReport:
    """What an upload stored; ``idempotent_replay`` is true when nothing was stored again."""

    dataset: str
    inserted: int
    total: int
    inserted_per_action: List[int]
    idempotent_replay: bool
    #: For an MCAP upload: messages read, ticks, episodes, and the ticks left out
    #: (``beyond_tolerance``, ``without_command``); ``None`` for the record formats.
    import_summary: Optional[Dict[str, Any]] = None

    @classmethod
    def from_json(cls, body: Dict[str, Any]) -> "UploadReport":
        return cls(
            dataset=body["dataset"],
            inserted=int(body["inserted"]),
            total=int(body["total"]),
            inserted_per_action=[int(n) for n in body["inserted_per_action"]],
            idempotent_replay=bool(body["idempotent_replay"]),
            import_summary=body.get("import"),
        )


@dataclass(frozen=True)
class Job:
    """An estimate or plan job: status, progress and stage, and once finished its result."""

    id: str
    kind: str
    status: str
    progress: float
    stage: str
    error: Optional[str]
    detail: Optional[str]
    result: Optional[Dict[str, Any]]
    artifact: Optional[Dict[str, Any]]
    raw: Dict[str, Any] = field(repr=False)

    @property
    def finished(self) -> bool:
        """True once the job is ``succeeded``, ``failed`` or ``cancelled``."""
        return self.status in TERMINAL_STATUSES

    @classmethod
    def from_json(cls, body: Dict[str, Any]) -> "Job":
        return cls(
            id=body["id"],
            kind=body["kind"],
            status=body["status"],
            progress=float(body["progress"]),
            stage=body["stage"],
            error=body.get("error"),
            detail=body.get("detail"),
            result=body.get("result"),
            artifact=body.get("artifact"),
            raw=body,
        )


@dataclass(frozen=True)
class PolicyVersion:
    """One published policy version and its provenance."""

    name: str
    version: int
    dataset: str
    job: Optional[str]
    created_at: str
    current: bool
    settings: Dict[str, Any] = field(repr=False)

    @classmethod
    def from_json(cls, body: Dict[str, Any]) -> "PolicyVersion":
        return cls(
            name=body["name"],
            version=int(body["version"]),
            dataset=body["dataset"],
            job=body.get("job"),
            created_at=body["created_at"],
            current=bool(body["current"]),
            settings=body["settings"],
        )


@dataclass(frozen=True)
class PolicyInfo:
    """``GetPolicy``: a version's names, supporting-state count and settings."""

    name: str
    version: int
    dataset_id: str
    job_id: str
    supporting_states: int
    action_names: List[str]
    state_names: List[str]
    feature_names: List[str]
    settings: Dict[str, Any] = field(repr=False)
    created_at: str = ""


@dataclass(frozen=True)
class Action:
    """The policy's answer at one state (docs/design.md §4.7).

    ``q_values[i]`` is ``None`` where action i has no score at this state (no estimate there,
    or its reward is not finite), so a missing score is never confused with a number.
    """

    action: int
    action_name: str
    action_params: List[float]
    value: float
    q_values: List[Optional[float]]
    out_of_support: bool
    policy_version: int
    request_id: str = ""

    @classmethod
    def from_json(cls, body: Dict[str, Any]) -> "Action":
        return cls(
            action=int(body["action"]),
            action_name=body["action_name"],
            action_params=[float(p) for p in body["action_params"]],
            value=float(body["value"]),
            q_values=[None if q is None else float(q) for q in body["q_values"]],
            out_of_support=bool(body["out_of_support"]),
            policy_version=int(body["policy_version"]),
        )
