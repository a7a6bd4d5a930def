"""btexec's simulated robot cell: a PyBullet scene and its WorldService.

In the executive process: `handle = await serve_world(server, seed)` before `server.start()`,
then `await handle.close()` after the server stopped. As its own process:
`python -m btexec.world --listen HOST:PORT --seed N`.
"""

from btexec.world.actor import WorldActor
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.scene import Scene, run_to_end
from btexec.world.service import SERVICE_NAME, WorldHandle, WorldServicer, serve_world

__all__ = [
    "SERVICE_NAME",
    "ErrorKind",
    "Scene",
    "WorldActor",
    "WorldError",
    "WorldHandle",
    "WorldServicer",
    "run_to_end",
    "serve_world",
]
