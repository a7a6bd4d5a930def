"""The closed skill network holds on the call stream too: ExecuteSkillCalls needs the
executive's token (--executive-token-hash) or certificate (--allow-client-subject), exactly
as ExecuteSkill does, and is refused before any call on it runs."""

from __future__ import annotations

import queue
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.server.security.dev_ca import issue_client
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2

from tests.security.conftest import Kit, bearer, kit, tls_skill_server_argv
from tests.security.test_skill_token import _digest, _hangup
from tests.support.processes import ServerProcess, started

__all__ = ["kit"]  # the security kit fixture, shared


def _calls() -> skill_pb2.ExecuteSkillCallsRequest:
    parameters = any_pb2.Any()
    parameters.Pack(basic_pb2.EchoParams(text="direct"))
    request = skill_pb2.ExecuteSkillRequest(skill_id="echo", parameters=parameters)
    return skill_pb2.ExecuteSkillCallsRequest(
        calls=[skill_pb2.SkillCall(call_id=1, request=request)]
    )


def _outcomes(channel: grpc.Channel, metadata: Any = ()) -> list[skill_pb2.SkillCallOutcome]:
    stub = skill_pb2_grpc.SkillServiceStub(channel)
    responses = stub.ExecuteSkillCalls(iter([_calls()]), metadata=metadata, timeout=30)
    return [outcome for response in responses for outcome in response.outcomes]


@pytest.fixture(scope="module")
def token_server(kit: Kit) -> Iterator[ServerProcess]:
    hashed = ["--executive-token-hash", kit.path("executive.token.sha256")]
    with started(tls_skill_server_argv(kit, False, *hashed)) as server:
        yield server


@pytest.mark.parametrize("token", ["", "wrong-token"])
def test_a_stream_without_the_executive_token_is_unauthenticated(
    token_server: ServerProcess, kit: Kit, token: str
) -> None:
    with kit.channel(token_server.address) as channel:
        with pytest.raises(grpc.RpcError) as refused:
            _outcomes(channel, bearer(token) if token else ())
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
        assert (refused.value.details() or "").startswith(
            "ExecuteSkillCalls needs the executive's token"
        )
        real = bearer(kit.read("executive.token").decode().strip())
        (outcome,) = _outcomes(channel, real)
        echoed = basic_pb2.EchoResult()
        assert outcome.code == 0 and outcome.response.result.Unpack(echoed)
        assert echoed.text == "direct"


def test_a_stream_from_another_certificate_is_permission_denied(kit: Kit) -> None:
    with started(tls_skill_server_argv(kit, mtls=True)) as server:
        pem, key = issue_client(kit.directory, "mallory")
        credentials = grpc.ssl_channel_credentials(
            kit.read("ca.pem"), key.read_bytes(), pem.read_bytes()
        )
        with (
            grpc.secure_channel(server.address, credentials) as channel,
            pytest.raises(grpc.RpcError) as refused,
        ):
            _outcomes(channel)
        assert refused.value.code() == grpc.StatusCode.PERMISSION_DENIED
        assert refused.value.details() == (
            "ExecuteSkillCalls is only for btexec-executive; the caller's certificate names mallory"
        )
        with kit.channel(server.address, client_cert=True) as channel:
            (outcome,) = _outcomes(channel)
        assert outcome.code == 0


def test_a_token_removed_on_sighup_stops_a_stream_it_opened(kit: Kit, tmp_path: Path) -> None:
    """A stream is checked when it opens and again on each message: after the skill server
    drops the token's hash (SIGHUP), the next message on the open stream ends it
    UNAUTHENTICATED, as a new call with that token would be refused."""
    token = kit.read("executive.token").decode().strip()
    hash_file = tmp_path / "executive.token.sha256"
    hash_file.write_text(_digest(token) + "\n")
    argv = tls_skill_server_argv(kit, False, "--executive-token-hash", str(hash_file))
    with started(argv) as server, kit.channel(server.address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        requests: queue.SimpleQueue[skill_pb2.ExecuteSkillCallsRequest | None] = queue.SimpleQueue()
        responses = stub.ExecuteSkillCalls(
            iter(requests.get, None), metadata=bearer(token), timeout=60
        )
        requests.put(_calls())
        (first,) = next(responses).outcomes
        assert first.code == 0
        hash_file.write_text(_digest("another-" + token) + "\n")
        _hangup(server, "SIGHUP: 1 executive token hashes")
        requests.put(_calls())
        with pytest.raises(grpc.RpcError) as revoked:
            next(responses)
        requests.put(None)
    assert revoked.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert revoked.value.details() == (
        "ExecuteSkillCalls: the executive's token was revoked (the hash file no longer holds it)"
    )
