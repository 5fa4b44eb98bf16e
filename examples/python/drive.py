"""A whole causalnav story in one script: log, upload, plan, drive.

A simulated point robot on two surfaces (grip 0.9 and 0.4) is driven by a biased operator: it
heads for the origin most of the time, and on the slippery surface it mostly waits. Those logs
go to the service as numpy arrays. Two plan jobs learn a motion model from them, one with the
doubly robust (DR) estimator and one with plain Regression, and solve a policy that brings the
robot to the origin. The robot then drives with each policy, one gRPC query per control step
over a stream, and the script compares them with the operator and with random driving.

Here the operator's choice depends only on what is logged (the state and the surface), so
Regression's neighbourhoods are not biased much and the two policies come out about equal; the
race-track experiment (docs/experiments/race-track.md) is where the estimators part ways.

Run a server first (`cargo run --release -- serve --insecure-no-auth`), then:

    pip install ./clients/python numpy
    python examples/python/drive.py

Settings come from the environment: CAUSALNAV_REST_URL (http://127.0.0.1:8080),
CAUSALNAV_GRPC (127.0.0.1:50051), CAUSALNAV_TOKEN (an admin token, when the server has tokens)
and CAUSALNAV_ROBOT_TOKEN (a robot token; the admin token otherwise).
"""

from __future__ import annotations

import os
import time

import numpy as np

from causalnav import PlannerClient, RestClient

DT = 0.25  # control period, s
ACTIONS = [("stay", (0.0, 0.0)), ("east", (1.0, 0.0)), ("west", (-1.0, 0.0)),
           ("north", (0.0, 1.0)), ("south", (0.0, -1.0))]
VELOCITY = np.array([v for _, v in ACTIONS])
SCHEMA = {
    "name": "python-example",
    "state": [{"name": "x", "kind": "linear"}, {"name": "y", "kind": "linear"}],
    "features": [{"name": "grip"}],
    "action_params": ["vx", "vy"],
    "actions": [{"name": n, "params": list(v)} for n, v in ACTIONS],
}
SURFACES = (0.9, 0.4)


def step(rng: np.random.Generator, state: np.ndarray, action: int, grip: float) -> np.ndarray:
    """The true dynamics: the commanded velocity scaled by grip, with slip noise."""
    noise = rng.normal(0.0, 0.03 + 0.05 * (1.0 - grip), size=2)
    return np.clip(state + DT * grip * VELOCITY[action] + noise, -2.0, 2.0)


def toward_origin(state: np.ndarray) -> int:
    """The action whose velocity points most nearly at the origin."""
    return int(np.argmax(VELOCITY[1:] @ -state)) + 1


def operator(rng: np.random.Generator, state: np.ndarray, grip: float) -> int:
    """The biased logging behaviour: its choice depends on the state and on the surface."""
    if grip < 0.5 and rng.random() < 0.6:
        return 0  # cautious on the slippery surface: waits
    return toward_origin(state) if rng.random() < 0.7 else int(rng.integers(len(ACTIONS)))


def collect_logs(rng: np.random.Generator, episodes: int = 60, steps: int = 40):
    rows = {"state": [], "action": [], "next_state": [], "feature": [], "episode": []}
    for e in range(episodes):
        grip = SURFACES[e % 2]
        state = rng.uniform(-2.0, 2.0, size=2)
        for _ in range(steps):
            action = operator(rng, state, grip)
            nxt = step(rng, state, action, grip)
            for key, value in (("state", state), ("action", action), ("next_state", nxt),
                               ("feature", [grip]), ("episode", f"log-{e}")):
                rows[key].append(value)
            state = nxt
    return {k: np.array(v) for k, v in rows.items()}


def drive(rng: np.random.Generator, choose, starts: np.ndarray, steps: int = 30) -> float:
    """Mean distance to the origin over the last 10 steps, over all starts and both surfaces."""
    distances = []
    for start in starts:
        for grip in SURFACES:
            state = start.copy()
            for t in range(steps):
                state = step(rng, state, choose(state, grip), grip)
                if t >= steps - 10:
                    distances.append(float(np.hypot(*state)))
    return float(np.mean(distances))


def main() -> None:
    rest_url = os.environ.get("CAUSALNAV_REST_URL", "http://127.0.0.1:8080")
    grpc_target = os.environ.get("CAUSALNAV_GRPC", "127.0.0.1:50051")
    admin = os.environ.get("CAUSALNAV_TOKEN")
    robot = os.environ.get("CAUSALNAV_ROBOT_TOKEN", admin)
    rng = np.random.default_rng(2024)
    began = time.monotonic()

    rest = RestClient(rest_url, token=admin)
    logs = collect_logs(rng)
    dataset = rest.create_dataset(SCHEMA)
    # The logs go up as numpy arrays; upload_file and upload_frame take files and DataFrames.
    report = rest.upload_arrays(dataset.id, **logs)
    counts = rest.dataset(dataset.id).counts_per_action
    print(f"uploaded {report.inserted} transitions to {dataset.id}: {counts}")

    starts = rng.uniform(-2.0, 2.0, size=(20, 2))
    results = {}
    # The same plan twice: on the de-biased (DR) moments, and on plain Regression's.
    for estimator in ("dr", "regression"):
        name = f"python-example-{estimator}"
        job = rest.plan(
            dataset.id,
            publish_as=name,
            estimator={"estimator": estimator, "k": 64, "k_reg": 16},
            planner={
                "support": {"layout": "grid", "n": 256},
                "gamma": 0.9,
                "max_iterations": 30,
                "reward": {"kind": "expression", "expr": "-(x*x + y*y)"},
            },
            feature={"kind": "from_data"},
        )
        done = rest.wait(job, progress=True)
        print(f"{estimator} plan job {done.id}: {done.detail or done.status}")
        # Drive: one query per control step, over one open stream.
        with PlannerClient(grpc_target, token=robot) as planner, planner.session(name) as s:
            results[f"policy on {estimator} moments"] = drive(
                np.random.default_rng(1), lambda x, g: s.action(x.tolist(), [g]).action, starts
            )
    operator_rng = np.random.default_rng(5)
    operator_dist = drive(np.random.default_rng(1),
                          lambda s, g: operator(operator_rng, s, g), starts)
    random_rng = np.random.default_rng(6)
    random_dist = drive(np.random.default_rng(1),
                        lambda s, g: int(random_rng.integers(len(ACTIONS))), starts)
    results["the logging operator"] = operator_dist
    results["random actions"] = random_dist
    print("mean distance to the origin over the last 10 of 30 steps (lower is better):")
    for label, distance in results.items():
        print(f"  {label:<28} {distance:.3f}")
    print(f"done in {time.monotonic() - began:.1f} s")


if __name__ == "__main__":
    main()
