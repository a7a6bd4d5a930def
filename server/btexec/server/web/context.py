"""What every endpoint of the executive's web view reaches for: the gateway to the executive,
the camera, the examples folder, and the caller's token, from the request. Kept on the app's
state so the endpoints are plain functions, grouped by concept in their own modules."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from btexec.server.web.camera import Camera
from btexec.server.web.gateway import CALL_TIMEOUT, Gateway, Metadata, token_metadata
from btexec.v1 import executive_pb2
from google.longrunning import operations_pb2
from starlette.requests import Request

SESSION_COOKIE = "btexec_session"


@dataclass
class WebContext:
    """One executive's view: `examples` is the folder of trees offered on /skills."""

    gateway: Gateway
    camera: Camera
    examples: Path | None = None
    # token -> "viewer" | "operator", asked of the executive once per token (session.py).
    roles: dict[str, str] = field(default_factory=dict)


def context_of(request: Request) -> WebContext:
    found = request.app.state.web
    assert isinstance(found, WebContext), "the app was not built by build_app"
    return found


def gateway_of(request: Request) -> Gateway:
    return context_of(request).gateway


def token_of(request: Request) -> str:
    return request.cookies.get(SESSION_COOKIE, "")


def metadata_of(request: Request) -> Metadata:
    """The call metadata carrying this browser's token (the executive checks it)."""
    return token_metadata(request.cookies.get(SESSION_COOKIE))


def operation_name(request: Request) -> str:
    return f"operations/{request.path_params['op']}"


async def get_operation(request: Request, metadata: Metadata) -> operations_pb2.Operation:
    """GetOperation of the operation the URL names."""
    return await gateway_of(request).executive.GetOperation(
        executive_pb2.GetOperationRequest(name=operation_name(request)),
        metadata=metadata,
        timeout=CALL_TIMEOUT,
    )
