"""The PostgreSQL record's layout, its version and the path from older versions.

Everything lives in the schema ``btexec`` of the database --db names, so the record can
share a database with other applications. ``btexec.meta`` says what it is: the key
``application`` is ``btexec`` (a schema called btexec without it is someone else's and is
refused untouched) and ``schema_version`` is the layout's version. At start an executive
takes a transaction-scoped advisory lock (MIGRATION_LOCK) so that executives starting
together migrate once, then brings an older layout up to date with the MIGRATIONS steps,
each in the same transaction, and refuses a newer one (an older executive must not write a
layout it does not know). DDL is transactional in PostgreSQL: a failed step leaves the
record as it was.

Version 1 (the layout of the SQLite record's version 2, plus the cell):

- ``cells``: one row per cell that ever opened the record; ``lock_key`` is the number its
  executive's advisory lock is taken on (postgres_cells.py); ``host``, ``pid``, ``address``
  and ``started`` say which executive opened it last (shown when a second one is refused,
  and by the fleet view).
- ``operations``: as in SQLite (schema.py), plus ``cell``. The key is the operation id
  alone: ids are unique across the fleet, so ``operations/{id}`` names one operation
  whichever cell ran it.
- ``event_batches``: one row per committed batch, as in SQLite (event_batches.py encodes
  ``data``), plus ``cell``.
- ``blackboards``, ``audit``: as in SQLite, plus ``cell``.
- ``trees``: the registered trees (TreeRegistry) of each cell, keyed by (cell, id): each
  cell registers its own.

Large columns (event batches, trees) are compressed with LZ4 where the server offers it
(`_fast_compression`). Every row carries its cell, so the record can be queried, pruned and
partitioned by cell without a join.
"""

from __future__ import annotations

from collections.abc import Callable

import psycopg

APPLICATION = "btexec"
VERSION = 1
SCHEMA = "btexec"
MIGRATION_LOCK = (0x62746578, 0)
"""pg_advisory_xact_lock keys held while the layout is checked and migrated ("btex", 0)."""

_CREATE = """
CREATE TABLE btexec.meta (
    key text PRIMARY KEY,
    value text NOT NULL
);
CREATE TABLE btexec.cells (
    name text PRIMARY KEY,
    lock_key integer GENERATED ALWAYS AS IDENTITY UNIQUE,
    created double precision NOT NULL,
    started double precision,
    host text NOT NULL DEFAULT '',
    pid integer NOT NULL DEFAULT 0,
    address text NOT NULL DEFAULT ''
);
CREATE TABLE btexec.operations (
    id text PRIMARY KEY,
    cell text NOT NULL REFERENCES btexec.cells (name),
    tree_name text NOT NULL,
    tree bytea NOT NULL,
    state integer NOT NULL,
    create_time double precision NOT NULL,
    start_time double precision,
    end_time double precision,
    execution integer NOT NULL,
    last_sequence bigint NOT NULL,
    failure_reason integer,
    failure_message text,
    failure bytea,
    blackboard_keys text,
    creator text NOT NULL DEFAULT ''
);
CREATE INDEX operations_by_time ON btexec.operations (cell, create_time, id);
CREATE INDEX operations_by_state ON btexec.operations (cell, state);
CREATE INDEX operations_by_creator ON btexec.operations (cell, creator, create_time, id);
CREATE INDEX operations_across_cells ON btexec.operations (create_time, id);
CREATE TABLE btexec.event_batches (
    operation_id text NOT NULL,
    first_sequence bigint NOT NULL,
    last_sequence bigint NOT NULL,
    count integer NOT NULL,
    format integer NOT NULL,
    data bytea NOT NULL,
    cell text NOT NULL,
    PRIMARY KEY (operation_id, first_sequence)
);
CREATE TABLE btexec.blackboards (
    operation_id text NOT NULL,
    key text NOT NULL,
    execution integer NOT NULL,
    type_url text NOT NULL,
    value bytea NOT NULL,
    cell text NOT NULL,
    PRIMARY KEY (operation_id, key)
);
CREATE TABLE btexec.audit (
    seq bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    cell text NOT NULL,
    time double precision NOT NULL,
    principal text NOT NULL,
    role text NOT NULL,
    rpc text NOT NULL,
    operation text NOT NULL,
    code integer NOT NULL,
    message text NOT NULL
);
CREATE INDEX audit_by_cell ON btexec.audit (cell, seq);
CREATE INDEX audit_by_principal ON btexec.audit (cell, principal, seq);
CREATE INDEX audit_by_time ON btexec.audit (cell, time);
CREATE TABLE btexec.trees (
    cell text NOT NULL,
    id text NOT NULL,
    tree bytea NOT NULL,
    register_time double precision NOT NULL,
    PRIMARY KEY (cell, id)
);
"""

TABLES = frozenset(
    {"meta", "cells", "operations", "event_batches", "blackboards", "audit", "trees"}
)

Migration = Callable[[psycopg.Connection[tuple[object, ...]]], None]
MIGRATIONS: dict[int, Migration] = {}
"""MIGRATIONS[n] brings a record from version n to n + 1 (inside the start-up transaction)."""


def _fast_compression(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    """Event batches and trees compressed with LZ4 rather than pglz, where the server has
    it (PostgreSQL 14+ built with lz4, as Debian's is). Measured here (bench/fleet.py's
    overhead, 10,000-node control-flow tree): the PostgreSQL record took 1.96-2.10x the
    in-memory store's time with pglz, 1.39-1.42x with LZ4 (pglz's CPU on a 2-core machine
    competes with the executive's), and 2.04x with no compression at all. A server without
    LZ4 keeps its default: only a bit slower, never wrong."""
    for column in ("btexec.event_batches ALTER COLUMN data", "btexec.operations ALTER COLUMN tree"):
        try:
            with conn.transaction():  # a savepoint: its failure leaves the rest standing
                conn.execute(f"ALTER TABLE {column} SET COMPRESSION lz4".encode())
        except psycopg.Error:
            return


class SchemaProblem(Exception):
    """The database holds no usable btexec layout; the message says what and what to do."""


def prepare(conn: psycopg.Connection[tuple[object, ...]], where: str) -> int:
    """Create, check or migrate the layout (the caller holds a transaction); the version
    the record was at before."""
    conn.execute("SELECT pg_advisory_xact_lock(%s, %s)", MIGRATION_LOCK)
    tables = {
        str(row[0])
        for row in conn.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_schema = %s", [SCHEMA]
        )
    }
    if not tables:
        conn.execute(f"CREATE SCHEMA IF NOT EXISTS {SCHEMA}")
        for statement in _CREATE.split(";"):
            if statement.strip():
                conn.execute(statement.encode())
        conn.execute(
            "INSERT INTO btexec.meta (key, value) VALUES ('application', %s), "
            "('schema_version', %s)",
            [APPLICATION, str(VERSION)],
        )
        _fast_compression(conn)
        return VERSION
    meta: dict[str, str] = {}
    if "meta" in tables:
        meta = {str(k): str(v) for k, v in conn.execute("SELECT key, value FROM btexec.meta")}
    if meta.get("application") != APPLICATION:
        listed = ", ".join(sorted(tables))
        raise SchemaProblem(
            f"{where} has a schema '{SCHEMA}' that is not a btexec record (tables: {listed}); "
            "pass another --db"
        )
    version = int(meta.get("schema_version", "0"))
    if version > VERSION:
        raise SchemaProblem(
            f"{where} was written by a newer btexec (record schema {version}; this one knows "
            f"up to {VERSION}); upgrade btexec or pass another --db"
        )
    start = version
    while version < VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise SchemaProblem(
                f"{where} is at record schema {version} and this btexec has no migration "
                "from it; pass another --db"
            )
        step(conn)
        version += 1
    conn.execute("UPDATE btexec.meta SET value = %s WHERE key = 'schema_version'", [str(VERSION)])
    missing = TABLES - tables if start == VERSION else set()
    if missing:
        raise SchemaProblem(
            f"{where} is a damaged btexec record (missing tables: {', '.join(sorted(missing))}); "
            "restore it from a backup or pass another --db"
        )
    return start
