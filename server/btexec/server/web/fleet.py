"""`btexec web --fleet-db postgresql://...`: one page over every cell of a fleet.

The fleet page lists every cell (its executive connected to the record or not, its gRPC
health, where it runs, its live operations by state) and every cell's operations, newest
first, filtered by state and cell, kept current by a Server-Sent Event stream like the
operations page's. It reads the shared PostgreSQL record directly (fleet_query.py), so it
needs no executive to list, and shows a cell whose executive is down as down, with its last
rows. Each operation links to its page on its cell's own web view (`--cell-web`): the
operation page drives one executive, and that executive is the cell's.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

import uvicorn
from btexec.client.credentials import Credentials
from btexec.server.web.app import LIST_POLL, RETRY_MS, STATIC
from btexec.server.web.fleet_health import FleetHealth
from btexec.server.web.fleet_query import FleetRecord, FleetRecordError, state_value
from btexec.server.web.serve import SHUTDOWN_GRACE, _bind, _Server, url_of
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles


class CellLinksError(ValueError):
    """A --cell-web value that is neither CELL=URL nor a URL with {cell}."""


@dataclass
class CellLinks:
    """Where each cell's web view is: CELL=URL entries, else a template with {cell}."""

    urls: dict[str, str]
    template: str = ""

    @classmethod
    def parse(cls, values: Sequence[str]) -> CellLinks:
        urls: dict[str, str] = {}
        template = ""
        for value in values:
            name, sep, url = value.partition("=")
            if sep and name and not any(c in name for c in "/:{"):
                if not url.startswith(("http://", "https://")):
                    raise CellLinksError(f"--cell-web {value!r}: the URL must be http(s)://...")
                urls[name] = url
            elif "{cell}" in value and value.startswith(("http://", "https://")):
                if template:
                    raise CellLinksError(f"--cell-web: two templates, {template!r} and {value!r}")
                template = value
            else:
                raise CellLinksError(
                    f"--cell-web {value!r}: give CELL=http(s)://HOST[:PORT] or a URL with "
                    "{cell} in it, e.g. https://{cell}.btexec.example"
                )
        return cls(urls, template)

    def web(self, cell: str) -> str | None:
        url = self.urls.get(cell) or (
            self.template.replace("{cell}", cell) if self.template else ""
        )
        return url.rstrip("/") or None


class SharedSnapshots:
    """One snapshot per filter per LIST_POLL however many pages stream it: the record's
    load grows with the filters in use, not with the people watching."""

    def __init__(self, make: Callable[[list[int], str], Awaitable[dict[str, Any]]]) -> None:
        self._make = make
        self._made: dict[tuple[tuple[int, ...], str], tuple[float, str]] = {}
        self._pending: dict[tuple[tuple[int, ...], str], asyncio.Task[str]] = {}

    async def text(self, states: list[int], cell: str) -> str:
        key = (tuple(sorted(states)), cell)
        made = self._made.get(key)
        if made is not None and time.monotonic() - made[0] < LIST_POLL:
            return made[1]
        task = self._pending.get(key)
        if task is None:
            task = self._pending[key] = asyncio.create_task(self._run(key))
            task.add_done_callback(lambda _: self._pending.pop(key, None))
        return await asyncio.shield(task)

    async def _run(self, key: tuple[tuple[int, ...], str]) -> str:
        text = json.dumps(await self._make(list(key[0]), key[1]), separators=(",", ":"))
        self._made[key] = (time.monotonic(), text)
        return text


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def build_fleet_app(record: FleetRecord, health: FleetHealth, links: CellLinks) -> Starlette:
    async def page(request: Request) -> Response:
        return FileResponse(STATIC / "fleet.html", headers={"Cache-Control": "no-cache"})

    def filters(request: Request) -> tuple[list[int], str] | JSONResponse:
        try:
            states = [state_value(s) for s in request.query_params.getlist("state") if s]
        except ValueError as error:
            return _error(400, str(error))
        return states, request.query_params.get("cell", "")

    async def snapshot(states: list[int], cell: str) -> dict[str, Any]:
        try:
            cells = await record.cells()
            operations = await record.operations(states, cell)
        except FleetRecordError as error:
            return {"error": str(error)}
        checks = await asyncio.gather(*(health.check(c.address) for c in cells))
        webs = {c.name: links.web(c.name) for c in cells}
        for op in operations:
            web = webs.get(op["cell"]) or links.web(op["cell"])
            op["url"] = f"{web}/operations/{op['id']}" if web else None
        return {
            "record": record.where,
            "cells": [
                {
                    "name": c.name,
                    "connected": c.connected,
                    "health": check.status,
                    "health_detail": check.detail,
                    "address": c.address,
                    "host": c.host,
                    "pid": c.pid,
                    "started": c.started * 1000.0 if c.started else None,
                    "live": c.live,
                    "web": webs[c.name],
                }
                for c, check in zip(cells, checks, strict=True)
            ],
            "operations": operations,
        }

    shared = SharedSnapshots(snapshot)

    async def fleet(request: Request) -> Response:
        chosen = filters(request)
        if isinstance(chosen, JSONResponse):
            return chosen
        found = await snapshot(*chosen)
        return JSONResponse(found, status_code=502 if "error" in found else 200)

    async def stream(request: Request) -> Response:
        chosen = filters(request)
        if isinstance(chosen, JSONResponse):
            return chosen

        async def body() -> AsyncIterator[str]:
            yield f"retry: {RETRY_MS}\n\n"
            last = ""
            while True:
                text = await shared.text(*chosen)
                if text != last:
                    last = text
                    yield f"data: {text}\n\n"
                await asyncio.sleep(LIST_POLL)

        return StreamingResponse(
            body(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    return Starlette(
        routes=[
            Route("/", page),
            Route("/api/fleet", fleet),
            Route("/api/fleet-stream", stream),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ]
    )


async def serve_fleet(
    host: str, port: int, fleet_db: str, credentials: Credentials, links: CellLinks
) -> int:
    """Like serve.serve, for the fleet page (FleetRecordError on a URL that cannot parse)."""
    record = FleetRecord(fleet_db)
    health = FleetHealth(credentials)
    sock = _bind(host, port)
    config = uvicorn.Config(
        build_fleet_app(record, health, links),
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
        print(f"btexec web (fleet of {record.where}) listening on {url_of(sock)}", flush=True)
    try:
        await task
    finally:
        await health.close()
        await record.close()
        sock.close()
    print("btexec web stopped", flush=True)
    return 0 if server.started else 1
