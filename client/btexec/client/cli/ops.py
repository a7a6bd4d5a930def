"""`btexec ops`: the operations, oldest first, with state, tree and times.

Filters: --state (repeatable: running, succeeded, failed, ...), --tree (a
substring of the tree's name), --mine (the operations your token created),
--creator P (those principal P created), --limit (the newest N). The CREATOR
column is the principal whose token created each one ('' when tokens are off).
"""

from __future__ import annotations

import argparse

from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_OK,
    Client,
    CommandError,
    add_command,
    connected,
    metadata,
    operation_state_name,
)
from btexec.client.cli._plugins import server_part
from btexec.client.cli._rows import print_rows
from btexec.client.cli._view import format_duration, timestamp_text
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import short_name
from google.longrunning import operations_pb2

STATES = [
    short_name(ex.OperationState, value.number).lower()
    for value in ex.OperationState.DESCRIPTOR.values
    if value.number != ex.OPERATION_STATE_UNSPECIFIED
]


COLUMNS = ("operation", "state", "tree", "creator", "created", "started", "duration", "error")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(sub, "ops", "list operations", __doc__ or "", handle)
    parser.add_argument(
        "--state",
        action="append",
        default=[],
        metavar="STATE",
        help=f"only operations in this state (repeatable): {', '.join(STATES)}",
    )
    parser.add_argument("--tree", default="", help="only trees whose name contains this")
    owner = parser.add_mutually_exclusive_group()
    owner.add_argument(
        "--mine", action="store_true", help="only the operations this command's token created"
    )
    owner.add_argument(
        "--creator", default=None, metavar="P", help="only the operations principal P created"
    )
    parser.add_argument("--limit", type=int, default=0, help="only the newest N")
    parser.add_argument("--json", action="store_true", help="one JSON object per operation")
    parser.add_argument(
        "--db",
        default="",
        metavar="URL",
        help="list from a fleet's PostgreSQL record (postgresql://...) instead of asking an "
        "executive: every cell's operations, with a CELL column (commands/_fleet_ops.py)",
    )
    parser.add_argument("--cell", default="", metavar="C", help="with --db: only cell C's")


def _states(given: list[str]) -> list[ex.OperationState.ValueType]:
    states: list[ex.OperationState.ValueType] = []
    for text in given:
        for part in text.split(","):
            key = part.strip().lower().removeprefix("operation_state_")
            if key not in STATES:
                raise CommandError(f"--state {part!r}: not a state; use one of {', '.join(STATES)}")
            states.append(ex.OperationState.Value(f"OPERATION_STATE_{key.upper()}"))
    return states


def _all(
    client: Client,
    states: list[ex.OperationState.ValueType],
    creator: str = "",
    mine: bool = False,
) -> list[operations_pb2.Operation]:
    operations: list[operations_pb2.Operation] = []
    token = ""
    while True:
        request = ex.ListOperationsRequest(
            states=states, page_size=500, page_token=token, creator=creator, mine=mine
        )
        response = client.executive.ListOperations(request, timeout=CALL_TIMEOUT)
        operations += response.operations
        token = response.next_page_token
        if not token:
            return operations


def handle(args: argparse.Namespace) -> int:
    if args.limit < 0:
        raise CommandError(f"--limit must be >= 0, got {args.limit}")
    states = _states(args.state)
    if args.creator is not None and not args.creator.strip():
        raise CommandError("--creator needs a principal's name (as in the token file)")
    if args.db:  # the fleet's record, no executive
        fleet_ops = server_part("btexec.ops_db", "handle")  # btexec-server's PostgreSQL reader
        if fleet_ops is None:
            raise CommandError(
                "--db reads a fleet's PostgreSQL record, which needs the btexec server: "
                "pip install btexec-server (or ask an executive: drop --db)"
            )
        return int(fleet_ops(args, list(states)))
    if args.cell:
        raise CommandError("--cell names a cell of a fleet's record: give --db postgresql://...")
    with connected(args.address) as client:
        operations = _all(client, states, (args.creator or "").strip(), args.mine)
    rows = []
    for operation in operations:
        meta = metadata(operation)
        if args.tree and args.tree not in meta.behavior_tree.name:
            continue
        duration = ""
        if meta.HasField("start_time"):
            end = meta.end_time if meta.HasField("end_time") else None
            if end is not None:
                nanos = end.ToNanoseconds() - meta.start_time.ToNanoseconds()
                duration = format_duration(nanos / 1e9)
            else:
                duration = "running"
        rows.append(
            {
                "operation": operation.name,
                "state": operation_state_name(meta.state),
                "tree": meta.behavior_tree.name,
                "creator": meta.creator,
                "created": timestamp_text(meta.create_time),
                "started": timestamp_text(meta.start_time),
                "ended": timestamp_text(meta.end_time),
                "duration": duration,
                "executions": meta.execution,
                "error": operation.error.message if operation.HasField("error") else "",
            }
        )
    if args.limit:
        rows = rows[-args.limit :]
    print_rows(
        rows,
        COLUMNS,
        what="operations",
        as_json=args.json,
        wrapped="error",
        style=lambda row: _ROW_STYLES.get(str(row["state"]), ""),
    )
    return EXIT_OK


_ROW_STYLES = {"RUNNING": "yellow", "FAILED": "red", "SUCCEEDED": "green", "CANCELED": "dim"}
