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
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

from btexec.client.credentials import Credentials
from btexec.server.web.fleet_health import FleetHealth, Health
from btexec.server.web.fleet_query import CellRow, FleetRecord, FleetRecordError, state_value
from btexec.server.web.replies import LIST_POLL, STATIC, error, page, polled_stream
from btexec.server.web.serve import bind, run_app
from btexec.server.web.shared_answers import SharedAnswers
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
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
        self._texts = SharedAnswers(self._text, LIST_POLL)

    async def text(self, states: list[int], cell: str) -> str:
        return await self._texts.get((tuple(sorted(states)), cell))

    async def _text(self, key: tuple[tuple[int, ...], str]) -> str:
        return json.dumps(await self._make(list(key[0]), key[1]), separators=(",", ":"))


def _filters(request: Request) -> tuple[list[int], str] | JSONResponse:
    """The `state` and `cell` query parameters, or a 400 naming the unknown state."""
    try:
        states = [state_value(s) for s in request.query_params.getlist("state") if s]
    except ValueError as failure:
        return error(400, str(failure))
    return states, request.query_params.get("cell", "")


def _cell_json(cell: CellRow, check: Health, web: str | None) -> dict[str, Any]:
    return {
        "name": cell.name,
        "connected": cell.connected,
        "health": check.status,
        "health_detail": check.detail,
        "address": cell.address,
        "host": cell.host,
        "pid": cell.pid,
        "started": cell.started * 1000.0 if cell.started else None,
        "live": cell.live,
        "web": web,
    }


async def fleet_snapshot(
    record: FleetRecord, health: FleetHealth, links: CellLinks, states: list[int], cell: str
) -> dict[str, Any]:
    """The page's whole view: every cell with its health, the operations (of `states`, in
    `cell`) each with its link; {"error": ...} when the record cannot be read."""
    try:
        cells = await record.cells()
        operations = await record.operations(states, cell)
    except FleetRecordError as failure:
        return {"error": str(failure)}
    checks = await asyncio.gather(*(health.check(c.address) for c in cells))
    webs = {c.name: links.web(c.name) for c in cells}
    for op in operations:
        web = webs.get(op["cell"]) or links.web(op["cell"])
        op["url"] = f"{web}/operations/{op['id']}" if web else None
    return {
        "record": record.where,
        "cells": [_cell_json(c, h, webs[c.name]) for c, h in zip(cells, checks, strict=True)],
        "operations": operations,
    }


def build_fleet_app(record: FleetRecord, health: FleetHealth, links: CellLinks) -> Starlette:
    async def snapshot(states: list[int], cell: str) -> dict[str, Any]:
        return await fleet_snapshot(record, health, links, states, cell)

    shared = SharedSnapshots(snapshot)

    async def fleet(request: Request) -> Response:
        chosen = _filters(request)
        if isinstance(chosen, JSONResponse):
            return chosen
        found = await snapshot(*chosen)
        return JSONResponse(found, status_code=502 if "error" in found else 200)

    async def stream(request: Request) -> Response:
        chosen = _filters(request)
        if isinstance(chosen, JSONResponse):
            return chosen
        return polled_stream(lambda: shared.text(*chosen))

    return Starlette(
        routes=[
            Route("/", page("fleet.html")),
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
    sock = bind(host, port)

    async def close() -> None:
        await health.close()
        await record.close()

    app = build_fleet_app(record, health, links)
    return await run_app(app, sock, f"btexec web (fleet of {record.where})", close)
