"""The SkillRegistry gRPC service: register skill servers, list and get their skills."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NoReturn, TypeAlias

import grpc
from btexec.server.skill_registry import (
    InvalidSkillServerAddress,
    SkillRegistry,
    SkillServerRejected,
    SkillServerUnavailable,
)
from btexec.v1 import skill_pb2, skill_pb2_grpc

if TYPE_CHECKING:
    Context: TypeAlias = grpc.aio.ServicerContext[Any, Any]

SERVICE_NAME = skill_pb2.DESCRIPTOR.services_by_name["SkillRegistry"].full_name


class SkillRegistryServicer(skill_pb2_grpc.SkillRegistryServicer):
    def __init__(self, registry: SkillRegistry) -> None:
        self._registry = registry

    async def RegisterSkillServer(
        self, request: skill_pb2.RegisterSkillServerRequest, context: Context
    ) -> skill_pb2.RegisterSkillServerResponse:
        try:
            skills = await self._registry.add_server(request.address)
        except InvalidSkillServerAddress as error:
            await _abort(context, grpc.StatusCode.INVALID_ARGUMENT, f"address: {error}")
        except SkillServerRejected as error:
            await _abort(context, grpc.StatusCode.FAILED_PRECONDITION, str(error))
        except SkillServerUnavailable as error:
            await _abort(context, grpc.StatusCode.UNAVAILABLE, str(error))
        return skill_pb2.RegisterSkillServerResponse(skills=skills)

    async def ListSkills(
        self, request: skill_pb2.ListSkillsRequest, context: Context
    ) -> skill_pb2.ListSkillsResponse:
        return skill_pb2.ListSkillsResponse(skills=self._registry.skills())

    async def GetSkill(
        self, request: skill_pb2.GetSkillRequest, context: Context
    ) -> skill_pb2.Skill:
        if not request.id:
            await _abort(context, grpc.StatusCode.INVALID_ARGUMENT, "id: required")
        info = self._registry.get(request.id)
        if info is None:
            known = ", ".join(skill.id for skill in self._registry.skills()) or "none"
            await _abort(
                context,
                grpc.StatusCode.NOT_FOUND,
                f"skill '{request.id}' not found (registered: {known})",
            )
        return info.skill


async def _abort(context: Context, code: grpc.StatusCode, message: str) -> NoReturn:
    await context.abort(code, message)
    raise AssertionError("ServicerContext.abort returned")


def add_skill_registry_service(server: grpc.aio.Server, registry: SkillRegistry) -> str:
    """Adds the SkillRegistry service for `registry` to `server`; returns its full name (for
    reflection)."""
    skill_pb2_grpc.add_SkillRegistryServicer_to_server(SkillRegistryServicer(registry), server)
    return SERVICE_NAME
