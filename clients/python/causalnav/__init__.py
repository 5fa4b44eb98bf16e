"""Python client for causalnav: REST for datasets, uploads, moments and jobs; gRPC for actions.

    >>> from causalnav import RestClient, PlannerClient
    >>> rest = RestClient("http://127.0.0.1:8080", token=ADMIN)
    >>> ds = rest.create_dataset(schema)
    >>> rest.upload(ds.id, "logs.ndjson")
    >>> rest.wait(rest.plan(ds.id, "track", planner={...}), progress=True)
    >>> with PlannerClient("127.0.0.1:50051", token=ROBOT).session("track") as s:
    ...     a = s.action([x, y], [friction])

The service's contract is in the repository's docs/design.md (§5).
"""

from .errors import (
    CausalnavError,
    Conflict,
    InternalError,
    InvalidRequest,
    JobFailed,
    NotFound,
    PermissionDenied,
    TooLarge,
    TransportError,
    Unanswerable,
    Unauthenticated,
    Unavailable,
    UnsupportedMediaType,
)
from .planner import ActionSession, PlannerClient
from .rest import RestClient
from .types import Action, Dataset, Job, PolicyInfo, PolicyVersion, UploadReport

__all__ = [
    "Action",
    "ActionSession",
    "CausalnavError",
    "Conflict",
    "Dataset",
    "InternalError",
    "InvalidRequest",
    "Job",
    "JobFailed",
    "NotFound",
    "PermissionDenied",
    "PlannerClient",
    "PolicyInfo",
    "PolicyVersion",
    "RestClient",
    "TooLarge",
    "TransportError",
    "Unanswerable",
    "Unauthenticated",
    "Unavailable",
    "UnsupportedMediaType",
    "UploadReport",
]

__version__ = "0.1.0"
