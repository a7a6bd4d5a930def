"""The role each RPC needs. A name not in the table needs `admin` (safe for new RPCs).

Ownership ("operators act on their own operations") is checked later, by the services; this
table only says which role may call at all. The standard health service is open to all.
"""

from __future__ import annotations

from btexec.skills.roles import ADMIN, COMMON, OPEN, OPERATOR, VIEWER, WORLD, methods

__all__ = ["ADMIN", "DEFAULT_ROLE", "OPEN", "OPERATOR", "ROLE_OF", "VIEWER", "role_for"]

DEFAULT_ROLE = ADMIN

_EXECUTIVE = "btexec.v1.ExecutiveService"
_BLACKBOARD = "btexec.v1.BlackboardService"
_REGISTRY = "btexec.v1.SkillRegistry"
_TREES = "btexec.v1.TreeRegistry"


ROLE_OF: dict[str, str] = {
    **COMMON,  # health open to all, reflection to any valid token (btexec.skills.roles)
    "/btexec.v1.DiagnosticsService/GetDiagnostics": VIEWER,
    **methods(
        _EXECUTIVE,
        VIEWER,
        "GetOperation ListOperations WaitOperation WatchOperation WatchOperationBatches",
    ),
    **methods(
        _EXECUTIVE,
        OPERATOR,
        "CreateOperation StartOperation CancelOperation DeleteOperation SuspendOperation "
        "ResumeOperation",
    ),
    # Debugging (debugging.py): reading breakpoints is a view; setting them steers the run.
    **methods(_EXECUTIVE, VIEWER, "ListBreakpoints"),
    **methods(
        _EXECUTIVE,
        OPERATOR,
        "CreateBreakpoint DeleteBreakpoint DeleteAllBreakpoints SetNodeExecutionSettings",
    ),
    **methods(_BLACKBOARD, VIEWER, "GetValue ListValues AwaitValue Evaluate"),
    **methods(_BLACKBOARD, OPERATOR, "UpdateValue DeleteValue"),
    **methods(_REGISTRY, VIEWER, "ListSkills GetSkill"),
    **methods(_REGISTRY, ADMIN, "RegisterSkillServer"),
    # Registered trees (TreeRegistry): anyone may see them; changing them is admin's.
    **methods(_TREES, VIEWER, "ListTrees GetTree"),
    **methods(_TREES, ADMIN, "RegisterTree DeleteTree"),
    "/btexec.v1.AuditService/ListAuditEntries": ADMIN,  # who did what: admin only
    # The world, forwarded to --world-address or served here: as the world's own table.
    **WORLD,
}


def role_for(method: str) -> str:
    """The role `method` ('/package.Service/Method') needs; '' when it is open."""
    return ROLE_OF.get(method, DEFAULT_ROLE)
