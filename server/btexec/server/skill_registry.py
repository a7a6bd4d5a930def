"""The executive's side of skills: which servers offer which skills, their message classes,
and calling them.

The call path is lean on purpose (the per-Task overhead is measured against a raw unary
round trip): one reused channel per skill server, classes and type URLs resolved at
registration, nothing but packing and one RPC per call.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterable
from dataclasses import dataclass

import grpc
from btexec.server.skill_errors import (
    InvalidSkillServerAddress,
    SkillCallError,
    SkillServerRejected,
    SkillServerUnavailable,
    UnknownMessageType,
)
from btexec.server.skill_failures import call_failure
from btexec.server.skill_types import SkillTypes
from btexec.v1 import behavior_tree_pb2, skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2, descriptor_pb2, descriptor_pool
from google.protobuf.message import Message

__all__ = [
    "InvalidSkillServerAddress",
    "SkillCallError",
    "SkillInfo",
    "SkillRegistry",
    "SkillServerRejected",
    "SkillServerUnavailable",
    "UnknownMessageType",
    "check_address",
]

R = behavior_tree_pb2.FailureReason
TYPE_URL_PREFIX = "type.googleapis.com/"
# Reconnect quickly after a skill server restarts (gRPC's default backoff grows to 120 s).
CHANNEL_OPTIONS = (
    ("grpc.initial_reconnect_backoff_ms", 200),
    ("grpc.min_reconnect_backoff_ms", 200),
    ("grpc.max_reconnect_backoff_ms", 2000),
)


@dataclass
class SkillInfo:
    """A registered skill: its description (server_address set) and its message classes."""

    skill: skill_pb2.Skill
    parameter_class: type[Message]
    return_class: type[Message]

    @property
    def address(self) -> str:
        """The skill server that serves it."""
        return self.skill.server_address


@dataclass
class _Route:
    """What a call needs, resolved once at registration."""

    info: SkillInfo
    stub: skill_pb2_grpc.SkillServiceAsyncStub
    parameter_type_url: str


@dataclass
class _Server:
    channel: grpc.aio.Channel
    stub: skill_pb2_grpc.SkillServiceAsyncStub
    skill_ids: tuple[str, ...] = ()


def check_address(address: str, allow_zero: bool = False) -> str:
    """`address` if it is HOST:PORT with a port in 1..65535 (0 too when listening, where it
    picks a free port), else InvalidSkillServerAddress."""
    host, sep, port = address.rpartition(":")
    lowest = 0 if allow_zero else 1
    valid = sep and host and port.isdigit() and lowest <= int(port) <= 65535
    if not valid or any(c.isspace() or c == "/" for c in address):
        raise InvalidSkillServerAddress(
            f"a skill server address must be HOST:PORT, got {address!r}"
        )
    return address


def _merged_files(
    address: str, skills: Iterable[skill_pb2.Skill]
) -> descriptor_pb2.FileDescriptorSet:
    """Every file the skills of one server send, once each (they usually share them all)."""
    merged = descriptor_pb2.FileDescriptorSet()
    seen: dict[str, bytes] = {}
    for skill in skills:
        for file in skill.file_descriptor_set.file:
            data = file.SerializeToString(deterministic=True)
            known = seen.setdefault(file.name, data)
            if known is data:
                merged.file.add().CopyFrom(file)
            elif known != data:
                raise SkillServerRejected(
                    f"skill server {address} sends two different versions of '{file.name}'"
                )
    return merged


class SkillRegistry:
    """The skills of the registered skill servers (one channel each, reused)."""

    def __init__(self, world_address: str = "") -> None:
        self.world_address = world_address
        self._types = SkillTypes()
        self._servers: dict[str, _Server] = {}
        self._routes: dict[str, _Route] = {}
        self._lock = asyncio.Lock()

    async def add_server(
        self,
        address: str,
        timeout: float = 5.0,
        *,
        wait_for_ready: bool = False,
    ) -> list[skill_pb2.Skill]:
        """Registers the skill server at `address` (again: refreshes its skills) and returns
        its skills. InvalidSkillServerAddress for a malformed address, SkillServerUnavailable
        if it cannot be described within `timeout` (with wait_for_ready, it may come up
        meanwhile), SkillServerRejected (a ValueError) if a skill id is already served by
        another server or its descriptors conflict or are incomplete; nothing changes then."""
        check_address(address)
        async with self._lock:
            server = self._servers.get(address)
            new = server is None
            if server is None:
                channel = grpc.aio.insecure_channel(address, options=CHANNEL_OPTIONS)
                server = _Server(channel, skill_pb2_grpc.SkillServiceStub(channel))
            try:
                response = await server.stub.DescribeSkills(
                    skill_pb2.DescribeSkillsRequest(),
                    timeout=timeout,
                    wait_for_ready=wait_for_ready,
                )
                routes = self._resolve(address, server.stub, response)
            except grpc.aio.AioRpcError as error:
                if new:
                    await server.channel.close()
                raise SkillServerUnavailable(
                    f"skill server {address} is unreachable: {error.code().name}: {error.details()}"
                ) from None
            except BaseException:
                if new:
                    await server.channel.close()
                raise
            for skill_id in server.skill_ids:
                self._routes.pop(skill_id, None)
            self._routes.update((route.info.skill.id, route) for route in routes)
            server.skill_ids = tuple(route.info.skill.id for route in routes)
            self._servers[address] = server
            return [route.info.skill for route in routes]

    def _resolve(
        self,
        address: str,
        stub: skill_pb2_grpc.SkillServiceAsyncStub,
        response: skill_pb2.DescribeSkillsResponse,
    ) -> list[_Route]:
        """Checks a description against the registry, then loads its descriptors."""
        seen: set[str] = set()
        for skill in response.skills:
            if not skill.id:
                raise SkillServerRejected(f"skill server {address} describes a skill without id")
            if skill.id in seen:
                raise SkillServerRejected(f"skill server {address} describes '{skill.id}' twice")
            seen.add(skill.id)
            other = self._routes.get(skill.id)
            if other is not None and other.info.address != address:
                raise SkillServerRejected(
                    f"skill '{skill.id}' is offered by both {other.info.address} and {address}"
                )
        self._types.add(_merged_files(address, response.skills), address)  # checks them first
        routes = []
        for described in response.skills:
            skill = skill_pb2.Skill()
            skill.CopyFrom(described)
            skill.server_address = address
            classes = []
            for role, full_name in (
                ("parameter", skill.parameter_type),
                ("return", skill.return_type),
            ):
                cls = self._types.message_class(full_name)
                if cls is None:
                    raise SkillServerRejected(
                        f"skill server {address}: skill '{skill.id}' has {role} type"
                        f" {full_name!r}, which its descriptors do not define"
                    )
                classes.append(cls)
            info = SkillInfo(skill, classes[0], classes[1])
            routes.append(_Route(info, stub, TYPE_URL_PREFIX + skill.parameter_type))
        return routes

    def get(self, skill_id: str) -> SkillInfo | None:
        route = self._routes.get(skill_id)
        return route.info if route is not None else None

    def skills(self) -> list[skill_pb2.Skill]:
        """Every registered skill (server_address set), by id."""
        return [self._routes[skill_id].info.skill for skill_id in sorted(self._routes)]

    def servers(self) -> list[str]:
        return list(self._servers)

    @property
    def descriptor_pool(self) -> descriptor_pool.DescriptorPool:
        """The skills' message types (for server reflection)."""
        return self._types.pool

    def message_class(self, full_name: str) -> type[Message] | None:
        """The class of a message type: the skill servers' types first, then the default pool
        (well-known types). Compare messages by DESCRIPTOR.full_name, not isinstance."""
        return self._types.message_class(full_name)

    def unpack(self, value: any_pb2.Any) -> Message:
        """The message in an Any; UnknownMessageType (a KeyError) for an unknown type."""
        return self._types.unpack(value)

    async def call(
        self,
        skill_id: str,
        parameters: Message,
        context: skill_pb2.SkillContext,
        timeout: float | None,
    ) -> any_pb2.Any:
        """Runs a skill and returns its result; SkillCallError if it fails. Cancelling the
        awaiting task cancels the call (the skill sees it). The sent context gets the
        registry's world address when it has none, and the deadline `timeout` implies;
        `context` itself is not modified."""
        route = self._routes.get(skill_id)
        if route is None:
            raise SkillCallError(
                R.FAILURE_REASON_SKILL_UNAVAILABLE,
                f"skill '{skill_id}' is not offered by any registered skill server",
            )
        request = skill_pb2.ExecuteSkillRequest(skill_id=skill_id, context=context)
        if isinstance(parameters, any_pb2.Any):
            request.parameters.CopyFrom(parameters)
        elif parameters.DESCRIPTOR.full_name != route.info.skill.parameter_type:
            raise SkillCallError(
                R.FAILURE_REASON_INVALID_PARAMETERS,
                f"skill '{skill_id}' takes {route.info.skill.parameter_type},"
                f" got {parameters.DESCRIPTOR.full_name}",
            )
        else:  # packed in place: no intermediate Any to copy
            request.parameters.type_url = route.parameter_type_url
            request.parameters.value = parameters.SerializeToString()
        if not context.world_address and self.world_address:
            request.context.world_address = self.world_address
        if timeout is not None:
            deadline_ns = time.time_ns() + int(timeout * 1e9)
            request.context.deadline.seconds = deadline_ns // 1_000_000_000
            request.context.deadline.nanos = deadline_ns % 1_000_000_000
        try:
            response = await route.stub.ExecuteSkill(request, timeout=timeout)
        except grpc.aio.AioRpcError as error:
            raise call_failure(error, skill_id, route.info.address, timeout) from None
        result: any_pb2.Any = response.result
        return result

    async def close(self) -> None:
        """Closes every channel; in-flight calls are cancelled."""
        servers, self._servers = list(self._servers.values()), {}
        self._routes.clear()
        for server in servers:
            await server.channel.close()
