"""`btexec ops --db postgresql://… [--cell C]`: every cell's operations, from the record.

No executive is asked: the rows come from the fleet's PostgreSQL record (store/fleet_query.py),
so a cell whose executive is down is listed too. The same filters and output as `btexec ops`
(table on a terminal, tab-separated otherwise, --json), with a CELL column first.
"""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from typing import Any

from btexec.client.cli._common import (
    EXIT_OK,
    EXIT_UNREACHABLE,
    CommandError,
    operation_state_name,
)
from btexec.client.cli._rows import print_rows
from btexec.client.cli._view import format_duration
from btexec.server.store.errors import StoreError
from btexec.server.store.fleet_query import FleetOperation, FleetReader
from btexec.server.store.postgres_cells import check_name

COLUMNS = (
    "cell",
    "operation",
    "state",
    "tree",
    "creator",
    "created",
    "started",
    "duration",
    "error",
)


def _time(seconds: float | None) -> str:
    if not seconds:
        return "-"
    return datetime.fromtimestamp(seconds, tz=UTC).astimezone().strftime("%Y-%m-%d %H:%M:%S")


def row_of(operation: FleetOperation) -> dict[str, Any]:
    duration = ""
    if operation.start_time is not None:
        if operation.end_time is not None:
            duration = format_duration(operation.end_time - operation.start_time)
        else:
            duration = "running"
    return {
        "cell": operation.cell,
        "operation": operation.name,
        "state": operation_state_name(operation.state),
        "tree": operation.tree_name,
        "creator": operation.creator,
        "created": _time(operation.create_time),
        "started": _time(operation.start_time),
        "ended": _time(operation.end_time),
        "duration": duration,
        "executions": operation.execution,
        "error": operation.failure_message or "",
    }


def handle(args: argparse.Namespace, states: list[int]) -> int:
    """The --db path of `btexec ops` (its filters already checked by ops.handle)."""
    if args.mine:
        raise CommandError("--mine needs an executive to know your token; with --db use --creator")
    cell = args.cell or ""
    if cell:
        try:
            check_name(cell)
        except ValueError as error:
            raise CommandError(str(error)) from None
    creator = args.creator.strip() if args.creator is not None else None
    try:
        with FleetReader(args.db) as reader:
            operations = reader.operations(cell, states, creator)
    except StoreError as error:
        status = EXIT_UNREACHABLE if "cannot reach" in str(error) else 2
        raise CommandError(str(error), status) from None
    rows = [row_of(op) for op in operations if not args.tree or args.tree in op.tree_name]
    if args.limit:
        rows = rows[-args.limit :]
    where = f"cell {cell}" if cell else "every cell"
    print_rows(rows, COLUMNS, what=f"operations, {where}", as_json=args.json, wrapped="error")
    return EXIT_OK
