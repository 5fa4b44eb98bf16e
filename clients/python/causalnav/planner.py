"""The gRPC side: action queries against published policies (docs/design.md §5.2)."""

from __future__ import annotations

import json
import os
import queue
import threading
from typing import Any, Iterator, List, Optional, Sequence, Tuple, Union

import grpc
from google.rpc import error_details_pb2
from grpc_status import rpc_status

from ._proto import causalnav_pb2 as pb
from ._proto import causalnav_pb2_grpc as pb_grpc
from .errors import CausalnavError, TransportError, error_class
from .types import Action, PolicyInfo

__all__ = ["PlannerClient", "ActionSession"]

PathLike = Union[str, "os.PathLike[str]"]

# When a status carries no ErrorInfo (a proxy's, or grpc's own), its code decides the class.
_BY_STATUS = {
    grpc.StatusCode.UNAUTHENTICATED: "unauthenticated",
    grpc.StatusCode.PERMISSION_DENIED: "permission_denied",
    grpc.StatusCode.NOT_FOUND: "not_found",
    grpc.StatusCode.INVALID_ARGUMENT: "invalid_query",
    grpc.StatusCode.FAILED_PRECONDITION: "unanswerable",
    grpc.StatusCode.RESOURCE_EXHAUSTED: "too_many_items",
    grpc.StatusCode.UNAVAILABLE: "unavailable",
    grpc.StatusCode.INTERNAL: "internal",
}
_STATUS_NAMES = {code.value[0]: code.name for code in grpc.StatusCode}


def _error_from_rpc(e: grpc.RpcError) -> CausalnavError:
    """The exception for a failed call, from its ``google.rpc`` details where it has them."""
    code = e.code() if hasattr(e, "code") else grpc.StatusCode.UNKNOWN
    message = e.details() if hasattr(e, "details") else str(e)
    status = rpc_status.from_call(e) if hasattr(e, "trailing_metadata") else None
    reason, details = None, {}
    if status is not None:
        for any_detail in status.details:
            if any_detail.Is(error_details_pb2.ErrorInfo.DESCRIPTOR):
                info = error_details_pb2.ErrorInfo()
                any_detail.Unpack(info)
                reason = info.reason
                details.update(info.metadata)
            elif any_detail.Is(error_details_pb2.BadRequest.DESCRIPTOR):
                bad = error_details_pb2.BadRequest()
                any_detail.Unpack(bad)
                details["field_violations"] = [
                    {"field": v.field, "description": v.description} for v in bad.field_violations
                ]
    if reason is None:
        reason = _BY_STATUS.get(code)
        if reason is None:
            return TransportError("transport", f"{code.name}: {message}", details, code.name)
    return error_class(reason)(reason, message or "", details, code.name)


def _action_of(reply: Any) -> Action:
    return Action(
        action=reply.action,
        action_name=reply.action_name,
        action_params=list(reply.action_params),
        value=reply.value,
        q_values=[q if ok else None for q, ok in zip(reply.q_values, reply.q_defined)],
        out_of_support=reply.out_of_support,
        policy_version=reply.policy_version,
        request_id=reply.request_id,
    )


def _checked(reply: Any, request_id: str) -> Action:
    """A stream reply as an answer: it must carry its request's id, and an error raises."""
    if reply.request_id != request_id:
        raise TransportError(
            "transport", f"stream reply {reply.request_id!r} for request {request_id!r}"
        )
    if reply.HasField("error"):
        err = reply.error
        name = _STATUS_NAMES.get(err.code, str(err.code))
        raise error_class(err.reason)(err.reason, err.message, {}, name)
    return _action_of(reply)


def _request(policy: str, state: Sequence[float], feature: Sequence[float], request_id: str = ""):
    return pb.ActionRequest(policy=policy, state=state, feature=feature, request_id=request_id)


class PlannerClient:
    """A client for ``causalnav.v1.Planner``.

    ``target`` is ``host:port`` of the gRPC listener. ``token`` is sent as a Bearer header on
    every call (a robot token for actions, an admin token for :meth:`policy`). With ``ca``
    (a PEM file) the channel speaks TLS and trusts that CA; ``cert`` and ``key`` present a
    client certificate to a server that requires mutual TLS.
    """

    def __init__(
        self,
        target: str = "127.0.0.1:50051",
        token: Optional[str] = None,
        ca: Optional[PathLike] = None,
        cert: Optional[PathLike] = None,
        key: Optional[PathLike] = None,
        timeout: float = 30.0,
    ) -> None:
        self.timeout = timeout
        self._metadata: Tuple[Tuple[str, str], ...] = (
            (("authorization", f"Bearer {token}"),) if token else ()
        )
        if ca is not None or cert is not None:
            def read(path: Optional[PathLike]) -> Optional[bytes]:
                if path is None:
                    return None
                with open(path, "rb") as f:
                    return f.read()

            credentials = grpc.ssl_channel_credentials(
                root_certificates=read(ca), private_key=read(key), certificate_chain=read(cert)
            )
            self._channel = grpc.secure_channel(target, credentials)
        else:
            self._channel = grpc.insecure_channel(target)
        self._stub = pb_grpc.PlannerStub(self._channel)

    def close(self) -> None:
        """Close the channel (and with it any open session)."""
        self._channel.close()

    def __enter__(self) -> "PlannerClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def action(
        self, policy: str, state: Sequence[float], feature: Sequence[float] = ()
    ) -> Action:
        """``GetAction``: the policy's action at one state (``policy`` is ``name`` or
        ``name@version``)."""
        try:
            reply = self._stub.GetAction(
                _request(policy, state, feature), metadata=self._metadata, timeout=self.timeout
            )
        except grpc.RpcError as e:
            raise _error_from_rpc(e) from None
        return _action_of(reply)

    def actions(
        self,
        policy: str,
        states: Sequence[Sequence[float]],
        features: Optional[Sequence[Sequence[float]]] = None,
        batch_size: int = 4096,
    ) -> List[Action]:
        """``GetActions``: many states, in batches of at most ``batch_size`` (the server's
        ``--max-batch``). Within one batch every answer comes from the same policy version;
        a new version published between batches may answer the later ones."""
        if features is not None and len(features) != len(states):
            raise ValueError(f"{len(features)} features for {len(states)} states")
        out: List[Action] = []
        for start in range(0, len(states), batch_size):
            chunk = range(start, min(start + batch_size, len(states)))
            batch = pb.ActionBatch(
                policy=policy,
                requests=[
                    pb.ActionRequest(
                        state=states[i], feature=() if features is None else features[i]
                    )
                    for i in chunk
                ],
            )
            try:
                reply = self._stub.GetActions(batch, metadata=self._metadata, timeout=self.timeout)
            except grpc.RpcError as e:
                raise _error_from_rpc(e) from None
            out.extend(_action_of(r) for r in reply.replies)
        return out

    def policy(self, name: str) -> PolicyInfo:
        """``GetPolicy`` (admin scope): the version, provenance and settings of ``name``."""
        try:
            info = self._stub.GetPolicy(
                pb.PolicyRequest(policy=name), metadata=self._metadata, timeout=self.timeout
            )
        except grpc.RpcError as e:
            raise _error_from_rpc(e) from None
        return PolicyInfo(
            name=info.name,
            version=info.version,
            dataset_id=info.dataset_id,
            job_id=info.job_id,
            supporting_states=info.supporting_states,
            action_names=list(info.action_names),
            state_names=list(info.state_names),
            feature_names=list(info.feature_names),
            settings=json.loads(info.settings_json) if info.settings_json else {},
            created_at=info.created_at,
        )

    def session(self, policy: str) -> "ActionSession":
        """A ``StreamActions`` stream for a control loop: one open stream, one answer per
        :meth:`ActionSession.action` call. Use it as a context manager."""
        return ActionSession(self._stub, policy, self._metadata)


_END = object()


class ActionSession:
    """One long-lived ``StreamActions`` stream (docs/design.md §5.2).

    :meth:`action` sends one state and returns its answer (lockstep, as a control loop runs).
    :meth:`actions` answers many states known ahead on a stream of their own, fed straight from
    the list, for throughput. A message the server cannot answer raises its error for that call
    only; the session's stream stays open, as the server keeps it open.
    """

    def __init__(self, stub: Any, policy: str, metadata: Tuple[Tuple[str, str], ...]) -> None:
        self.policy = policy
        self._stub = stub
        self._metadata = metadata
        self._outbox: "queue.SimpleQueue[Any]" = queue.SimpleQueue()
        self._replies = stub.StreamActions(iter(self._outbox.get, _END), metadata=metadata)
        self._next_id = 0
        self._lock = threading.Lock()
        self._closed = False

    def __enter__(self) -> "ActionSession":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """End the stream (half-close, then drop the call)."""
        if not self._closed:
            self._closed = True
            self._outbox.put(_END)
            self._replies.cancel()

    def _send(self, state: Sequence[float], feature: Sequence[float]) -> str:
        self._next_id += 1
        request_id = str(self._next_id)
        self._outbox.put(_request(self.policy, state, feature, request_id))
        return request_id

    def _receive(self, request_id: str) -> Action:
        try:
            reply = next(self._replies)
        except StopIteration:
            raise TransportError("transport", "the server ended the stream") from None
        except grpc.RpcError as e:
            raise _error_from_rpc(e) from None
        return _checked(reply, request_id)

    def action(self, state: Sequence[float], feature: Sequence[float] = ()) -> Action:
        """The action at one state, over the open stream."""
        if self._closed:
            raise ValueError("the session is closed")
        with self._lock:
            return self._receive(self._send(state, feature))

    def actions(
        self,
        states: Sequence[Sequence[float]],
        features: Optional[Sequence[Sequence[float]]] = None,
    ) -> Iterator[Action]:
        """Answers for many states, in order, streamed as they arrive.

        They go on a second stream of this session's policy, fed by grpcio straight from the
        list: no request waits for a reply, and HTTP/2 flow control bounds what is in flight.
        That is 1.5–1.6 times the throughput of feeding the session's own stream (design
        §5.1c). A state the server cannot answer raises its error when its answer is reached,
        after the answers before it; the rest of that stream is then cancelled.
        """
        if self._closed:
            raise ValueError("the session is closed")
        if features is not None and len(features) != len(states):
            raise ValueError(f"{len(features)} features for {len(states)} states")
        policy = self.policy
        requests = (
            _request(policy, s, () if features is None else features[i], str(i))
            for i, s in enumerate(states)
        )
        call = self._stub.StreamActions(requests, metadata=self._metadata)
        try:
            for i, reply in enumerate(call):
                yield _checked(reply, str(i))
        except grpc.RpcError as e:
            raise _error_from_rpc(e) from None
        finally:
            call.cancel()
