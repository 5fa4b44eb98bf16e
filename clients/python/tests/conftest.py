"""A real causalnav server per test session, on ephemeral ports, with a fresh SQLite file.

The binary is ``$CAUSALNAV_BIN``, or else the newest of the checkout's ``target/debug`` and
``target/release`` builds (``cargo test`` and ``cargo build`` leave one there).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import threading
import time

import pytest

from causalnav import PlannerClient, RestClient

ROOT = pathlib.Path(__file__).resolve().parents[3]
ADMIN = "python-admin-token-0123456789"
ROBOT = "python-robot-token-0123456789"


def server_binary() -> pathlib.Path:
    named = os.environ.get("CAUSALNAV_BIN")
    if named:
        return pathlib.Path(named)
    built = [ROOT / "target" / p / "causalnav" for p in ("debug", "release")]
    built = [p for p in built if p.is_file()]
    if not built:
        raise RuntimeError(
            "no causalnav binary: run `cargo build` in the checkout or set CAUSALNAV_BIN"
        )
    return max(built, key=lambda p: p.stat().st_mtime)


class Server:
    """A running ``causalnav serve`` whose addresses come from its own start-up log line."""

    def __init__(self, workdir: pathlib.Path, *extra: str) -> None:
        self.log: list = []
        self.process = subprocess.Popen(
            [
                str(server_binary()),
                "serve",
                "--database-url", f"sqlite:{workdir / 'db.sqlite'}",
                "--rest-addr", "127.0.0.1:0",
                "--grpc-addr", "127.0.0.1:0",
                "--admin-token", ADMIN,
                "--robot-token", ROBOT,
                "--log-format", "json",
                "--policy-refresh-ms", "100",
                *extra,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        ready = threading.Event()
        addresses = {}

        def read_log() -> None:
            assert self.process.stdout is not None
            for line in self.process.stdout:
                self.log.append(line)
                try:
                    event = json.loads(line)
                except ValueError:
                    continue
                if event.get("message") == "causalnav serving":
                    addresses.update(rest=event["rest_addr"], grpc=event["grpc_addr"])
                    ready.set()
            ready.set()

        threading.Thread(target=read_log, daemon=True).start()
        if not ready.wait(60) or not addresses:
            self.process.kill()
            raise RuntimeError("causalnav serve did not start:\n" + "".join(self.log[-20:]))
        self.rest_url = f"http://{addresses['rest']}"
        self.grpc_target = addresses["grpc"]

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("causalnav"))
    yield s
    s.stop()


@pytest.fixture(scope="session")
def idle_server(tmp_path_factory):
    """A server that runs no jobs (``--workers 0``): submitted jobs stay queued."""
    s = Server(tmp_path_factory.mktemp("causalnav-idle"), "--workers", "0")
    yield s
    s.stop()


@pytest.fixture()
def rest(server):
    with RestClient(server.rest_url, token=ADMIN) as client:
        yield client


@pytest.fixture()
def planner(server):
    with PlannerClient(server.grpc_target, token=ROBOT) as client:
        yield client


@pytest.fixture()
def admin_planner(server):
    with PlannerClient(server.grpc_target, token=ADMIN) as client:
        yield client


def wait_until(predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False
