"""The roles btexec's servers check, and the rows of their role tables that agree.

The executive (btexec.server.security.roles) and the standalone world (btexec.world.security)
each have a role table: the role each RPC ('/package.Service/Method') needs, `admin` for one
the table does not name. Where both serve the same RPCs, the rows are defined here, once:
the health service open to all, reflection to any valid token, and the WorldService, which
the executive forwards to a standalone world and so must guard as the world does. Here, in
the SDK, because the world depends on the SDK and never on the server.
"""

from __future__ import annotations

from btexec.skills.tokens import OPEN, ROLES

__all__ = ["ADMIN", "COMMON", "OPEN", "OPERATOR", "VIEWER", "WORLD", "methods"]

VIEWER, OPERATOR, ADMIN = ROLES


def methods(service: str, role: str, names: str) -> dict[str, str]:
    """``{'/service/Name': role}`` for each of the space-separated ``names`` of ``service``."""
    return {f"/{service}/{name}": role for name in names.split()}


COMMON: dict[str, str] = {
    **methods("grpc.health.v1.Health", OPEN, "Check Watch"),
    # Reflection tells what the server serves: only to someone with a valid token.
    **methods("grpc.reflection.v1alpha.ServerReflection", VIEWER, "ServerReflectionInfo"),
    **methods("grpc.reflection.v1.ServerReflection", VIEWER, "ServerReflectionInfo"),
}
"""What every btexec server with tokens answers the same: health and reflection."""

WORLD: dict[str, str] = {
    # Reads for viewers; moving the robot and its I/O as an operator would through a Task;
    # SetObjectPose, ForceInputs, Step and Reset rewrite the simulation: admin (not listed).
    **methods(
        "btexec.v1.WorldService",
        VIEWER,
        "ListObjects GetObject GetRobotState ReadIo RenderSnapshot EstimatePose GetWorldInfo",
    ),
    **methods(
        "btexec.v1.WorldService", OPERATOR, "MoveRobot Grasp Release SetMotionEnabled WriteOutputs"
    ),
}
"""The WorldService's rows, on the world's own port and on the executive's (forwarded)."""
