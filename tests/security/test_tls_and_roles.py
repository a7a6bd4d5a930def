"""A TLS executive with tokens, dialing a TLS skill server with its client certificate (mTLS),
all real processes on port 0 with certificates from `btexec dev-certs`."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.client import RequestRejected, connect
from btexec.v1 import executive_pb2, executive_pb2_grpc, skill_pb2, skill_pb2_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from tests.security.conftest import Kit, bearer, cli, run, tls_skill_server_argv
from tests.support.processes import BTEXEC, ServerProcess, executive_argv, started

HEALTH = health_pb2.HealthCheckRequest()


@pytest.fixture(scope="module")
def skill_server(kit: Kit) -> Iterator[ServerProcess]:
    """basic.py over mTLS: only clients with a certificate from the kit's CA get in."""
    with started(tls_skill_server_argv(kit, mtls=True)) as server:
        yield server


@pytest.fixture(scope="module")
def executive(kit: Kit, skill_server: ServerProcess) -> Iterator[ServerProcess]:
    extra = [
        "--no-world",
        *kit.server_flags(),
        "--tokens",
        kit.path("tokens"),
        "--skill-tls-ca",
        kit.path("ca.pem"),
        "--skill-tls-cert",
        kit.path("client.pem"),
        "--skill-tls-key",
        kit.path("client.key"),
    ]
    with started(executive_argv(skill_server.address, extra=extra)) as server:
        yield server


def _health(channel: grpc.Channel) -> health_pb2.HealthCheckResponse:
    response: health_pb2.HealthCheckResponse = health_pb2_grpc.HealthStub(channel).Check(
        HEALTH, timeout=5
    )
    return response


def test_plaintext_client_against_tls_server_fails(executive: ServerProcess) -> None:
    with grpc.insecure_channel(executive.address) as channel, pytest.raises(grpc.RpcError) as e:
        _health(channel)
    assert e.value.code() == grpc.StatusCode.UNAVAILABLE


def test_client_trusting_another_ca_fails(executive: ServerProcess, other_kit: Kit) -> None:
    with other_kit.channel(executive.address) as channel, pytest.raises(grpc.RpcError) as e:
        _health(channel)
    assert e.value.code() == grpc.StatusCode.UNAVAILABLE


def test_health_is_open_over_tls_without_a_token(executive: ServerProcess, kit: Kit) -> None:
    with kit.channel(executive.address) as channel:
        assert _health(channel).status == health_pb2.HealthCheckResponse.SERVING


def _list_services(channel: grpc.Channel, metadata: tuple[tuple[str, str], ...]) -> set[str]:
    stub = reflection_pb2_grpc.ServerReflectionStub(channel)
    request = reflection_pb2.ServerReflectionRequest(list_services="")
    services: set[str] = set()
    for response in stub.ServerReflectionInfo(iter([request]), metadata=metadata, timeout=5):
        services |= {s.name for s in response.list_services_response.service}
    return services


def test_reflection_needs_a_valid_token(executive: ServerProcess, kit: Kit) -> None:
    with kit.channel(executive.address) as channel:
        with pytest.raises(grpc.RpcError) as refused:
            _list_services(channel, ())
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
        listed = _list_services(channel, bearer(kit.tokens["viewer"]))
    assert {"btexec.v1.ExecutiveService", "grpc.health.v1.Health"} <= listed


@pytest.mark.parametrize("token", [None, "garbage", "Bearer"])
def test_missing_or_unknown_token_is_unauthenticated(
    executive: ServerProcess, kit: Kit, token: str | None
) -> None:
    stub_request = executive_pb2.ListOperationsRequest()
    metadata = bearer(token) if token else ()
    with kit.channel(executive.address) as channel, pytest.raises(grpc.RpcError) as refused:
        executive_pb2_grpc.ExecutiveServiceStub(channel).ListOperations(
            stub_request, metadata=metadata, timeout=5
        )
    assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_viewer_reads_but_cannot_create(executive: ServerProcess, kit: Kit) -> None:
    with connect(executive.address, token=kit.tokens["viewer"], ca_cert=kit.path("ca.pem")) as s:
        assert len(s.skills) > 0  # ListSkills is a viewer's right
        with pytest.raises(RequestRejected) as refused:
            s.executive.run([s.skills.echo(text="no")])
    assert refused.value.code == grpc.StatusCode.PERMISSION_DENIED
    assert "CreateOperation needs the operator role" in refused.value.details
    assert "dev-viewer is viewer" in refused.value.details


def test_operator_runs_a_task_on_the_mtls_skill_server(executive: ServerProcess, kit: Kit) -> None:
    """The executive reaches the skill server only with its client certificate."""
    with connect(executive.address, token=kit.tokens["operator"], ca_cert=kit.path("ca.pem")) as s:
        operation = s.executive.run([s.skills.echo(text="over mTLS")])
    assert operation.state.name == "SUCCEEDED"


def test_operator_cannot_register_a_skill_server(executive: ServerProcess, kit: Kit) -> None:
    request = skill_pb2.RegisterSkillServerRequest(address="127.0.0.1:1")
    with kit.channel(executive.address) as channel, pytest.raises(grpc.RpcError) as refused:
        skill_pb2_grpc.SkillRegistryStub(channel).RegisterSkillServer(
            request, metadata=bearer(kit.tokens["operator"]), timeout=5
        )
    assert refused.value.code() == grpc.StatusCode.PERMISSION_DENIED
    assert "needs the admin role" in (refused.value.details() or "")


def test_skill_server_refuses_clients_without_the_executive_certificate(
    skill_server: ServerProcess, kit: Kit
) -> None:
    request = skill_pb2.DescribeSkillsRequest()
    with kit.channel(skill_server.address) as channel, pytest.raises(grpc.RpcError) as refused:
        skill_pb2_grpc.SkillServiceStub(channel).DescribeSkills(request, timeout=5)
    assert refused.value.code() == grpc.StatusCode.UNAVAILABLE
    with kit.channel(skill_server.address, client_cert=True) as channel:
        described = skill_pb2_grpc.SkillServiceStub(channel).DescribeSkills(request, timeout=5)
        assert "echo" in {skill.id for skill in described.skills}
        assert _health(channel).status == health_pb2.HealthCheckResponse.SERVING


def test_cli_with_flags_and_environment(executive: ServerProcess, kit: Kit) -> None:
    """In-process (tests/support/cli.py); the health test below runs the real executable."""
    base = ["ops", "--address", executive.address, "--ca-cert", kit.path("ca.pem")]
    refused = cli(base)
    assert refused.returncode == 3
    assert "UNAUTHENTICATED" in refused.stderr and "--token" in refused.stderr
    assert cli([*base, "--token", kit.tokens["viewer"]]).returncode == 0
    env = {"BTEXEC_CA_CERT": kit.path("ca.pem"), "BTEXEC_TOKEN": kit.tokens["viewer"]}
    assert cli(["ops", "--address", executive.address], env=env).returncode == 0
    wrong = cli([*base, "--token", kit.tokens["viewer"]], env={"BTEXEC_TOKEN": "x"})
    assert wrong.returncode == 0  # the flag wins over the environment


def test_health_over_tls_needs_the_ca_but_no_token(executive: ServerProcess, kit: Kit) -> None:
    plain = run([BTEXEC, "health", "--address", executive.address, "--timeout", "2"])
    assert plain.returncode == 3  # a plaintext channel cannot talk to a TLS executive
    trusted = run(
        [BTEXEC, "health", "--address", executive.address, "--ca-cert", kit.path("ca.pem")]
    )
    assert (trusted.returncode, trusted.stdout) == (0, "SERVING\n")
