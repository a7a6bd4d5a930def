"""The SkillRegistry gRPC service (in a grpc.aio server here) against a real skill server."""

from __future__ import annotations

import socket
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, TypeAlias

import grpc
import pytest
from btexec.server.services.skill_registry_service import add_skill_registry_service
from btexec.server.skill_registry import SkillRegistry
from btexec.v1 import skill_pb2, skill_pb2_grpc

from tests.skills.test_skill_server import BASIC_SKILLS
from tests.support.processes import ServerProcess, skill_server_argv, started

if TYPE_CHECKING:
    Stub: TypeAlias = skill_pb2_grpc.SkillRegistryAsyncStub


@pytest.fixture
async def registry_stub() -> AsyncIterator[Stub]:
    registry = SkillRegistry()
    server = grpc.aio.server()
    assert add_skill_registry_service(server, registry) == "btexec.v1.SkillRegistry"
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            yield skill_pb2_grpc.SkillRegistryStub(channel)
    finally:
        await server.stop(None)
        await registry.close()


async def register(stub: Stub, address: str) -> skill_pb2.RegisterSkillServerResponse:
    request = skill_pb2.RegisterSkillServerRequest(address=address)
    response: skill_pb2.RegisterSkillServerResponse = await stub.RegisterSkillServer(
        request, timeout=10
    )
    return response


async def test_register_list_and_get(basic_server: ServerProcess, registry_stub: Stub) -> None:
    registered = await register(registry_stub, basic_server.address)
    assert {s.id for s in registered.skills} == BASIC_SKILLS
    listed = await registry_stub.ListSkills(skill_pb2.ListSkillsRequest())
    assert [s.id for s in listed.skills] == sorted(BASIC_SKILLS)
    echo = await registry_stub.GetSkill(skill_pb2.GetSkillRequest(id="echo"))
    assert (echo.parameter_type, echo.server_address) == (
        "btexec.examples.v1.EchoParams",
        basic_server.address,
    )
    assert echo.file_descriptor_set.file[0].name == "btexec/examples/v1/basic.proto"


async def test_get_unknown_skill_is_not_found(
    basic_server: ServerProcess, registry_stub: Stub
) -> None:
    await register(registry_stub, basic_server.address)
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await registry_stub.GetSkill(skill_pb2.GetSkillRequest(id="grasp"))
    assert raised.value.code() == grpc.StatusCode.NOT_FOUND
    assert str(raised.value.details()).startswith(
        "skill 'grasp' not found (registered: dio_read_input,"
    )
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await registry_stub.GetSkill(skill_pb2.GetSkillRequest())
    assert (raised.value.code(), raised.value.details()) == (
        grpc.StatusCode.INVALID_ARGUMENT,
        "id: required",
    )


@pytest.mark.parametrize("address", ["", "no-port", "host:0"])
async def test_register_a_malformed_address_is_invalid_argument(
    registry_stub: Stub, address: str
) -> None:
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await register(registry_stub, address)
    assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert raised.value.details() == (
        f"address: a skill server address must be HOST:PORT, got {address!r}"
    )


async def test_register_an_unreachable_server_is_unavailable(registry_stub: Stub) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{probe.getsockname()[1]}"
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await register(registry_stub, address)
    assert raised.value.code() == grpc.StatusCode.UNAVAILABLE
    assert str(raised.value.details()).startswith(f"skill server {address} is unreachable")
    listed = await registry_stub.ListSkills(skill_pb2.ListSkillsRequest())
    assert list(listed.skills) == []


async def test_register_a_conflicting_server_is_failed_precondition(
    basic_server: ServerProcess, registry_stub: Stub
) -> None:
    await register(registry_stub, basic_server.address)
    with started(skill_server_argv()) as second, pytest.raises(grpc.aio.AioRpcError) as raised:
        await register(registry_stub, second.address)
    assert raised.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert f"offered by both {basic_server.address} and {second.address}" in str(
        raised.value.details()
    )
