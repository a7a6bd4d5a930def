"""A skill server without ExecuteSkillCalls (an older SDK, another implementation) is called
with ExecuteSkill: the executive's registry falls back on UNIMPLEMENTED, for the calls that
were waiting on the stream and for every later one."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import grpc
import pytest
from btexec.server.skill_registry import SkillRegistry
from btexec.skills import skill
from btexec.skills.context import SkillContext
from btexec.skills.service import SkillServicer
from btexec.v1 import skill_pb2
from google.protobuf import wrappers_pb2

calls: list[str] = []


@skill(parameters=wrappers_pb2.StringValue, returns=wrappers_pb2.StringValue)
async def shout(
    params: wrappers_pb2.StringValue, context: SkillContext
) -> wrappers_pb2.StringValue:
    calls.append(params.value)
    return wrappers_pb2.StringValue(value=params.value.upper())


@pytest.fixture
async def unary_only() -> AsyncIterator[str]:
    """A real gRPC server offering only DescribeSkills and ExecuteSkill (gRPC itself
    answers UNIMPLEMENTED "Method not found" for ExecuteSkillCalls)."""
    servicer = SkillServicer([shout])
    methods = {
        "DescribeSkills": grpc.unary_unary_rpc_method_handler(
            servicer.DescribeSkills,
            request_deserializer=skill_pb2.DescribeSkillsRequest.FromString,
            response_serializer=skill_pb2.DescribeSkillsResponse.SerializeToString,
        ),
        "ExecuteSkill": grpc.unary_unary_rpc_method_handler(
            servicer.ExecuteSkill,
            request_deserializer=skill_pb2.ExecuteSkillRequest.FromString,
            response_serializer=skill_pb2.ExecuteSkillResponse.SerializeToString,
        ),
    }
    server = grpc.aio.server()
    server.add_generic_rpc_handlers(
        (grpc.method_handlers_generic_handler("btexec.v1.SkillService", methods),)
    )
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    try:
        yield f"127.0.0.1:{port}"
    finally:
        await server.stop(None)


async def test_calls_to_a_server_without_the_stream_go_unary(unary_only: str) -> None:
    calls.clear()
    registry = SkillRegistry()
    try:
        await registry.add_server(unary_only, timeout=10)
        context = skill_pb2.SkillContext(operation="operations/fallback")
        first = [
            registry.call("shout", wrappers_pb2.StringValue(value=f"v{i}"), context, 30)
            for i in range(3)
        ]
        answers = await asyncio.gather(*first)  # all three were on the stream when it failed
        later = await registry.call("shout", wrappers_pb2.StringValue(value="later"), context, 30)
        texts = []
        for answer in [*answers, later]:
            value = wrappers_pb2.StringValue()
            assert answer.Unpack(value)
            texts.append(value.value)
        assert texts == ["V0", "V1", "V2", "LATER"]
        assert sorted(calls) == ["later", "v0", "v1", "v2"]  # each ran once: none twice
    finally:
        await registry.close()
