"""A skill server run with mTLS and --allow-client-subject: ExecuteSkill only for the
executive's certificate, even for another holder of a certificate from the same CA."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.server.security.dev_ca import issue_client
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2

from tests.security.conftest import Kit, run, tls_skill_server_argv
from tests.support.processes import PYTHON, REPO, ServerProcess, started


@pytest.fixture(scope="module")
def skill_server(kit: Kit) -> Iterator[ServerProcess]:
    with started(tls_skill_server_argv(kit, mtls=True)) as server:
        yield server


def _echo() -> skill_pb2.ExecuteSkillRequest:
    parameters = any_pb2.Any()
    parameters.Pack(basic_pb2.EchoParams(text="direct"))
    return skill_pb2.ExecuteSkillRequest(skill_id="echo", parameters=parameters)


def _channel(kit: Kit, address: str, cert: bytes, key: bytes) -> grpc.Channel:
    credentials = grpc.ssl_channel_credentials(kit.read("ca.pem"), key, cert)
    return grpc.secure_channel(address, credentials)


def test_the_executive_certificate_may_execute(skill_server: ServerProcess, kit: Kit) -> None:
    with kit.channel(skill_server.address, client_cert=True) as channel:
        answer = skill_pb2_grpc.SkillServiceStub(channel).ExecuteSkill(_echo(), timeout=10)
    echoed = basic_pb2.EchoResult()
    assert answer.result.Unpack(echoed) and echoed.text == "direct"


def test_another_certificate_of_the_same_ca_is_refused(
    skill_server: ServerProcess, kit: Kit
) -> None:
    pem, key = issue_client(kit.directory, "mallory")
    with _channel(kit, skill_server.address, pem.read_bytes(), key.read_bytes()) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        described = stub.DescribeSkills(skill_pb2.DescribeSkillsRequest(), timeout=10)
        assert "echo" in {skill.id for skill in described.skills}  # describing stays open
        with pytest.raises(grpc.RpcError) as refused:
            stub.ExecuteSkill(_echo(), timeout=10)
    assert refused.value.code() == grpc.StatusCode.PERMISSION_DENIED
    assert refused.value.details() == (
        "ExecuteSkill is only for btexec-executive; the caller's certificate names mallory"
    )


def test_allow_client_subject_needs_mtls(kit: Kit) -> None:
    script = str(REPO / "examples" / "skills" / "basic.py")
    argv = [PYTHON, script, "--listen", "127.0.0.1:0", *kit.server_flags(mtls=False)]
    done = run([*argv, "--allow-client-subject", "btexec-executive"])
    assert done.returncode == 2
    assert "--allow-client-subject needs mTLS: pass --tls-client-ca too" in done.stderr
