"""The Python client against a real server (conftest.py): every REST route and every RPC."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pandas as pd
import pytest

import causalnav
from causalnav import (
    Conflict,
    InvalidRequest,
    JobFailed,
    NotFound,
    PermissionDenied,
    PlannerClient,
    RestClient,
    Unauthenticated,
)

from conftest import ADMIN, ROBOT, ROOT

EXAMPLES = ROOT / "examples"
SCHEMA = json.loads((EXAMPLES / "schema.json").read_text())
# Shift per step of each action of the example schema, for the synthetic logs below.
STEP = 0.25
PARAMS = np.array([a["params"] for a in SCHEMA["actions"]], dtype=float)


def synthetic(n: int, seed: int):
    """Logs whose true mean shift is exactly STEP * params(action), with small noise."""
    rng = np.random.default_rng(seed)
    state = rng.uniform(-2, 2, size=(n, 2))
    action = rng.integers(0, len(PARAMS), size=n)
    noise = rng.normal(0.0, 0.01, size=(n, 2))
    next_state = state + STEP * PARAMS[action] + noise
    feature = np.full((n, 1), 0.6)
    episode = np.repeat([f"run-{i}" for i in range(n // 100)], 100)
    return state, action, next_state, feature, episode


@pytest.fixture(scope="module")
def planned(server):
    """A dataset from the example logs and a policy planned on it, shared by the query tests."""
    rest = RestClient(server.rest_url, token=ADMIN)
    ds = rest.create_dataset(SCHEMA, name="py-planned")
    rest.upload(ds.id, EXAMPLES / "track.ndjson")
    spec = json.loads((EXAMPLES / "plan-job.json").read_text())
    job = rest.plan(ds.id, "py-track", planner=spec["planner"], estimator=spec["estimator"],
                    feature=spec["feature"])
    seen = []
    done = rest.wait(job, progress=seen.append, poll_seconds=0.05, timeout=600)
    yield ds, done, seen
    rest.close()


def test_file_upload_is_replayed_by_its_content_key(rest):
    ds = rest.create_dataset(SCHEMA, name="py-file")
    path = EXAMPLES / "track.ndjson"
    lines = path.read_text().splitlines()
    first = rest.upload_file(ds.id, path)
    assert (first.inserted, first.total, first.idempotent_replay) == (len(lines), len(lines), False)
    again = rest.upload(ds.id, path)
    assert again.idempotent_replay and again.total == len(lines)
    # Counted per action as the file holds them.
    names = [a["name"] for a in SCHEMA["actions"]]
    per_action = [sum(json.loads(l)["action"] == n for l in lines) for n in names]
    assert first.inserted_per_action == per_action
    assert rest.dataset(ds.id).counts_per_action == dict(zip(names, per_action))


def test_arrays_upload_carries_the_numbers_the_estimators_read(rest):
    ds = rest.create_dataset(SCHEMA, name="py-arrays")
    state, action, next_state, feature, episode = synthetic(3000, seed=7)
    report = rest.upload_arrays(ds.id, state=state, action=action, next_state=next_state,
                                feature=feature, episode=episode)
    assert report.inserted == 3000 and report.total == 3000
    assert report.inserted_per_action == np.bincount(action, minlength=len(PARAMS)).tolist()
    view = rest.dataset(ds.id)
    # Bounds cover the logged states and next states.
    xs = np.concatenate([state[:, 0], next_state[:, 0]])
    np.testing.assert_allclose(view.raw["state_bounds"]["x"], [xs.min(), xs.max()])
    # Regression's μ at the centre is the mean logged shift of each action: STEP * params.
    reply = rest.moments(ds.id, [[0.0, 0.0, 0.6]], estimator={"estimator": "regression"})
    for i, moments in enumerate(reply["points"][0]["actions"]):
        np.testing.assert_allclose(moments["mu"], STEP * PARAMS[i], atol=0.01)


def test_frame_uploads_in_both_layouts_match_the_arrays(rest):
    state, action, next_state, feature, episode = synthetic(1000, seed=3)
    names = [a["name"] for a in SCHEMA["actions"]]
    t = np.tile(np.arange(100), 10)
    wide = pd.DataFrame({
        "episode": episode, "t": t, "x": state[:, 0], "y": state[:, 1],
        "friction": feature[:, 0], "action": [names[a] for a in action],
        "next_x": next_state[:, 0], "next_y": next_state[:, 1],
    })
    nested = pd.DataFrame({
        "episode": episode, "t": t, "state": list(state), "feature": list(feature),
        "action": action, "next_state": list(next_state),
    })
    results = []
    for frame in (wide, nested):
        ds = rest.create_dataset(SCHEMA, name="py-frame")
        report = rest.upload(ds.id, frame)
        assert report.inserted == 1000
        results.append(rest.moments(ds.id, [[0.5, -0.5, 0.6]], estimator={"estimator": "regression"}))
    assert results[0]["points"] == results[1]["points"]


def test_a_bad_row_is_refused_by_row_and_column_and_nothing_is_stored(rest):
    ds = rest.create_dataset(SCHEMA, name="py-bad")
    rows = [
        {"episode": "e", "t": 0, "state": [0, 0], "feature": [0.5], "action": "east",
         "next_state": [0.2, 0]},
        {"episode": "e", "t": 1, "state": [0.2, 0], "feature": [0.5], "action": "up",
         "next_state": [0.2, 0.2]},
    ]
    with pytest.raises(InvalidRequest) as err:
        rest.upload_rows(ds.id, rows)
    assert err.value.code == "invalid_row" and err.value.status == 400
    assert err.value.details["row"] == 2 and err.value.details["column"] == "action"
    assert rest.dataset(ds.id).count == 0


def test_a_key_reused_for_another_body_is_a_conflict(rest):
    ds = rest.create_dataset(SCHEMA, name="py-key")
    state, action, next_state, feature, _ = synthetic(200, seed=1)
    kwargs = dict(state=state, action=action, next_state=next_state, feature=feature)
    rest.upload_arrays(ds.id, idempotency_key="k-1", **kwargs)
    with pytest.raises(Conflict) as err:
        rest.upload_arrays(ds.id, idempotency_key="k-1", **{**kwargs, "state": state + 1.0})
    assert err.value.code == "idempotency_conflict" and err.value.status == 409
    assert rest.dataset(ds.id).count == 200


def test_route_errors_are_typed(server, rest):
    with pytest.raises(NotFound) as err:
        rest.dataset("00000000-0000-0000-0000-000000000000")
    assert err.value.status == 404
    with pytest.raises(InvalidRequest) as err:
        rest.create_dataset({**SCHEMA, "feature": []})
    assert err.value.code == "bad_request" and "feature" in err.value.message
    with RestClient(server.rest_url, token="not-a-real-token-at-all") as wrong:
        with pytest.raises(Unauthenticated):
            wrong.datasets()
    with RestClient(server.rest_url, token=ROBOT) as robot:
        with pytest.raises(PermissionDenied) as err:
            robot.datasets()
        assert err.value.status == 403
    with pytest.raises(ValueError, match="extension"):
        rest.upload_file("00000000-0000-0000-0000-000000000000", ROOT / "README.md")


def test_plan_job_is_waited_for_with_rising_progress(planned, rest):
    ds, job, seen = planned
    assert job.status == "succeeded" and job.progress == 1.0
    assert job.artifact == {"type": "policy", "name": "py-track", "version": 1}
    progress = [j.progress for j in seen]
    assert progress == sorted(progress) and progress[-1] == 1.0
    assert {j.id for j in seen} == {job.id}
    assert any(j.id == job.id for j in rest.jobs(status="succeeded"))
    assert rest.job(job.id).result == job.result
    current = [p for p in rest.policy("py-track") if p.current]
    assert len(current) == 1 and current[0].job == job.id and current[0].dataset == ds.id
    assert any(p.name == "py-track" for p in rest.policies())


def test_a_cancelled_job_raises_and_a_finished_one_cannot_be_cancelled(idle_server, planned, rest):
    # A server without workers keeps the job queued, so the cancel always wins the race.
    with RestClient(idle_server.rest_url, token=ADMIN) as idle:
        ds = idle.create_dataset(SCHEMA, name="py-cancel")
        idle.upload(ds.id, EXAMPLES / "track.ndjson")
        job = idle.estimate(ds.id, points=[[0.0, 0.0, 0.6]])
        assert idle.job(job.id).status == "queued"
        assert idle.cancel(job.id).status == "cancelled"
        with pytest.raises(JobFailed) as err:
            idle.wait(job, poll_seconds=0.05, timeout=60)
        assert err.value.job["status"] == "cancelled" and err.value.code == "job_cancelled"
        # Cancelling again is idempotent.
        assert idle.cancel(job.id).status == "cancelled"
    _, succeeded, _ = planned
    with pytest.raises(Conflict) as err:
        rest.cancel(succeeded.id)
    assert err.value.status == 409 and "already succeeded" in err.value.message


def test_grpc_and_rest_actions_agree(planned, planner, server):
    states = [[x, y] for x in np.linspace(-1.5, 1.5, 7) for y in np.linspace(-1.5, 1.5, 7)]
    features = [[0.6]] * len(states)
    batch = planner.actions("py-track", states, features)
    with RestClient(server.rest_url, token=ROBOT) as robot:
        for state, answer in zip(states, batch):
            one = planner.action("py-track", state, [0.6])
            by_rest = robot.action("py-track", state, [0.6])
            assert (one.action, one.value) == (answer.action, answer.value)
            assert (by_rest.action, by_rest.value) == (answer.action, answer.value)
            assert by_rest.q_values == answer.q_values
            defined = [q if q is not None else -np.inf for q in answer.q_values]
            assert answer.action == int(np.argmax(defined))
    # Small batches give the same answers as one.
    assert planner.actions("py-track", states, features, batch_size=5) == batch


def test_stream_session_in_lockstep_and_many_at_once(planned, planner):
    states = [[x, 0.3] for x in np.linspace(-1.5, 1.5, 50)]
    expected = planner.actions("py-track", states, [[0.6]] * len(states))
    with planner.session("py-track") as session:
        lockstep = [session.action(s, [0.6]) for s in states]
        windowed = list(session.actions(states, [[0.6]] * len(states)))
    strip = lambda a: (a.action, a.value, a.q_values, a.policy_version)
    assert [strip(a) for a in lockstep] == [strip(a) for a in expected]
    assert [strip(a) for a in windowed] == [strip(a) for a in expected]


def test_a_bad_message_fails_alone_and_the_stream_goes_on(planned, planner):
    with planner.session("py-track") as session:
        with pytest.raises(InvalidRequest) as err:
            session.action([1.0, 2.0, 3.0], [0.6])
        assert err.value.code == "invalid_query" and err.value.status == "INVALID_ARGUMENT"
        assert session.action([0.0, 0.0], [0.6]).policy_version >= 1
        # Many at once: the answers before the bad state arrive, then its error is raised, and
        # the session's own stream is still in step afterwards.
        states = [[0.1, 0.1], [0.2, 0.2], [9.0], [0.3, 0.3], [0.4, 0.4]]
        answered = []
        with pytest.raises(InvalidRequest):
            for answer in session.actions(states, [[0.6]] * 5):
                answered.append(answer)
        assert len(answered) == 2
        # A reply out of step would carry another request's id and raise TransportError.
        again = session.action([0.4, 0.4], [0.6])
        assert again.value == planner.action("py-track", [0.4, 0.4], [0.6]).value


def test_rpc_errors_carry_the_servers_code_and_details(planned, planner, server):
    with pytest.raises(NotFound) as err:
        planner.action("no-such-policy", [0.0, 0.0], [0.6])
    assert err.value.code == "not_found" and err.value.status == "NOT_FOUND"
    with pytest.raises(InvalidRequest) as err:
        planner.action("py-track", [0.0], [0.6])
    assert err.value.code == "invalid_query"
    with PlannerClient(server.grpc_target, token="not-a-real-token-at-all") as wrong:
        with pytest.raises(Unauthenticated):
            wrong.action("py-track", [0.0, 0.0], [0.6])
    with pytest.raises(PermissionDenied):
        planner.policy("py-track")


def test_get_policy_describes_the_published_version(planned, admin_planner):
    _, job, _ = planned
    info = admin_planner.policy("py-track")
    assert info.version == job.artifact["version"] and info.job_id == job.id
    assert info.action_names == [a["name"] for a in SCHEMA["actions"]]
    assert info.state_names == ["x", "y"] and info.feature_names == ["friction"]
    assert info.supporting_states == 256
    assert info.settings["planner"]["gamma"] == 0.9


def test_operational_routes(rest):
    assert rest.healthz()["status"] == "ok"
    assert rest.readyz()["status"] == "ready"
    assert "/v1/datasets" in rest.openapi()["paths"]
    assert "causalnav" in rest.metrics()


def test_the_package_exports_what_it_documents():
    for name in causalnav.__all__:
        assert getattr(causalnav, name).__doc__, name


def test_a_ros2_bag_from_an_independent_writer_is_resampled(rest, tmp_path):
    import mcap_writer

    schema = {
        "name": "py-bag",
        "state": [{"name": "x", "kind": "linear"}, {"name": "y", "kind": "linear"},
                  {"name": "yaw", "kind": "angle"}],
        "features": [{"name": "grip"}],
        "action_params": ["v", "w"],
        "actions": [{"name": "stop", "params": [0.0, 0.0]},
                    {"name": "forward", "params": [0.5, 0.0]}],
    }
    ds = rest.create_dataset(schema)
    base = 1_700_000_000 * 10**9
    messages = []
    # Odometry at 20 Hz for 2 s along y = 0.1 x, yaw 0.2; "forward" before even ticks,
    # "stop" before odd ones, and one command far from both before tick 7.
    for i in range(41):
        t = i / 20
        if i % 2 == 0:
            k = i // 2
            v = 0.5 if k % 2 == 0 else 0.0
            if k == 7:
                v = 3.0
            messages.append(("/cmd_vel", "geometry_msgs/msg/Twist", base + i * 50_000_000 - 1_000_000,
                             mcap_writer.twist(v, 0.0)))
        messages.append(("/odom", "nav_msgs/msg/Odometry", base + i * 50_000_000,
                         mcap_writer.odometry(t, 0.5 * t, 0.05 * t, 0.2, 0.5, 0.0)))
    path = tmp_path / "yard-run.mcap"
    mcap_writer.write(str(path), messages)
    report = rest.upload_file(ds.id, path, mapping={"feature": [0.8], "tolerance": 0.1})
    # 21 ticks: 20 rows, less the one whose command was 2.5 from the nearest action.
    assert report.inserted == 19
    summary = report.import_summary
    assert (summary["pose_messages"], summary["command_messages"]) == (41, 21)
    assert (summary["ticks"], summary["beyond_tolerance"], summary["episodes"]) == (21, 1, 1)
    assert rest.dataset(ds.id).counts_per_action == {"stop": 9, "forward": 10}
    # The rows carry the interpolated poses: μ of "forward" is the 0.1 s step along the line.
    reply = rest.moments(ds.id, [[0.5, 0.05, 0.2, 0.8]],
                         estimator={"estimator": "regression", "k": 8, "k_reg": 4})
    forward = reply["points"][0]["actions"][1]["mu"]
    np.testing.assert_allclose(forward, [0.05, 0.005, 0.0], atol=1e-9)
    # The same file again is a replay; with another mapping, a key conflict.
    assert rest.upload_file(ds.id, path, mapping={"feature": [0.8], "tolerance": 0.1}).idempotent_replay
    with pytest.raises(Conflict):
        rest.upload_file(ds.id, path, mapping={"feature": [0.8], "tolerance": 0.2})
    with pytest.raises(InvalidRequest) as err:
        rest.upload_file(ds.id, path, mapping={"pose_topic": "/robot/odom", "feature": [0.8]},
                         idempotency_key=False)
    assert "no messages on `/robot/odom`" in err.value.message


def test_a_lerobot_parquet_file_written_by_pyarrow_becomes_transitions(rest, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    ds = rest.create_dataset(SCHEMA, name="py-parquet")
    names = [a["name"] for a in SCHEMA["actions"]]
    rng = np.random.default_rng(11)
    frames = []
    for episode in range(3):
        state = np.zeros(2)
        for frame in range(40):
            a = int(rng.integers(len(PARAMS)))
            frames.append((episode, frame, state.astype(np.float32), a))
            state = state + STEP * PARAMS[a]
    table = pa.table({
        "episode_index": pa.array([f[0] for f in frames], pa.int64()),
        "frame_index": pa.array([f[1] for f in frames], pa.int64()),
        "observation.state": pa.FixedSizeListArray.from_arrays(
            pa.array(np.concatenate([f[2] for f in frames]), pa.float32()), 2),
        "action": pa.FixedSizeListArray.from_arrays(
            pa.array(np.concatenate([PARAMS[f[3]] for f in frames]), pa.float32()), 2),
        "friction": pa.array([0.6] * len(frames), pa.float64()),
    })
    path = tmp_path / "episodes.parquet"
    pq.write_table(table, path, row_group_size=50)
    report = rest.upload_file(ds.id, path)
    # 40 frames per episode pair into 39 transitions.
    assert report.inserted == 3 * 39
    summary = report.import_summary
    assert (summary["format"], summary["layout"], summary["episodes"]) == ("parquet", "frames", 3)
    per_action = [0] * len(PARAMS)
    for f in frames:
        if f[1] < 39:
            per_action[f[3]] += 1
    assert rest.dataset(ds.id).counts_per_action == dict(zip(names, per_action))
    # Each transition's shift is exactly STEP * params of its action.
    reply = rest.moments(ds.id, [[0.0, 0.0, 0.6]], estimator={"estimator": "regression"})
    for i, moments in enumerate(reply["points"][0]["actions"]):
        if per_action[i]:
            np.testing.assert_allclose(moments["mu"], STEP * PARAMS[i], atol=1e-6)
