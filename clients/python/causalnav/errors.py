"""Errors the service returns, as Python exceptions carrying the server's code and details.

Every REST error body is ``{"error": {"code", "message", ...details}}`` and every gRPC error
status carries a ``google.rpc.ErrorInfo`` whose ``reason`` is that same code and whose metadata
holds the same details (docs/design.md §5.1, §5.2). Both become the same exception class here, so
a caller handles ``NotFound`` once, whichever protocol raised it.
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Optional

__all__ = [
    "CausalnavError",
    "Unauthenticated",
    "PermissionDenied",
    "NotFound",
    "InvalidRequest",
    "Unanswerable",
    "TooLarge",
    "UnsupportedMediaType",
    "Conflict",
    "Unavailable",
    "InternalError",
    "JobFailed",
    "TransportError",
    "error_class",
]


class CausalnavError(Exception):
    """An error answer from the service.

    ``code`` is the server's stable error code (``invalid_row``, ``not_found``, ...),
    ``message`` its sentence for a person, ``details`` the body's other fields (``row``,
    ``column``, ``field``, ``limit``, ...) and ``status`` the HTTP status, or for gRPC the
    name of the status code (``"INVALID_ARGUMENT"``).
    """

    def __init__(
        self,
        code: str,
        message: str,
        details: Optional[Mapping[str, Any]] = None,
        status: Any = None,
    ) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.details: Dict[str, Any] = dict(details or {})
        self.status = status


class Unauthenticated(CausalnavError):
    """A missing or wrong token (401 / ``UNAUTHENTICATED``)."""


class PermissionDenied(CausalnavError):
    """A token without the scope the call needs (403 / ``PERMISSION_DENIED``)."""


class NotFound(CausalnavError):
    """No such dataset, job, policy or route (404 / ``NOT_FOUND``)."""


class InvalidRequest(CausalnavError):
    """A bad schema, row, query or setting (400 / ``INVALID_ARGUMENT``); ``details`` names it."""


class Unanswerable(CausalnavError):
    """The data cannot support an answer: estimation failed, or no action is defined (422)."""


class TooLarge(CausalnavError):
    """A body, batch or point list over the server's limit (413 / ``RESOURCE_EXHAUSTED``)."""


class UnsupportedMediaType(CausalnavError):
    """An upload content type the server does not read (415)."""


class Conflict(CausalnavError):
    """A job already finished, or an ``Idempotency-Key`` reused for another body (409)."""


class Unavailable(CausalnavError):
    """The replica is starting, draining or has lost its store (503 / ``UNAVAILABLE``); retry."""


class InternalError(CausalnavError):
    """A fault on the server (500 / ``INTERNAL``); its cause is in the server's log."""


class JobFailed(CausalnavError):
    """A job that ended ``failed`` or ``cancelled`` while :meth:`RestClient.wait` watched it."""

    def __init__(self, job: Mapping[str, Any]) -> None:
        status = job.get("status", "failed")
        super().__init__(
            code=f"job_{status}",
            message=job.get("error") or f"job {job.get('id')} ended {status}",
            details={"job": dict(job)},
            status=status,
        )
        self.job = dict(job)


class TransportError(CausalnavError):
    """The service could not be reached, or its reply was not the service's (no error body)."""


_BY_CODE = {
    "unauthenticated": Unauthenticated,
    "permission_denied": PermissionDenied,
    "not_found": NotFound,
    "bad_request": InvalidRequest,
    "invalid_schema": InvalidRequest,
    "invalid_row": InvalidRequest,
    "invalid_query": InvalidRequest,
    "method_not_allowed": InvalidRequest,
    "estimation_failed": Unanswerable,
    "unanswerable": Unanswerable,
    "payload_too_large": TooLarge,
    "too_many_items": TooLarge,
    "unsupported_media_type": UnsupportedMediaType,
    "conflict": Conflict,
    "idempotency_conflict": Conflict,
    "unavailable": Unavailable,
    "internal": InternalError,
}


def error_class(code: str) -> type:
    """The exception class for a server error code (``CausalnavError`` for one not known here)."""
    return _BY_CODE.get(code, CausalnavError)
