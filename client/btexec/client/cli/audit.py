"""`btexec audit`: who did what, oldest first (needs an admin token once tokens are on).

Every call that is not a read is listed, accepted or refused: its time, principal
("unauthenticated" for a missing or unknown token), the RPC, the operation it named
and the outcome (OK, or the status code and message). Filters: --principal P,
--since T (an ISO 8601 time such as 2026-12-15T05:00:00Z or 2026-12-15 05:00, or
an age such as 30s, 10m, 2h, 7d), --limit (the newest N).
"""

from __future__ import annotations

import argparse
import re
import time
from datetime import UTC, datetime

from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_OK,
    Client,
    CommandError,
    add_command,
    connected,
)
from btexec.client.cli._rows import print_rows
from btexec.client.cli._view import timestamp_text
from btexec.v1 import audit_pb2, audit_pb2_grpc
from google.protobuf import timestamp_pb2

COLUMNS = ("time", "principal", "rpc", "operation", "outcome")
_AGE = re.compile(r"^(\d+(?:\.\d+)?)([smhd])$")
_UNIT = {"s": 1, "m": 60, "h": 3600, "d": 86400}


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(sub, "audit", "list who did what", __doc__ or "", handle)
    parser.add_argument("--principal", default="", metavar="P", help="only P's calls")
    parser.add_argument(
        "--since", default="", metavar="T", help="only calls from T on (ISO 8601, or 30m, 2h...)"
    )
    parser.add_argument("--limit", type=int, default=0, help="only the newest N")
    parser.add_argument("--json", action="store_true", help="one JSON object per entry")


def since_seconds(text: str, now: float | None = None) -> float:
    """--since as Unix seconds: an age before now, or an ISO 8601 time (UTC if unzoned)."""
    text = text.strip()
    age = _AGE.match(text)
    if age:
        return (time.time() if now is None else now) - float(age.group(1)) * _UNIT[age.group(2)]
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        raise CommandError(
            f"--since {text!r}: expected an ISO 8601 time (2026-12-15T05:00:00Z) or an age "
            "(30s, 10m, 2h, 7d)"
        ) from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()


def _entries(
    client: Client, request: audit_pb2.ListAuditEntriesRequest
) -> list[audit_pb2.AuditEntry]:
    stub = audit_pb2_grpc.AuditServiceStub(client.channel)
    entries: list[audit_pb2.AuditEntry] = []
    while True:
        response = stub.ListAuditEntries(request, timeout=CALL_TIMEOUT)
        entries += response.entries
        if not response.next_page_token:
            return entries
        request.page_token = response.next_page_token


def outcome(entry: audit_pb2.AuditEntry) -> str:
    if entry.code == 0:
        return "OK"
    return f"{entry.code_name}: {entry.message}" if entry.message else entry.code_name


def handle(args: argparse.Namespace) -> int:
    if args.limit < 0:
        raise CommandError(f"--limit must be >= 0, got {args.limit}")
    request = audit_pb2.ListAuditEntriesRequest(principal=args.principal.strip(), page_size=1000)
    if args.since:
        stamp = timestamp_pb2.Timestamp()
        stamp.FromNanoseconds(int(since_seconds(args.since) * 1e9))
        request.since.CopyFrom(stamp)
    with connected(args.address) as client:
        entries = _entries(client, request)
    if args.limit:
        entries = entries[-args.limit :]
    rows = [
        {
            "time": timestamp_text(entry.time),
            "principal": entry.principal,
            "role": entry.role,
            "rpc": entry.rpc.rsplit("/", 1)[-1],
            "operation": entry.operation,
            "outcome": outcome(entry),
            "code": entry.code_name,
        }
        for entry in entries
    ]
    print_rows(
        rows,
        COLUMNS,
        what="audit entries",
        as_json=args.json,
        wrapped="outcome",
        style=lambda row: "" if row["code"] == "OK" else "red",
    )
    return EXIT_OK
