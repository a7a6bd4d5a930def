"""`btexec web`: the browser frontend, its own process and a gRPC client of the executive."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Callable
from pathlib import Path

from btexec.client.cli._common import (
    ADDRESS_ENV,
    DEFAULT_ADDRESS,
    EXIT_USAGE,
    add_credential_flags,
    credentials_from,
)
from btexec.client.credentials import CredentialsError
from btexec.server.flag_types import env_flag

DEFAULT_LISTEN = "127.0.0.1:8080"


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"must be HOST:PORT (port 0 picks one), got {text!r}")
    return host.strip("[]"), int(port)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "web",
        help="serve the web frontend (a client of the executive)",
        description="Serve the on-prem web frontend: operations, live trees, the world camera, "
        "blackboards and controls. It is a gRPC client of the executive, like the CLI.",
    )
    env_flag(
        parser,
        "--listen",
        "BTEXEC_WEB_LISTEN",
        DEFAULT_LISTEN,
        "where to serve HTTP, port 0 picking a free one",
        shown="%(default)s, loopback only",
        type=_address,
        metavar="HOST:PORT",
    )
    env_flag(
        parser,
        "--executive",
        ADDRESS_ENV,
        DEFAULT_ADDRESS,
        "the executive",
        metavar="HOST:PORT",
    )
    env_flag(
        parser,
        "--fleet-db",
        "BTEXEC_FLEET_DB",
        "",
        "serve the fleet page instead, --executive then not used: every cell's operations "
        "and health, read from the fleet's PostgreSQL record (postgresql://USER@HOST:PORT/DB; "
        "the password from PGPASSWORD or ~/.pgpass)",
        shown=None,
        metavar="POSTGRESQL_URL",
    )
    parser.add_argument(
        "--cell-web",
        action="append",
        default=[],
        metavar="CELL=URL|URL",
        help="with --fleet-db: where a cell's own web view is, so its operations link to "
        "their pages: CELL=http://HOST:PORT (repeatable) or a URL with {cell} in it, e.g. "
        "https://{cell}.btexec.example",
    )
    parser.add_argument(
        "--examples",
        default="examples/trees",
        metavar="DIR",
        help="folder of trees the skills page offers to start (default %(default)s)",
    )
    add_credential_flags(parser)
    parser.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from btexec.server.web.serve import serve  # starlette and uvicorn only for this command

    host, port = args.listen if isinstance(args.listen, tuple) else _address(args.listen)
    if args.fleet_db:
        return _run_fleet(args, host, port)
    examples = Path(args.examples).resolve()

    def start() -> int:
        credentials = credentials_from(args)
        return asyncio.run(
            serve(host, port, args.executive, credentials, examples if examples.is_dir() else None)
        )

    return _until_stopped(host, port, start)


def _run_fleet(args: argparse.Namespace, host: str, port: int) -> int:
    from btexec.server.web.fleet import CellLinks, CellLinksError, serve_fleet
    from btexec.server.web.fleet_query import FleetRecordError

    def start() -> int:
        links = CellLinks.parse(args.cell_web)
        credentials = credentials_from(args)
        return asyncio.run(serve_fleet(host, port, args.fleet_db, credentials, links))

    return _until_stopped(host, port, start, CellLinksError, FleetRecordError)


def _until_stopped(
    host: str, port: int, start: Callable[[], int], *refusals: type[Exception]
) -> int:
    """`start()`'s exit status; bad credentials (or `refusals`: other bad input) and a port
    it cannot listen on are one line on stderr and EXIT_USAGE, never a traceback."""
    bad_input: tuple[type[Exception], ...] = (CredentialsError, *refusals)
    try:
        return start()
    except bad_input as error:
        print(f"btexec web: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        print(f"btexec web: cannot listen on {host}:{port}: {error.strerror}", file=sys.stderr)
        return EXIT_USAGE
