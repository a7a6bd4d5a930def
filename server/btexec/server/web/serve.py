"""Running the app on uvicorn: bind first (so port 0 is known), say where once serving,
stop on SIGINT/SIGTERM (uvicorn's own handlers) with a short grace for open streams."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path

import uvicorn
from btexec.client.credentials import Credentials
from btexec.server.web.app import build_app
from btexec.server.web.gateway import Gateway
from starlette.applications import Starlette

# Open SSE streams never end by themselves: a stop waits this long for them, then closes them.
SHUTDOWN_GRACE = 1


class _Server(uvicorn.Server):
    """uvicorn's server, telling when it has started (to print the ready line then)."""

    def __init__(self, config: uvicorn.Config) -> None:
        super().__init__(config)
        self.ready = asyncio.Event()

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        self.ready.set()

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        """serve() handles SIGINT/SIGTERM itself: uvicorn's own handlers re-raise the signal
        after the shutdown, so the process would die of it instead of exiting 0."""
        yield


def bind(host: str, port: int) -> socket.socket:
    """A listening socket, bound before uvicorn starts so that port 0's choice is known."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.setblocking(False)
    return sock


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}"


async def run_app(
    app: Starlette, sock: socket.socket, name: str, close: Callable[[], Awaitable[None]]
) -> int:
    """Serve `app` on the bound `sock` until SIGINT/SIGTERM: print "<name> listening on URL"
    once it serves, then `close` what the app holds. 0 when it served, 1 when it never did."""
    config = uvicorn.Config(
        app,
        log_level="warning",
        access_log=False,
        timeout_graceful_shutdown=SHUTDOWN_GRACE,
        lifespan="off",
    )
    server = _Server(config)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, setattr, server, "should_exit", True)
    task = asyncio.create_task(server.serve(sockets=[sock]))
    ready = asyncio.create_task(server.ready.wait())
    await asyncio.wait({task, ready}, return_when=asyncio.FIRST_COMPLETED)
    ready.cancel()
    if server.started:
        print(f"{name} listening on {url_of(sock)}", flush=True)
    try:
        await task
    finally:
        await close()
        sock.close()
    print("btexec web stopped", flush=True)
    return 0 if server.started else 1


async def serve(
    host: str, port: int, executive: str, credentials: Credentials, examples: Path | None
) -> int:
    """`btexec web`: one executive's view on HOST:PORT (OSError when it cannot listen)."""
    gateway = Gateway(executive, credentials)
    sock = bind(host, port)
    app = build_app(gateway, examples)

    async def close() -> None:
        await app.state.camera.stop()
        await gateway.close()

    return await run_app(app, sock, "btexec web", close)
