"""The SQLite record's layout, its version and the path from older versions.

The file says what it is in its header: `PRAGMA application_id` is APPLICATION_ID
(so a foreign SQLite file is refused rather than written into) and
`PRAGMA user_version` is the schema version. A file at an older version is
brought up to date at start by the MIGRATIONS steps, each in one transaction;
a newer one is refused (an older executive must not write a layout it does not
know).

Version 1:

- ``operations``: one row per operation. ``tree`` is the serialized
  btexec.v1.BehaviorTree, ``failure`` a serialized btexec.v1.NodeFailure
  (its reason and message are also columns, for reading the file with plain
  SQL), ``blackboard_keys`` a JSON list, times are Unix seconds.
- ``event_batches``: the node-state events, one row per committed batch of one
  operation: ``first_sequence``..``last_sequence`` (contiguous, ``count``
  events), ``data`` every field of every event in event_batches.FIELDS order, as one
  flat list (see sqlite.py: `encode_events`). A row per batch rather than per
  event is what keeps the record near the in-memory store's speed
  (bench/control_flow.py; the figures are in sqlite.py's docstring).
- ``blackboards``: the blackboard of the last execution as it stood at the end
  (key, type URL, serialized value).

Version 2 (issue 9: ownership and audit):

- ``operations.creator``: the principal that created the operation ('' when
  tokens are off, and for every operation of a version-1 file), indexed with
  the creation order for `ListOperations(creator=...)`.
- ``audit``: one row per call that is not a read (security/audit.py), ``seq``
  an increasing integer key; bounded (sql_rows.py: `AUDIT_KEEP`, and --keep-for).

Version 3 (issue 13: reusable parameterised trees):

- ``trees``: one row per registered tree (TreeRegistry): ``id`` its tree id, ``tree``
  the serialized btexec.v1.BehaviorTree as registered, ``register_time`` Unix seconds.
"""

from __future__ import annotations

from collections.abc import Callable

from sqlite_utils import Database

APPLICATION_ID = 0x62746578  # "btex"
VERSION = 3
PAGE_BYTES = 1024
"""The page size of a new record file (SQLite's default: 4096). Each commit writes every page
it changed to the WAL whole, and a checkpoint writes it again: a 20-Task operation (about
11 KB of rows: its tree, ~34 event batches, its blackboard) caused ~307 KB of writes with 4 KB
pages, ~171 KB with 1 KB pages, and under bench/load.py's 30 x 1 load the WAL filled
correspondingly slower, so the checkpoint that starts it over (maintenance.py), which holds
the writer 20-60 ms each time, came less often. Set before the first table; a file created
with another page size keeps it."""
EVENTS_FORMAT = 1
"""event_batches.format: 1 = pickle (protocol 5) of the flat field list (event_batches.FIELDS)."""


def create(db: Database) -> None:
    """Create the current layout in an empty file (inside the caller's transaction)."""
    db.table("operations").create(
        {
            "id": str,
            "tree_name": str,
            "tree": bytes,
            "state": int,
            "create_time": float,
            "start_time": float,
            "end_time": float,
            "execution": int,
            "last_sequence": int,
            "failure_reason": int,
            "failure_message": str,
            "failure": bytes,
            "blackboard_keys": str,
            "creator": str,
        },
        pk="id",
        not_null={"tree", "state", "create_time", "execution", "last_sequence", "creator"},
        defaults={"creator": ""},
        strict=True,
    )
    db.table("operations").create_index(["create_time", "id"], index_name="operations_by_time")
    db.table("operations").create_index(["state"], index_name="operations_by_state")
    _creator_index(db)
    db.table("event_batches").create(
        {
            "operation_id": str,
            "first_sequence": int,
            "last_sequence": int,
            "count": int,
            "format": int,
            "data": bytes,
        },
        pk=("operation_id", "first_sequence"),
        not_null={"last_sequence", "count", "format", "data"},
        strict=True,
    )
    db.table("blackboards").create(
        {
            "operation_id": str,
            "execution": int,
            "key": str,
            "type_url": str,
            "value": bytes,
        },
        pk=("operation_id", "key"),
        not_null={"execution", "type_url", "value"},
        strict=True,
    )
    _create_audit(db)
    _create_trees(db)


def _create_trees(db: Database) -> None:
    db.table("trees").create(
        {"id": str, "tree": bytes, "register_time": float},
        pk="id",
        not_null={"tree", "register_time"},
        strict=True,
    )


def _creator_index(db: Database) -> None:
    db.table("operations").create_index(
        ["creator", "create_time", "id"], index_name="operations_by_creator"
    )


def _create_audit(db: Database) -> None:
    db.table("audit").create(
        {
            "seq": int,
            "time": float,
            "principal": str,
            "role": str,
            "rpc": str,
            "operation": str,
            "code": int,
            "message": str,
        },
        pk="seq",
        not_null={"time", "principal", "role", "rpc", "operation", "code", "message"},
        strict=True,
    )
    db.table("audit").create_index(["principal", "seq"], index_name="audit_by_principal")
    db.table("audit").create_index(["time"], index_name="audit_by_time")


def _to_2(db: Database) -> None:
    """A version-1 file: its operations get creator '' (created before there were owners)."""
    db.execute("ALTER TABLE operations ADD COLUMN creator TEXT NOT NULL DEFAULT ''")
    _creator_index(db)
    _create_audit(db)


def _to_3(db: Database) -> None:
    """A version-2 file: no tree is registered yet."""
    _create_trees(db)


Migration = Callable[[Database], None]

MIGRATIONS: dict[int, Migration] = {1: _to_2, 2: _to_3}
"""MIGRATIONS[n] brings a file from version n to n + 1 (runs inside one transaction)."""

TABLES = frozenset({"operations", "event_batches", "blackboards", "audit", "trees"})
