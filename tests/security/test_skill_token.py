"""The closed skill network by shared token: the executive presents --skill-token-file, the
skill server keeps only its SHA-256 (--executive-token-hash) and runs ExecuteSkill for it."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.client import connect
from btexec.examples.v1 import basic_pb2
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2

from tests.security.conftest import Kit, bearer, run, tls_skill_server_argv
from tests.support.processes import BTEXEC, PYTHON, REPO, ServerProcess, executive_argv, started

BASIC = str(REPO / "examples" / "skills" / "basic.py")


@pytest.fixture(scope="module")
def skill_server(kit: Kit) -> Iterator[ServerProcess]:
    hashed = ["--executive-token-hash", kit.path("executive.token.sha256")]
    with started(tls_skill_server_argv(kit, False, *hashed)) as server:
        yield server


def _echo() -> skill_pb2.ExecuteSkillRequest:
    parameters = any_pb2.Any()
    parameters.Pack(basic_pb2.EchoParams(text="direct"))
    return skill_pb2.ExecuteSkillRequest(skill_id="echo", parameters=parameters)


def test_the_executive_presents_its_token_and_tasks_run(
    skill_server: ServerProcess, kit: Kit
) -> None:
    extra = [
        "--no-world",
        "--skill-tls-ca",
        kit.path("ca.pem"),
        "--skill-token-file",
        kit.path("executive.token"),
    ]
    with started(executive_argv(skill_server.address, extra=extra)) as executive:
        solution = connect(executive.address)
        echo = solution.skills.echo(text="through the executive")
        solution.executive.run(echo, timeout=30)
        assert solution.executive.run(echo, timeout=30) is not None


@pytest.mark.parametrize("token", ["", "wrong-token", "executive"])
def test_a_direct_call_without_the_executive_token_is_unauthenticated(
    skill_server: ServerProcess, kit: Kit, token: str
) -> None:
    metadata = bearer(kit.read("executive.token.sha256").decode().strip()) if token else ()
    if token == "wrong-token":
        metadata = bearer("wrong-token")
    with kit.channel(skill_server.address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        with pytest.raises(grpc.RpcError) as refused:
            stub.ExecuteSkill(_echo(), metadata=metadata, timeout=10)
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
        assert "executive's token" in (refused.value.details() or "")
        # The real token works directly: the check is the token, nothing else.
        real = bearer(kit.read("executive.token").decode().strip())
        assert stub.ExecuteSkill(_echo(), metadata=real, timeout=10).result.type_url


def test_token_flags_need_tls_and_a_hash(kit: Kit) -> None:
    plain = run(
        [
            PYTHON,
            BASIC,
            "--listen",
            "127.0.0.1:0",
            "--executive-token-hash",
            kit.path("executive.token.sha256"),
        ]
    )
    assert plain.returncode == 2
    assert "--executive-token-hash needs TLS" in plain.stderr
    raw = run(
        [*tls_skill_server_argv(kit, False), "--executive-token-hash", kit.path("executive.token")]
    )
    assert raw.returncode == 2 and "expected the hex SHA-256" in raw.stderr
    assert kit.read("executive.token").decode().strip() not in raw.stderr
    serve = run(
        [
            BTEXEC,
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--db",
            ":memory:",
            "--no-world",
            "--skill-token-file",
            kit.path("executive.token"),
        ]
    )
    assert serve.returncode == 2 and "--skill-token-file needs --skill-tls-ca" in serve.stderr
