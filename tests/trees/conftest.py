"""Real processes for the registered-tree tests: the basic skill server and an executive
(in-memory record; the persistence test starts its own on an SQLite file), shared by the
package's modules: `registry` deletes every tree a test registered."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.client import connect
from btexec.client.solution import Solution
from btexec.v1 import tree_registry_pb2 as tr
from btexec.v1 import tree_registry_pb2_grpc as tr_grpc

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started


@pytest.fixture(scope="package")
def basic() -> Iterator[ServerProcess]:
    with started(skill_server_argv("basic.py")) as server:
        yield server


@pytest.fixture(scope="package")
def executive(basic: ServerProcess) -> Iterator[ServerProcess]:
    with started(executive_argv(basic.address)) as server:
        yield server


@pytest.fixture
def registry(executive: ServerProcess) -> Iterator[tr_grpc.TreeRegistryStub]:
    """The TreeRegistry stub; every tree registered through it is deleted afterwards."""
    with grpc.insecure_channel(executive.address) as channel:
        stub = tr_grpc.TreeRegistryStub(channel)
        yield stub
        for registered in stub.ListTrees(tr.ListTreesRequest(), timeout=30).trees:
            stub.DeleteTree(tr.DeleteTreeRequest(id=registered.tree.tree_id), timeout=30)


@pytest.fixture
def solution(executive: ServerProcess, registry: tr_grpc.TreeRegistryStub) -> Iterator[Solution]:
    with connect(executive.address) as connected:
        yield connected
