"""The role each RPC needs. A name not in the table needs `admin` (safe for new RPCs).

Ownership ("operators act on their own operations") is checked later, by the services; this
table only says which role may call at all. The standard health service is open to all.
"""

from __future__ import annotations

VIEWER, OPERATOR, ADMIN = "viewer", "operator", "admin"
OPEN = ""  # no token needed
DEFAULT_ROLE = ADMIN

_EXECUTIVE = "/btexec.v1.ExecutiveService/"
_BLACKBOARD = "/btexec.v1.BlackboardService/"
_REGISTRY = "/btexec.v1.SkillRegistry/"
_WORLD = "/btexec.v1.WorldService/"


def _methods(prefix: str, role: str, names: str) -> dict[str, str]:
    return {prefix + name: role for name in names.split()}


ROLE_OF: dict[str, str] = {
    "/grpc.health.v1.Health/Check": OPEN,
    "/grpc.health.v1.Health/Watch": OPEN,
    # Reflection tells what the executive serves: only to someone with a valid token.
    "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo": VIEWER,
    "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo": VIEWER,
    "/btexec.v1.DiagnosticsService/GetDiagnostics": VIEWER,
    **_methods(_EXECUTIVE, VIEWER, "GetOperation ListOperations WaitOperation WatchOperation"),
    **_methods(
        _EXECUTIVE,
        OPERATOR,
        "CreateOperation StartOperation CancelOperation DeleteOperation SuspendOperation "
        "ResumeOperation",
    ),
    # Debugging (debugging.py): reading breakpoints is a view; setting them steers the run.
    _EXECUTIVE + "ListBreakpoints": VIEWER,
    **_methods(
        _EXECUTIVE,
        OPERATOR,
        "CreateBreakpoint DeleteBreakpoint DeleteAllBreakpoints SetNodeExecutionSettings",
    ),
    **_methods(_BLACKBOARD, VIEWER, "GetValue ListValues AwaitValue Evaluate"),
    **_methods(_BLACKBOARD, OPERATOR, "UpdateValue DeleteValue"),
    **_methods(_REGISTRY, VIEWER, "ListSkills GetSkill"),
    _REGISTRY + "RegisterSkillServer": ADMIN,
    # Registered trees (TreeRegistry): anyone may see them; changing them is admin's.
    **_methods("/btexec.v1.TreeRegistry/", VIEWER, "ListTrees GetTree"),
    **_methods("/btexec.v1.TreeRegistry/", ADMIN, "RegisterTree DeleteTree"),
    "/btexec.v1.AuditService/ListAuditEntries": ADMIN,  # who did what: admin only
    # The world: reads for viewers; moving the robot and its I/O as an operator would through
    # a Task; SetObjectPose, ForceInputs, Step and Reset rewrite the simulation: admin.
    **_methods(
        _WORLD,
        VIEWER,
        "ListObjects GetObject GetRobotState ReadIo RenderSnapshot EstimatePose GetWorldInfo",
    ),
    **_methods(_WORLD, OPERATOR, "MoveRobot Grasp Release SetMotionEnabled WriteOutputs"),
}


def role_for(method: str) -> str:
    """The role `method` ('/package.Service/Method') needs; '' when it is open."""
    return ROLE_OF.get(method, DEFAULT_ROLE)
