"""The REST side: datasets, uploads, moments, jobs and policies (docs/design.md §5.1)."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import sys
import time
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    Iterator,
    List,
    Mapping,
    Optional,
    Sequence,
    Union,
)

import requests

from .errors import CausalnavError, JobFailed, TransportError, error_class
from .types import Action, Dataset, Job, PolicyVersion, UploadReport

__all__ = ["RestClient", "UPLOAD_CONTENT_TYPES"]

# The upload route's content types, by the file extensions the CLI uploader also reads (§5.1b).
UPLOAD_CONTENT_TYPES = {
    "ndjson": "application/x-ndjson",
    "csv": "text/csv",
    "json": "application/json",
    "mcap": "application/x-mcap",
    "parquet": "application/vnd.apache.parquet",
}
_EXTENSIONS = {
    ".ndjson": "ndjson", ".jsonl": "ndjson", ".csv": "csv", ".json": "json", ".mcap": "mcap",
    ".parquet": "parquet",
}
_PIECE = 64 * 1024
# Rows per NDJSON or CSV piece when an in-memory table is uploaded: small enough that the
# encoded body never sits whole in memory, large enough that pandas' and json's per-call cost
# does not dominate.
_ROWS_PER_PIECE = 4096

PathLike = Union[str, "os.PathLike[str]"]
ProgressCallback = Callable[[Job], None]


def _format_of(path: str, given: Optional[str]) -> str:
    if given is not None:
        if given not in UPLOAD_CONTENT_TYPES:
            raise ValueError(f"format must be one of {sorted(UPLOAD_CONTENT_TYPES)}, not {given!r}")
        return given
    ext = os.path.splitext(path)[1].lower()
    if ext not in _EXTENSIONS:
        raise ValueError(
            f"cannot tell the format of {path!r} from its extension; "
            "pass format='ndjson', 'csv', 'json', 'mcap' or 'parquet'"
        )
    return _EXTENSIONS[ext]


def file_key(path: PathLike) -> str:
    """The default ``Idempotency-Key`` of a file: ``sha256-`` and its hex digest, as the CLI sends."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for piece in iter(lambda: f.read(1 << 20), b""):
            digest.update(piece)
    return "sha256-" + digest.hexdigest()


def _file_pieces(path: PathLike) -> Iterator[bytes]:
    with open(path, "rb") as f:
        for piece in iter(lambda: f.read(_PIECE), b""):
            yield piece


def _jsonable(value: Any) -> Any:
    """Plain Python numbers and lists from numpy scalars and arrays, for ``json.dumps``."""
    tolist = getattr(value, "tolist", None)
    return tolist() if tolist is not None else value


def _ndjson_pieces(rows: Iterable[Mapping[str, Any]]) -> Iterator[bytes]:
    buf: List[str] = []
    for row in rows:
        buf.append(json.dumps({k: _jsonable(v) for k, v in row.items()}, allow_nan=False))
        if len(buf) == _ROWS_PER_PIECE:
            yield ("\n".join(buf) + "\n").encode()
            buf.clear()
    if buf:
        yield ("\n".join(buf) + "\n").encode()


def _array_rows(
    state: Any,
    action: Any,
    next_state: Any,
    episode: Any,
    t: Any,
    feature: Any,
    propensity: Any,
    reward: Any,
) -> Iterator[Dict[str, Any]]:
    import numpy as np

    state = np.asarray(state, dtype=float)
    next_state = np.asarray(next_state, dtype=float)
    if state.ndim != 2:
        raise ValueError(f"state must be a 2-D array (rows, state dims), not shape {state.shape}")
    n = state.shape[0]
    if next_state.shape != state.shape:
        raise ValueError(f"next_state has shape {next_state.shape}, state {state.shape}")
    action = np.asarray(action)
    if action.shape != (n,):
        raise ValueError(f"action must have shape ({n},), not {action.shape}")
    if isinstance(episode, str):
        episode = np.full(n, episode, dtype=object)
    episode = np.asarray(episode)
    if episode.shape != (n,):
        raise ValueError(f"episode must be one string or have shape ({n},), not {episode.shape}")
    if t is None:
        t = _steps_within_episodes(episode)
    t = np.asarray(t)
    if t.shape != (n,):
        raise ValueError(f"t must have shape ({n},), not {t.shape}")
    columns: Dict[str, Any] = {}
    if feature is not None:
        feature = np.asarray(feature, dtype=float)
        if feature.ndim == 1:
            feature = feature[:, None]
        if feature.shape[0] != n:
            raise ValueError(f"feature has {feature.shape[0]} rows, state {n}")
        columns["feature"] = feature.tolist()
    for name, col in (("propensity", propensity), ("reward", reward)):
        if col is not None:
            col = np.asarray(col, dtype=float)
            if col.shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), not {col.shape}")
            columns[name] = col.tolist()
    states, nexts = state.tolist(), next_state.tolist()
    episodes, steps = [str(e) for e in episode.tolist()], [int(s) for s in t.tolist()]
    actions = action.tolist()
    for i in range(n):
        row: Dict[str, Any] = {
            "episode": episodes[i],
            "t": steps[i],
            "state": states[i],
            "action": actions[i],
            "next_state": nexts[i],
        }
        for name, values in columns.items():
            row[name] = values[i]
        yield row


def _steps_within_episodes(episode: Any) -> Any:
    """0, 1, 2, ... within each run of equal episode labels, in row order."""
    import numpy as np

    steps = np.zeros(len(episode), dtype=np.int64)
    counters: Dict[Any, int] = {}
    for i, e in enumerate(episode.tolist()):
        steps[i] = counters.get(e, 0)
        counters[e] = steps[i] + 1
    return steps


def _frame_pieces(frame: Any) -> Iterator[bytes]:
    """A DataFrame in the CSV wire layout (one column per state, feature and next_ dimension)."""
    for start in range(0, len(frame), _ROWS_PER_PIECE):
        part = frame.iloc[start : start + _ROWS_PER_PIECE]
        text = io.StringIO()
        part.to_csv(text, index=False, header=start == 0, float_format="%.17g")
        yield text.getvalue().encode()


def _frame_rows(frame: Any) -> Iterator[Dict[str, Any]]:
    """A DataFrame whose ``state``, ``next_state`` (and ``feature``) cells hold sequences."""
    columns = list(frame.columns)
    for values in frame.itertuples(index=False, name=None):
        yield dict(zip(columns, values))


class RestClient:
    """A client for the REST API (admin routes need an admin token; ``action`` a robot token).

    ``url`` is the server's REST base (``http://127.0.0.1:8080``); ``token`` is sent as a
    Bearer header; ``ca`` names a PEM file of the CA to trust for ``https://`` (the system's
    roots otherwise). Every error answer raises the :mod:`causalnav.errors` class of its code.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        token: Optional[str] = None,
        ca: Optional[PathLike] = None,
        timeout: float = 60.0,
    ) -> None:
        self.url = url.rstrip("/")
        self.timeout = timeout
        self._http = requests.Session()
        if token:
            self._http.headers["authorization"] = f"Bearer {token}"
        if ca is not None:
            self._http.verify = os.fspath(ca)

    def close(self) -> None:
        """Close pooled connections."""
        self._http.close()

    def __enter__(self) -> "RestClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- plumbing ----------------------------------------------------------------------------

    def _request(self, method: str, path: str, **kwargs: Any) -> Any:
        kwargs.setdefault("timeout", self.timeout)
        try:
            reply = self._http.request(method, self.url + path, **kwargs)
        except requests.RequestException as e:
            raise TransportError("transport", f"{method} {path}: {e}") from e
        if reply.status_code >= 400:
            raise _error_from(reply)
        if not reply.content:
            return None
        if reply.headers.get("content-type", "").startswith("application/json"):
            return reply.json()
        return reply.text

    # -- datasets ----------------------------------------------------------------------------

    def create_dataset(self, schema: Mapping[str, Any], name: Optional[str] = None) -> Dataset:
        """``POST /v1/datasets``: a dataset from a schema (docs/design.md §5.1a).

        ``name`` overrides the schema's ``name`` field.
        """
        body = dict(schema)
        if name is not None:
            body["name"] = name
        return Dataset.from_json(self._request("POST", "/v1/datasets", json=body))

    def datasets(self) -> List[Dataset]:
        """``GET /v1/datasets``."""
        return [Dataset.from_json(d) for d in self._request("GET", "/v1/datasets")]

    def dataset(self, dataset_id: str) -> Dataset:
        """``GET /v1/datasets/{id}``: counts per action, bounds and size."""
        return Dataset.from_json(self._request("GET", f"/v1/datasets/{dataset_id}"))

    # -- uploads -----------------------------------------------------------------------------

    def upload_file(
        self,
        dataset_id: str,
        path: PathLike,
        format: Optional[str] = None,
        idempotency_key: Union[str, None, bool] = True,
        mapping: Optional[Mapping[str, Any]] = None,
    ) -> UploadReport:
        """Stream an NDJSON, CSV, JSON-array, MCAP (ROS 2 bag) or Parquet file into a dataset,
        in 64 KiB pieces.

        By default the ``Idempotency-Key`` is the file's SHA-256 (as ``causalnav upload``
        sends it), so uploading the same file twice stores it once and the second report says
        ``idempotent_replay``. Pass a string to choose the key, or ``False`` to send none.

        For a bag, ``mapping`` holds the topics and resampling (``pose_topic``,
        ``command_topic``, ``period``, ``gap``, ``tolerance``, ``reorder``, ``state``,
        ``command``, ``feature``, ``episode``; docs/design.md §5.1d); lists may be given for
        ``state``, ``command`` and ``feature``. Episodes are named after the file by default.
        For Parquet, ``mapping`` names the columns (``state``, ``next_state``, ``feature``,
        ``action`` or ``action_params``, ``episode``, ``step``, ``propensity``, ``reward``,
        ``tolerance``; §5.1e); by default the LeRobot layout is read (``episode_index``,
        ``frame_index``, ``observation.state``, ``action``). The report's ``import`` section (in
        :attr:`UploadReport.import_summary`) says what was read and what was left out.
        """
        path = os.fspath(path)
        fmt = _format_of(path, format)
        key = file_key(path) if idempotency_key is True else idempotency_key or None
        params = None
        if fmt in ("mcap", "parquet"):
            params = {}
            if fmt == "mcap":
                params["episode"] = os.path.splitext(os.path.basename(path))[0] or "mcap"
            for name, value in (mapping or {}).items():
                if isinstance(value, (list, tuple)):
                    value = ",".join(str(v) for v in value)
                params[name] = value
        elif mapping:
            raise ValueError("a mapping is read only for MCAP and Parquet files")
        return self._upload(dataset_id, _file_pieces(path), fmt, key, params)

    def upload_rows(
        self,
        dataset_id: str,
        rows: Iterable[Mapping[str, Any]],
        idempotency_key: Optional[str] = None,
    ) -> UploadReport:
        """Upload transitions given as dicts in the NDJSON row layout (§5.1a), streamed."""
        return self._upload(dataset_id, _ndjson_pieces(rows), "ndjson", idempotency_key)

    def upload_arrays(
        self,
        dataset_id: str,
        *,
        state: Any,
        action: Any,
        next_state: Any,
        episode: Any = "episode-0",
        t: Any = None,
        feature: Any = None,
        propensity: Any = None,
        reward: Any = None,
        idempotency_key: Optional[str] = None,
    ) -> UploadReport:
        """Upload transitions given as numpy arrays: ``state`` and ``next_state`` of shape
        (rows, state dims), ``action`` of shape (rows,) holding indices or names, ``feature``
        (rows, feature dims) and optional ``propensity`` and ``reward`` (rows,).

        ``episode`` is one label for all rows or one per row; ``t`` defaults to 0, 1, 2, ...
        within each episode, in row order.
        """
        rows = _array_rows(state, action, next_state, episode, t, feature, propensity, reward)
        return self._upload(dataset_id, _ndjson_pieces(rows), "ndjson", idempotency_key)

    def upload_frame(
        self, dataset_id: str, frame: Any, idempotency_key: Optional[str] = None
    ) -> UploadReport:
        """Upload a pandas DataFrame, streamed in pieces of 4096 rows.

        Two layouts are read. With a ``state`` column, each row is an NDJSON record: ``state``,
        ``next_state`` and ``feature`` cells hold sequences (lists or arrays). Otherwise the
        columns are those of the CSV wire format: ``episode``, ``t``, one column per state and
        feature dimension by its schema name, ``action`` and ``next_`` plus each state name,
        with optional ``propensity`` and ``reward``.
        """
        if "state" in frame.columns:
            pieces = _ndjson_pieces(_frame_rows(frame))
            return self._upload(dataset_id, pieces, "ndjson", idempotency_key)
        return self._upload(dataset_id, _frame_pieces(frame), "csv", idempotency_key)

    def upload(self, dataset_id: str, data: Any, **kwargs: Any) -> UploadReport:
        """Upload a file path, a pandas DataFrame or an iterable of row dicts (by its type)."""
        if isinstance(data, (str, os.PathLike)):
            return self.upload_file(dataset_id, data, **kwargs)
        if hasattr(data, "iloc") and hasattr(data, "columns"):
            return self.upload_frame(dataset_id, data, **kwargs)
        return self.upload_rows(dataset_id, data, **kwargs)

    def _upload(
        self,
        dataset_id: str,
        pieces: Iterator[bytes],
        fmt: str,
        key: Optional[str],
        params: Optional[Mapping[str, Any]] = None,
    ) -> UploadReport:
        headers = {"content-type": UPLOAD_CONTENT_TYPES[fmt]}
        if key:
            headers["idempotency-key"] = key
        body = self._request(
            "POST",
            f"/v1/datasets/{dataset_id}/transitions",
            data=pieces,
            headers=headers,
            params=params,
        )
        return UploadReport.from_json(body)

    # -- moments -----------------------------------------------------------------------------

    def moments(
        self,
        dataset_id: str,
        points: Sequence[Sequence[float]],
        estimator: Optional[Mapping[str, Any]] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/datasets/{id}/moments``: μ, σ, standard errors and diagnostics per point
        and action, now, for at most ``--max-moment-points`` points. Points are the state then
        the feature. μ and σ are ``None`` where a pair is undefined."""
        body: Dict[str, Any] = {"points": [list(map(float, p)) for p in points]}
        if estimator is not None:
            body["estimator"] = dict(estimator)
        return self._request("POST", f"/v1/datasets/{dataset_id}/moments", json=body)

    # -- jobs --------------------------------------------------------------------------------

    def submit_job(self, spec: Mapping[str, Any]) -> Job:
        """``POST /v1/jobs`` with a full job spec (docs/design.md §5.1a); the job as queued."""
        return Job.from_json(self._request("POST", "/v1/jobs", json=dict(spec)))

    def plan(
        self,
        dataset_id: str,
        publish_as: str,
        planner: Optional[Mapping[str, Any]] = None,
        estimator: Optional[Mapping[str, Any]] = None,
        feature: Optional[Mapping[str, Any]] = None,
    ) -> Job:
        """Queue a plan job that publishes its policy as ``publish_as``."""
        spec: Dict[str, Any] = {"kind": "plan", "dataset": dataset_id, "publish_as": publish_as}
        for key, value in (("planner", planner), ("estimator", estimator), ("feature", feature)):
            if value is not None:
                spec[key] = dict(value)
        return self.submit_job(spec)

    def estimate(
        self,
        dataset_id: str,
        points: Optional[Sequence[Sequence[float]]] = None,
        estimator: Optional[Mapping[str, Any]] = None,
        planner: Optional[Mapping[str, Any]] = None,
    ) -> Job:
        """Queue an estimate job (at ``points``, or at the planner's supporting states)."""
        spec: Dict[str, Any] = {"kind": "estimate", "dataset": dataset_id}
        if points is not None:
            spec["points"] = [list(map(float, p)) for p in points]
        for key, value in (("estimator", estimator), ("planner", planner)):
            if value is not None:
                spec[key] = dict(value)
        return self.submit_job(spec)

    def jobs(self, status: Optional[str] = None, limit: Optional[int] = None) -> List[Job]:
        """``GET /v1/jobs``: newest first, optionally of one status."""
        params: Dict[str, Any] = {}
        if status is not None:
            params["status"] = status
        if limit is not None:
            params["limit"] = limit
        return [Job.from_json(j) for j in self._request("GET", "/v1/jobs", params=params)]

    def job(self, job_id: str) -> Job:
        """``GET /v1/jobs/{id}``."""
        return Job.from_json(self._request("GET", f"/v1/jobs/{job_id}"))

    def cancel(self, job_id: str) -> Job:
        """``POST /v1/jobs/{id}/cancel``: a queued job at once, a running one at its next
        checkpoint; :class:`~causalnav.errors.Conflict` if it already finished."""
        return Job.from_json(self._request("POST", f"/v1/jobs/{job_id}/cancel"))

    def wait(
        self,
        job: Union[str, Job],
        progress: Union[bool, ProgressCallback] = False,
        poll_seconds: float = 0.25,
        timeout: Optional[float] = None,
    ) -> Job:
        """Poll a job until it finishes; the succeeded job, or :class:`JobFailed`.

        ``progress=True`` draws a bar with the stage on stderr; a callable is called with each
        polled :class:`Job` instead. ``timeout`` (seconds) raises ``TimeoutError``, leaving the
        job running.
        """
        job_id = job.id if isinstance(job, Job) else job
        report = _progress_bar if progress is True else progress or None
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            current = self.job(job_id)
            if report is not None:
                report(current)
            if current.finished:
                if report is _progress_bar:
                    sys.stderr.write("\n")
                if current.status != "succeeded":
                    raise JobFailed(current.raw)
                return current
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {current.status} after {timeout} s")
            time.sleep(poll_seconds)

    # -- policies ----------------------------------------------------------------------------

    def policies(self) -> List[PolicyVersion]:
        """``GET /v1/policies``: every name's current version."""
        return [PolicyVersion.from_json(p) for p in self._request("GET", "/v1/policies")]

    def policy(self, name: str) -> List[PolicyVersion]:
        """``GET /v1/policies/{name}``: every version, oldest first (one has ``current``)."""
        body = self._request("GET", f"/v1/policies/{name}")
        return [PolicyVersion.from_json(p) for p in body["versions"]]

    def action(
        self,
        policy: str,
        state: Sequence[float],
        feature: Sequence[float] = (),
        version: Optional[int] = None,
    ) -> Action:
        """``POST /v1/policies/{name}/action``, the REST form of ``GetAction`` (robot scope);
        ``policy`` is ``name`` or ``name@version``. Prefer :class:`PlannerClient` in loops."""
        body: Dict[str, Any] = {
            "state": [float(s) for s in state],
            "feature": [float(c) for c in feature],
        }
        if version is not None:
            body["version"] = int(version)
        return Action.from_json(self._request("POST", f"/v1/policies/{policy}/action", json=body))

    # -- operations --------------------------------------------------------------------------

    def healthz(self) -> Dict[str, Any]:
        """``GET /healthz``: the process is alive."""
        return self._request("GET", "/healthz")

    def readyz(self) -> Dict[str, Any]:
        """``GET /readyz``: the store answers and every required policy is loaded;
        :class:`~causalnav.errors.Unavailable` otherwise."""
        return self._request("GET", "/readyz")

    def metrics(self) -> str:
        """``GET /metrics``: Prometheus text."""
        return self._request("GET", "/metrics")

    def openapi(self) -> Dict[str, Any]:
        """``GET /openapi.json``: the server's OpenAPI document."""
        return self._request("GET", "/openapi.json")


def _error_from(reply: "requests.Response") -> CausalnavError:
    try:
        error = reply.json()["error"]
        code, message = error["code"], error["message"]
    except (ValueError, KeyError, TypeError):
        text = reply.text[:200]
        return TransportError("transport", f"HTTP {reply.status_code} without an error body: {text}",
                              status=reply.status_code)
    details = {k: v for k, v in error.items() if k not in ("code", "message")}
    return error_class(code)(code, message, details, status=reply.status_code)


def _progress_bar(job: Job) -> None:
    width = 30
    filled = int(round(job.progress * width)) if math.isfinite(job.progress) else 0
    bar = "#" * filled + "-" * (width - filled)
    sys.stderr.write(f"\r[{bar}] {job.progress * 100:5.1f}%  {job.status:<9} {job.stage:<24}")
    sys.stderr.flush()
