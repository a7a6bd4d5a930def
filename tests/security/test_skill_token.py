"""The closed skill network by shared token: the executive presents --skill-token-file, the
skill server keeps only its SHA-256 (--executive-token-hash) and runs ExecuteSkill for it."""

from __future__ import annotations

import hashlib
import signal
import time
from collections.abc import Iterator
from pathlib import Path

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


def test_the_shared_token_rotates_on_sighup_without_a_restart(kit: Kit, tmp_path: Path) -> None:
    """Both hashes on the skill server, the executive switches, the old hash goes: tasks run
    throughout, and the old token stops working."""
    old = kit.read("executive.token").decode().strip()
    new = "rotated-" + old[::-1]
    token_file, hash_file = tmp_path / "executive.token", tmp_path / "executive.token.sha256"
    token_file.write_text(old + "\n")
    hash_file.write_text(_digest(old) + "\n")
    argv = tls_skill_server_argv(kit, False, "--executive-token-hash", str(hash_file))
    extra = [
        "--no-world",
        "--skill-tls-ca",
        kit.path("ca.pem"),
        "--skill-token-file",
        str(token_file),
    ]
    with started(argv) as skills, started(executive_argv(skills.address, extra=extra)) as executive:
        solution = connect(executive.address)
        echo = solution.skills.echo(text="rotating")
        solution.executive.run(echo, timeout=30)
        hash_file.write_text(f"{_digest(new)}\n{_digest(old)}  # the old one, until rotated\n")
        _hangup(skills, "SIGHUP: 2 executive token hashes")
        token_file.write_text(new + "\n")
        _hangup(executive, "SIGHUP: skill token reloaded")
        solution.executive.run(echo, timeout=30)
        hash_file.write_text(_digest(new) + "\n")
        _hangup(skills, "SIGHUP: 1 executive token hashes")
        solution.executive.run(echo, timeout=30)
        with kit.channel(skills.address) as channel:
            stub = skill_pb2_grpc.SkillServiceStub(channel)
            with pytest.raises(grpc.RpcError) as refused:
                stub.ExecuteSkill(_echo(), metadata=bearer(old), timeout=10)
            assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
        output = "".join(skills.output + executive.output)
        assert old not in output and new not in output


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _hangup(server: ServerProcess, line: str) -> None:
    """SIGHUP, then wait for the line saying it was read."""
    mark = len(server.output)
    server.process.send_signal(signal.SIGHUP)
    deadline = time.monotonic() + 30
    while not any(line in seen for seen in server.output[mark:]):
        assert time.monotonic() < deadline, f"no {line!r} in:\n{''.join(server.output)}"
        time.sleep(0.05)
