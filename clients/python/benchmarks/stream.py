"""Throughput of the Python client's action queries against a 4096-state policy.

Needs a running server (a release build: `cargo run --release -- serve --insecure-no-auth`).
Plans a 4096-state policy on the quickstart logs, then times, in interleaved rounds:

- ``session``: ``ActionSession.action``, one state per round trip on one stream (a control loop);
- ``many``: ``ActionSession.actions``, the states fed to a stream straight from the list;
- ``batch``: ``PlannerClient.actions`` (``GetActions``, 1024 states per call);
- ``unary``: ``PlannerClient.action`` (``GetAction``), one call per state;
- ``rust-stream``: the baseline, ``causalnav loadtest --rpc stream --concurrency 1`` (the Rust
  client, one request in flight on one stream, as ``session``), when ``--cli`` names the binary.

    python clients/python/benchmarks/stream.py --cli target/release/causalnav

Prints actions per second per mode (the median over rounds) and each as a ratio of the Rust
baseline measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import time

import numpy as np

from causalnav import PlannerClient, RestClient

ROOT = pathlib.Path(__file__).resolve().parents[3]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rest-url", default=os.environ.get("CAUSALNAV_REST_URL", "http://127.0.0.1:8080"))
    parser.add_argument("--grpc", default=os.environ.get("CAUSALNAV_GRPC", "127.0.0.1:50051"))
    parser.add_argument("--token", default=os.environ.get("CAUSALNAV_TOKEN"))
    parser.add_argument("--robot-token", default=os.environ.get("CAUSALNAV_ROBOT_TOKEN"))
    parser.add_argument("--cli", help="a causalnav binary, for the Rust baseline")
    parser.add_argument("--actions", type=int, default=20000, help="queries per mode per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--support", type=int, default=4096)
    args = parser.parse_args()
    robot = args.robot_token or args.token

    rest = RestClient(args.rest_url, token=args.token)
    schema = json.loads((ROOT / "examples" / "schema.json").read_text())
    dataset = rest.create_dataset(schema, name="python-stream-bench")
    rest.upload(dataset.id, ROOT / "examples" / "track.ndjson")
    policy = f"python-stream-bench-{args.support}"
    job = rest.plan(dataset.id, policy,
                    planner={"support": {"layout": "grid", "n": args.support}, "gamma": 0.9,
                             "max_iterations": 30,
                             "reward": {"kind": "expression", "expr": "-(x*x + y*y)"}},
                    feature={"kind": "from_data"})
    rest.wait(job, progress=True)
    client = PlannerClient(args.grpc, token=robot)
    info = client.policy(policy) if args.token else None
    if info is not None:
        assert info.supporting_states == args.support, info

    rng = np.random.default_rng(0)
    states = rng.uniform(-2.0, 2.0, size=(args.actions, 2)).tolist()
    features = [[0.6]] * len(states)

    def session() -> None:
        with client.session(policy) as s:
            for state in states:
                s.action(state, [0.6])

    def many() -> None:
        with client.session(policy) as s:
            for _ in s.actions(states, features):
                pass

    def batch() -> None:
        client.actions(policy, states, features, batch_size=1024)

    def unary() -> None:
        for state in states[: len(states) // 4]:
            client.action(policy, state, [0.6])

    def rust_stream() -> float:
        env = dict(os.environ)
        if robot:
            env["CAUSALNAV_TOKEN"] = robot
        out = subprocess.run(
            [args.cli, "loadtest", "--grpc-url", f"http://{args.grpc}", "--policy", policy,
             "--rpc", "stream", "--concurrency", "1", "--duration-secs", "4",
             "--state", "0,0", "--spread", "2", "--feature", "0.6"],
            env=env, capture_output=True, text=True, check=True)
        return float(json.loads(out.stdout)["qps"])

    modes = {"session": (session, len(states)), "many": (many, len(states)),
             "batch": (batch, len(states)), "unary": (unary, len(states) // 4)}
    rates = {name: [] for name in modes}
    if args.cli:
        rates["rust-stream"] = []
    for _ in range(args.rounds):
        for name, (run, n) in modes.items():
            began = time.perf_counter()
            run()
            rates[name].append(n / (time.perf_counter() - began))
        if args.cli:
            rates["rust-stream"].append(rust_stream())
    median = {name: statistics.median(r) for name, r in rates.items()}
    base = median.get("rust-stream")
    print(f"policy {policy}: {args.support} supporting states; {args.actions} queries per mode, "
          f"{args.rounds} rounds (median)")
    for name, rate in median.items():
        ratio = f"  {rate / base:5.2f}x rust-stream" if base else ""
        print(f"  {name:<12} {rate:10.0f} actions/s{ratio}")
    print(json.dumps({"actions_per_second": median, "rounds": rates}))


if __name__ == "__main__":
    main()
