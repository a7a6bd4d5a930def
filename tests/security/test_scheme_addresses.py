"""Skill servers at `unix:` / `unix-abstract:` addresses: dialed when the allowlist names
them exactly (--allow-skill-server, or --skill-server), refused otherwise, never dialed then."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from btexec.client import connect
from btexec.v1 import skill_pb2, skill_pb2_grpc

from tests.support.processes import PYTHON, REPO, ServerProcess, executive_argv, started

HELPER = str(REPO / "tests" / "security" / "unix_skill_server.py")


@pytest.fixture
def unix_server(tmp_path: Path) -> Iterator[ServerProcess]:
    with started([PYTHON, HELPER, f"unix:{tmp_path / 'skills.sock'}"]) as server:
        yield server


@pytest.fixture
def abstract_server() -> Iterator[ServerProcess]:
    with started([PYTHON, HELPER, f"unix-abstract:btexec-test-{os.getpid()}"]) as server:
        yield server


def _register(
    address: str, executive: str
) -> grpc.RpcError | skill_pb2.RegisterSkillServerResponse:
    with grpc.insecure_channel(executive) as channel:
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        try:
            return stub.RegisterSkillServer(
                skill_pb2.RegisterSkillServerRequest(address=address), timeout=20
            )
        except grpc.RpcError as error:
            return error


def test_explicitly_allowed_unix_addresses_register_and_run_tasks(
    unix_server: ServerProcess, abstract_server: ServerProcess, tmp_path: Path
) -> None:
    allowed = [
        "--no-world",
        "--allow-skill-server",
        unix_server.address,
        "--allow-skill-server",
        "127.0.0.0/8",
    ]
    with started(executive_argv(extra=allowed)) as executive:
        answer = _register(unix_server.address, executive.address)
        assert isinstance(answer, skill_pb2.RegisterSkillServerResponse), answer
        assert "echo" in {skill.id for skill in answer.skills}
        solution = connect(executive.address)
        solution.executive.run(solution.skills.echo(text="over a unix socket"), timeout=30)
        # Not listed: the abstract socket and another path are refused before any dial.
        for address in (abstract_server.address, f"unix:{tmp_path / 'other.sock'}"):
            refused = _register(address, executive.address)
            assert isinstance(refused, grpc.RpcError)
            assert refused.code() == grpc.StatusCode.PERMISSION_DENIED, refused.details()


def test_a_skill_server_option_with_a_scheme_is_allowed_by_being_configured(
    abstract_server: ServerProcess,
) -> None:
    argv = executive_argv(abstract_server.address, extra=["--no-world"])
    with started(argv) as executive:
        solution = connect(executive.address)
        solution.executive.run(solution.skills.echo(text="abstract"), timeout=30)


def test_an_allowed_scheme_grpc_does_not_dial_is_invalid_argument() -> None:
    extra = ["--no-world", "--allow-skill-server", "vsock:3:50052"]
    with started(executive_argv(extra=extra)) as executive:
        refused = _register("vsock:3:50052", executive.address)
        assert isinstance(refused, grpc.RpcError)
        assert refused.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "a scheme gRPC dials (unix, unix-abstract" in (refused.details() or "")
