"""`btexec serve`: starts the executive.

The `btexec` command line is the client's (btexec.client.cli, shipped with btexec-client);
this distribution adds `serve` to it through its ``btexec.commands`` entry point, as it adds
`web`, `dev-certs` and `ops --db` (btexec.server.commands). build_parser and main are the
whole CLI's, kept here for callers that start the executive in-process.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
from collections.abc import Callable, Sequence

from btexec.client.cli import main as client_cli
from btexec.server import cel, collector
from btexec.server.app import Config, Executive, StartupError
from btexec.server.budget import add_serve_flags as add_budget_flags
from btexec.server.budget import budget_limits
from btexec.server.compiler import DECODABLE_DEPTH, Limits
from btexec.server.flag_types import (
    count,
    duration,
    env_flag,
    positive,
    positive_duration,
    refusing,
)
from btexec.server.operations import Retention
from btexec.server.resources.cell import CellError, cell_of
from btexec.server.security.config import add_serve_flags, security_config
from btexec.server.skill_registry import DEFAULT_REGISTER_TIMEOUT, MAX_REGISTER_TIMEOUT
from btexec.skills.health_port import HealthPortError, add_health_flags, health_from_args


def _seconds(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None


_register_timeout = refusing(
    _seconds,
    lambda value: not 0 < value <= MAX_REGISTER_TIMEOUT,
    f"must be above 0 and at most {MAX_REGISTER_TIMEOUT} s, got {{text}}",
)
_depth = refusing(
    positive,
    lambda value: value > DECODABLE_DEPTH,
    f"at most {DECODABLE_DEPTH} (protobuf decodes no deeper request), got {{value}}",
)
"""A depth protobuf can decode: deeper trees could never arrive (DECODABLE_DEPTH)."""
_cel_cost = refusing(
    positive,
    lambda value: value < cel.INLINE_COST,
    f"must be at least {cel.INLINE_COST}, got {{value}}",
)


_LIMIT_FLAGS: tuple[tuple[str, Callable[[str], int], str | None, str], ...] = (
    (
        "--max-nodes",
        positive,
        None,
        "largest tree accepted (default %(default)s: Create, Start and Get of a tree "
        "that large each hold the event loop up to ~40 ms; raising it trades responsiveness, "
        "~60-80 ms at 100,000 nodes)",
    ),
    (
        "--max-depth",
        _depth,
        None,
        f"deepest tree accepted, in levels (default and most: {DECODABLE_DEPTH}; SubTree, "
        "Selector and Fallback levels count 3 toward protobuf's nesting limit, so at most 31)",
    ),
    (
        "--max-tree-bytes",
        positive,
        "BYTES",
        "largest CreateOperation tree, serialized (default %(default)s)",
    ),
    (
        "--max-live-operations",
        positive,
        "N",
        "operations accepted, running, suspended or canceling at once; past it "
        "CreateOperation is RESOURCE_EXHAUSTED (default %(default)s)",
    ),
    (
        "--max-live-nodes",
        positive,
        "N",
        "nodes of those operations together (about 1.2 KB of memory each); past it "
        "CreateOperation is RESOURCE_EXHAUSTED (default %(default)s)",
    ),
    (
        "--max-watchers",
        positive,
        "N",
        "open WatchOperation streams in total (default %(default)s)",
    ),
    (
        "--max-watchers-per-operation",
        positive,
        "N",
        "open WatchOperation streams on one operation (default %(default)s)",
    ),
)
"""(flag, type, metavar, help): one row per field of compiler.Limits, the field named as
its flag (--max-nodes: Limits.max_nodes), its default the field's; _config reads them back."""


def _dest(flag: str) -> str:
    return flag.removeprefix("--").replace("-", "_")


def _serve_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    serve = sub.add_parser(
        "serve",
        help="start the executive",
        description="Start the executive: every service on one gRPC port.",
    )
    serve.set_defaults(handler=run_serve)
    env_flag(
        serve,
        "--listen",
        "BTEXEC_LISTEN",
        "127.0.0.1:50051",
        "address to listen on, port 0 picking a free one",
        metavar="HOST:PORT",
    )
    env_servers = [s for s in os.environ.get("BTEXEC_SKILL_SERVERS", "").split(",") if s]
    serve.add_argument(
        "--skill-server",
        action="append",
        default=None,
        metavar="HOST:PORT",
        help="a skill server to register (repeatable; env BTEXEC_SKILL_SERVERS, comma-separated)",
    )
    serve.set_defaults(env_skill_servers=env_servers)
    env_flag(
        serve,
        "--db",
        "BTEXEC_DB",
        "var/btexec.db",
        "SQLite file for the record, :memory:, or a PostgreSQL URL shared by a fleet "
        "(postgresql://USER@HOST:PORT/DB, with --cell)",
    )
    env_flag(
        serve,
        "--cell",
        "BTEXEC_CELL",
        "",
        "the cell this executive drives, in a PostgreSQL --db: every row it writes "
        "carries it, and only one executive per cell may run",
        shown=None,
        metavar="NAME",
    )
    env_flag(
        serve,
        "--db-outage-limit",
        "BTEXEC_DB_OUTAGE_LIMIT",
        "30",
        "how long a lost connection to a PostgreSQL --db is retried while trees keep "
        "running; past it, operations fail with the reason",
        type=positive_duration,
        metavar="SECONDS",
    )
    serve.add_argument(
        "--no-world", action="store_true", help="do not serve the PyBullet world in this process"
    )
    env_flag(
        serve,
        "--world-address",
        "BTEXEC_WORLD_ADDRESS",
        "",
        "use a WorldService running elsewhere",
        shown=None,
        metavar="HOST:PORT",
    )
    env_flag(
        serve,
        "--advertise",
        "BTEXEC_ADVERTISE",
        "",
        "the address skill servers reach this executive's world at",
        shown="the listen address, 0.0.0.0 as 127.0.0.1",
        metavar="HOST:PORT",
    )
    serve.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    for flag, kind, metavar, text in _LIMIT_FLAGS:
        serve.add_argument(
            flag, type=kind, default=getattr(Limits, _dest(flag)), metavar=metavar, help=text
        )
    serve.add_argument(
        "--max-cel-cost",
        type=_cel_cost,
        default=cel.MAX_COST,
        metavar="UNITS",
        help="cost limit of one CEL evaluation, in units of about one node evaluated or one "
        "list element (8 characters) built or traversed; an expression estimated over it is "
        "refused at create time, one going over it at run time fails (default %(default)s)",
    )
    serve.add_argument(
        "--keep-in-memory",
        type=count,
        default=Retention.keep_in_memory,
        metavar="N",
        help="finished operations held in memory; older ones are read back from the "
        "record (default %(default)s)",
    )
    serve.add_argument(
        "--skill-server-wait",
        type=float,
        default=10.0,
        help="seconds to wait for configured skill servers at start",
    )
    serve.add_argument(
        "--skill-register-timeout",
        type=_register_timeout,
        default=DEFAULT_REGISTER_TIMEOUT,
        metavar="SECONDS",
        help="how long one RegisterSkillServer may dial before it gives up, unless the request "
        f"says (at most {MAX_REGISTER_TIMEOUT} s; default %(default)s)",
    )
    env_flag(
        serve,
        "--keep-operations",
        "BTEXEC_KEEP_OPERATIONS",
        "0",
        "keep the N most recent operations in the record; older finished ones are deleted",
        shown="0: keep all",
        type=count,
        metavar="N",
    )
    env_flag(
        serve,
        "--keep-for",
        "BTEXEC_KEEP_FOR",
        "0",
        "delete finished operations that ended longer ago than this: seconds, or a "
        "number with s, m, h or d, e.g. 12h",
        shown="0: forever",
        type=duration,
        metavar="DURATION",
    )
    serve.add_argument(
        "--resource",
        action="append",
        default=[],
        metavar="TYPE=NAME",
        help="a resource of the cell, e.g. arm=panda (repeatable); Tasks bind their skills' "
        "resource slots to these and never share one at once (docs/resources.md). With no "
        "--resource and no --resource-file: the PyBullet cell's, arm=panda "
        "gripper=panda_hand camera=camera",
    )
    serve.add_argument(
        "--resource-file",
        default="",
        metavar="FILE",
        help='the cell\'s resources as JSON: {"resources": [{"name": "panda", "type": "arm"}, '
        "...]} (with --resource: both)",
    )
    add_serve_flags(serve)  # TLS, tokens, skill-server TLS (btexec/server/security/config.py)
    add_budget_flags(serve)  # per-operation budgets (btexec/server/budget.py)
    add_health_flags(serve, env_prefix="BTEXEC")  # plaintext health-only port (probes)


def _config(args: argparse.Namespace) -> Config:
    return Config(
        listen=args.listen,
        skill_servers=args.skill_server or args.env_skill_servers,
        db=args.db,
        world=not args.no_world,
        world_address=args.world_address,
        advertise=args.advertise,
        seed=args.seed,
        security=security_config(args),
        limits=Limits(**{_dest(flag): getattr(args, _dest(flag)) for flag, *_ in _LIMIT_FLAGS}),
        skill_server_wait=args.skill_server_wait,
        skill_register_timeout=args.skill_register_timeout,
        keep_operations=args.keep_operations,
        keep_seconds=args.keep_for,
        keep_in_memory=args.keep_in_memory,
        budget=budget_limits(args),
        cell=cell_of(args.resource, args.resource_file),
        db_cell=args.cell,
        db_outage_limit=args.db_outage_limit,
        health=health_from_args(args),
    )


def _settle() -> None:
    """Once start-up has loaded everything, before the first call is taken.

    lark builds the CEL parser on its first compile (~130 ms of CPU): built here, not on the
    loop while serving a request. What start-up loaded (modules, descriptors, the CEL
    grammar) never becomes garbage; left to the collector, each full collection walks it
    all while holding the loop (~50 ms here), so it is frozen (collector.py, which says why
    the thresholds are CPython's). Frozen before gRPC serves, never after: the server's
    waiting per-call states (grpc's RPCState) would be frozen too, and the cycle a refused
    call leaves (its abort exception's frames hold its context and so its RPCState, which
    holds the exception) could then never be collected, keeping the refused request with
    it (a 50,001-node tree, ~15 MB: test_limits.py).
    """
    cel.compile_expression("k == 1")
    collector.settle()


async def serve(config: Config) -> int:
    executive = Executive(config)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await executive.start(before_serving=_settle)
    except StartupError as error:
        print(f"btexec serve: {error}", file=sys.stderr)
        await executive.stop(0)
        return 2
    loop.add_signal_handler(signal.SIGHUP, executive.reload_tokens)
    if executive.health_port is not None:  # before the line scripts wait for
        print(executive.health_port.announce(), flush=True)
    print(f"btexec executive listening on {executive.address}", flush=True)
    await stop.wait()
    print("btexec executive stopping", flush=True)
    await executive.stop()
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """`btexec serve`, added to the client's CLI (btexec.client.cli) by this distribution's
    ``btexec.commands`` entry point (server/pyproject.toml)."""
    _serve_parser(sub)


def run_serve(args: argparse.Namespace) -> int:
    cel.set_max_cost(args.max_cel_cost)  # one limit for the whole process
    try:
        config = _config(args)
    except (CellError, HealthPortError) as error:
        print(f"btexec serve: {error}", file=sys.stderr)
        return 2
    return asyncio.run(serve(config))


def build_parser() -> argparse.ArgumentParser:
    """The whole `btexec` parser, serve included (the CLI itself is btexec.client.cli)."""
    return client_cli.build_parser()


def main(argv: Sequence[str] | None = None) -> int:
    return client_cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
