"""The SkillRegistry gRPC service: register skill servers, list and get their skills."""

from __future__ import annotations

import grpc
from btexec.server import durations
from btexec.server.names import MAX_NAME_CHARS
from btexec.server.security.allowlist import skill_server_refusal
from btexec.server.services.errors import Context, abort_code
from btexec.server.skill_registry import (
    MAX_REGISTER_TIMEOUT,
    InvalidSkillServerAddress,
    SkillRegistry,
    SkillServerRejected,
    SkillServerUnavailable,
    TooManyRegistrations,
)
from btexec.v1 import skill_pb2, skill_pb2_grpc

SERVICE_NAME = skill_pb2.DESCRIPTOR.services_by_name["SkillRegistry"].full_name


class SkillRegistryServicer(skill_pb2_grpc.SkillRegistryServicer):
    def __init__(self, registry: SkillRegistry) -> None:
        self._registry = registry

    async def RegisterSkillServer(
        self, request: skill_pb2.RegisterSkillServerRequest, context: Context
    ) -> skill_pb2.RegisterSkillServerResponse:
        if (refusal := skill_server_refusal(request.address)) is not None:  # never dialed
            await abort_code(context, grpc.StatusCode.PERMISSION_DENIED, refusal)
        timeout = await _timeout(request, context, self._registry.register_timeout)
        try:
            skills = await self._registry.add_server(request.address, timeout)
        except InvalidSkillServerAddress as error:
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, f"address: {error}")
        except SkillServerRejected as error:
            await abort_code(context, grpc.StatusCode.FAILED_PRECONDITION, str(error))
        except SkillServerUnavailable as error:
            await abort_code(context, grpc.StatusCode.UNAVAILABLE, str(error))
        except TooManyRegistrations as error:
            await abort_code(context, grpc.StatusCode.RESOURCE_EXHAUSTED, str(error))
        return skill_pb2.RegisterSkillServerResponse(
            skills=skills, server=self._registry.server(request.address)
        )

    async def ListSkills(
        self, request: skill_pb2.ListSkillsRequest, context: Context
    ) -> skill_pb2.ListSkillsResponse:
        return skill_pb2.ListSkillsResponse(
            skills=self._registry.skills(), servers=self._registry.servers()
        )

    async def GetSkill(
        self, request: skill_pb2.GetSkillRequest, context: Context
    ) -> skill_pb2.Skill:
        if not request.id:
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, "id: required")
        if len(request.id) > MAX_NAME_CHARS:
            await abort_code(
                context,
                grpc.StatusCode.INVALID_ARGUMENT,
                f"id is {len(request.id):,} characters; the limit is {MAX_NAME_CHARS}",
            )
        info = self._registry.get(request.id)
        if info is None:
            known = ", ".join(skill.id for skill in self._registry.skills()) or "none"
            await abort_code(
                context,
                grpc.StatusCode.NOT_FOUND,
                f"skill '{request.id}' not found (registered: {known})",
            )
        return info.skill


async def _timeout(
    request: skill_pb2.RegisterSkillServerRequest, context: Context, default: float
) -> float:
    """The request's registration timeout in seconds (else the registry's default), never
    past the caller's own deadline; INVALID_ARGUMENT if it is out of range."""
    timeout = default
    if request.HasField("timeout"):
        try:
            timeout = durations.timeout(
                request.timeout, "timeout", positive=True, longest=MAX_REGISTER_TIMEOUT
            )
        except durations.DurationError as error:
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, str(error))
    remaining = context.time_remaining()
    if remaining is not None and remaining < timeout:
        timeout = max(remaining, 0.001)
    return timeout


def add_skill_registry_service(server: grpc.aio.Server, registry: SkillRegistry) -> str:
    """Adds the SkillRegistry service for `registry` to `server`; returns its full name (for
    reflection)."""
    skill_pb2_grpc.add_SkillRegistryServicer_to_server(SkillRegistryServicer(registry), server)
    return SERVICE_NAME
