"""examples/python/drive.py, run as a user would, against the test server."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from conftest import ADMIN, ROBOT, ROOT


def test_the_example_drives_to_the_goal_better_than_its_logging_operator(server):
    env = dict(os.environ, CAUSALNAV_REST_URL=server.rest_url, CAUSALNAV_GRPC=server.grpc_target,
               CAUSALNAV_TOKEN=ADMIN, CAUSALNAV_ROBOT_TOKEN=ROBOT)
    run = subprocess.run([sys.executable, str(ROOT / "examples" / "python" / "drive.py")],
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    distance = {m.group(1).strip(): float(m.group(2))
                for m in re.finditer(r"^  (.+?)\s+(\d+\.\d+)$", run.stdout, re.M)}
    assert set(distance) == {"policy on dr moments", "policy on regression moments",
                             "the logging operator", "random actions"}, run.stdout
    for estimator in ("dr", "regression"):
        assert distance[f"policy on {estimator} moments"] < distance["the logging operator"]
    assert distance["the logging operator"] < distance["random actions"]
    assert "policy iteration converged" in run.stdout
