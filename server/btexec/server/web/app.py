"""The ASGI app of one executive's web view: pages (static HTML + ES modules), a JSON API and
Server-Sent Event streams, each endpoint a thin translation of one executive call.

The endpoints live by concept: operations_api (the listing, an operation, its events,
blackboard and controls), debugging_api (breakpoints, the per-node profile), skills_api
(skills, examples, creating an operation), world_api (camera, objects), session_api (the
token). They reach the gateway through context.WebContext, kept on the app's state.
"""

from __future__ import annotations

from pathlib import Path

from btexec.server.web import (
    debugging_api,
    operations_api,
    session_api,
    skills_api,
    world_api,
)
from btexec.server.web.camera import Camera
from btexec.server.web.context import WebContext
from btexec.server.web.gateway import Gateway
from btexec.server.web.replies import STATIC, page
from starlette.applications import Starlette
from starlette.routing import BaseRoute, Mount, Route
from starlette.staticfiles import StaticFiles


def build_app(gateway: Gateway, examples: Path | None = None) -> Starlette:
    """The app for one executive; `examples` is the folder of trees offered on /skills."""
    routes: list[BaseRoute] = [
        Route("/", page("index.html")),
        Route("/operations/{op}", page("operation.html")),
        Route("/skills", page("skills.html")),
        *session_api.routes(),
        *operations_api.routes(),
        *debugging_api.routes(),
        *skills_api.routes(),
        *world_api.routes(),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes)
    app.state.web = WebContext(gateway, Camera(gateway), examples)
    app.state.camera = app.state.web.camera  # serve() stops its pumps
    return app
