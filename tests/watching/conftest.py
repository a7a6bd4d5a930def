"""A real executive in front of the example skill server, and the recording proxy in front of
it: as it is (the executive offers WatchOperationBatches) or refusing the batch stream (an
executive that predates it, answering UNIMPLEMENTED)."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator

import grpc
import pytest
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc

from tests.support.processes import (
    BTEXEC,
    REPO,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)
from tests.watching.proxy import BATCHES, RecordingProxy, recording_proxy


@pytest.fixture(scope="package")
def executive() -> Iterator[ServerProcess]:
    with (
        started(skill_server_argv("basic.py")) as skill_server,
        started(executive_argv(skill_server.address, extra=["--no-world"])) as server,
    ):
        yield server


@pytest.fixture(params=["batches", "older executive"])
def proxy(request: pytest.FixtureRequest, executive: ServerProcess) -> Iterator[RecordingProxy]:
    """The executive through the proxy: as it is, or without WatchOperationBatches."""
    refused = frozenset({BATCHES}) if request.param == "older executive" else frozenset()
    with recording_proxy(executive.address, refused) as proxy:
        yield proxy


def per_event(address: str, name: str, token: str = "") -> list[ex.NodeStateEvent]:
    """The operation's events as WatchOperation sends them, straight from the executive:
    what every client path must show, in this order."""
    metadata = (("authorization", f"Bearer {token}"),) if token else None
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = ex.WatchOperationRequest(name=name)
        return list(stub.WatchOperation(request, timeout=60, metadata=metadata))


def expected_watches(proxy: RecordingProxy, count: int) -> list[str]:
    """The watch calls `count` watches on one connection make: batches each time, or (the
    batch stream refused) one try, then WatchOperation each time."""
    if BATCHES in proxy.refused:
        return ["WatchOperationBatches"] + ["WatchOperation"] * count
    return ["WatchOperationBatches"] * count


def btexec(
    address: str, *args: str, answers: str | None = None, token: str = ""
) -> subprocess.CompletedProcess[str]:
    """The real `btexec ARGS` against `address` (stdin `answers`, BTEXEC_TOKEN `token`)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("BTEXEC_")}
    if token:
        env["BTEXEC_TOKEN"] = token
    return subprocess.run(
        [BTEXEC, *args, "--address", address],
        env=env,
        input=answers,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
