"""A record written before owners existed (schema 1) opens, shows creator "" and gets an audit;
and the audit's own bounds in both stores."""

from __future__ import annotations

import json
import sqlite3
import time
from collections import deque
from pathlib import Path

import pytest
from btexec.server.store import schema
from btexec.server.store import sqlite as sqlite_module
from btexec.server.store.base import AuditRecord
from btexec.server.store.memory import MemoryStore
from btexec.server.store.sqlite import SqliteStore
from btexec.v1 import executive_pb2 as ex

from tests.security.conftest import Kit, cli
from tests.support.processes import executive_argv, skill_server_argv, started
from tests.surfaces.cli_support import sleep_tree

# The layout of record schema 1 exactly as that btexec created it (sqlite_master of such a file).
SCHEMA_1 = """
CREATE TABLE "operations" (
   "id" TEXT PRIMARY KEY, "tree_name" TEXT, "tree" BLOB NOT NULL, "state" INTEGER NOT NULL,
   "create_time" REAL NOT NULL, "start_time" REAL, "end_time" REAL,
   "execution" INTEGER NOT NULL, "last_sequence" INTEGER NOT NULL, "failure_reason" INTEGER,
   "failure_message" TEXT, "failure" BLOB, "blackboard_keys" TEXT
) STRICT;
CREATE INDEX "operations_by_time" ON "operations" ("create_time", "id");
CREATE INDEX "operations_by_state" ON "operations" ("state");
CREATE TABLE "event_batches" (
   "operation_id" TEXT, "first_sequence" INTEGER, "last_sequence" INTEGER NOT NULL,
   "count" INTEGER NOT NULL, "format" INTEGER NOT NULL, "data" BLOB NOT NULL,
   PRIMARY KEY ("operation_id", "first_sequence")
) STRICT;
CREATE TABLE "blackboards" (
   "operation_id" TEXT, "execution" INTEGER NOT NULL, "key" TEXT, "type_url" TEXT NOT NULL,
   "value" BLOB NOT NULL, PRIMARY KEY ("operation_id", "key")
) STRICT;
"""


def write_schema_1(path: Path, ident: str) -> None:
    """A version-1 record holding one ACCEPTED operation (no events yet)."""
    conn = sqlite3.connect(path)
    conn.executescript(SCHEMA_1)
    tree = sleep_tree(0.01, name="from version 1")
    conn.execute(
        "INSERT INTO operations (id, tree_name, tree, state, create_time, execution, "
        "last_sequence, blackboard_keys) VALUES (?, ?, ?, ?, ?, 0, 0, '[]')",
        [ident, tree.name, tree.SerializeToString(), ex.OPERATION_STATE_ACCEPTED, time.time()],
    )
    conn.execute(f"PRAGMA application_id = {schema.APPLICATION_ID}")
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()


def test_a_record_from_before_owners_opens_with_creator_empty(kit: Kit, tmp_path: Path) -> None:
    db = tmp_path / "old.db"
    write_schema_1(db, "old1")
    tokens = ["--tokens", kit.path("tokens"), *kit.server_flags()]
    env = {"BTEXEC_CA_CERT": kit.path("ca.pem"), "BTEXEC_TOKEN": kit.tokens["admin"]}
    with started(skill_server_argv()) as skills:
        argv = executive_argv(skills.address, extra=["--no-world", "--db", str(db), *tokens])
        with started(argv) as server:
            listed = cli(["ops", "--json", "--address", server.address], env=env)
            assert listed.returncode == 0, listed.stderr
            rows = [json.loads(line) for line in listed.stdout.splitlines()]
            assert rows == [rows[0]] and rows[0]["operation"] == "operations/old1"
            assert rows[0]["creator"] == ""
            # An operation without an owner: only admin may control it.
            operator = {**env, "BTEXEC_TOKEN": kit.tokens["operator"]}
            cancel = ["cancel", "operations/old1", "--address", server.address]
            refused = cli(cancel, env=operator)
            assert refused.returncode == 3 and "no owner" in refused.stderr, refused.stderr
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA user_version").fetchone() == (schema.VERSION,)
    assert conn.execute("SELECT creator FROM operations").fetchall() == [("",)]
    audited = conn.execute("SELECT principal, rpc, code FROM audit").fetchall()
    conn.close()
    assert ("dev-operator", "/btexec.v1.ExecutiveService/CancelOperation", 7) in audited


def _entry(principal: str, when: float) -> AuditRecord:
    return AuditRecord(0, when, principal, "operator", "/btexec.v1.X/Y", "", 0, "")


def test_sqlite_audit_keeps_its_bound_and_drops_by_age(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sqlite_module, "AUDIT_KEEP", 50)
    monkeypatch.setattr(sqlite_module, "AUDIT_TRIM_EVERY", 10)
    store = SqliteStore(tmp_path / "record.db")
    try:
        now = time.time()
        for index in range(20):
            store.append_audit([_entry(f"p{index % 2}", now - 1000 + i) for i in range(10)])
        kept = store.audit_entries(limit=1000)
        assert len(kept) == 50 and kept[-1].seq == 200  # the newest 50
        assert {e.principal for e in store.audit_entries("p1", limit=1000)} == {"p1"}
        assert store.audit_entries(after_seq=195, limit=1000)[0].seq == 196
        store.prune_audit(994.5)  # entries older than that go: 6 of every batch of 10
        assert {e.time - now for e in store.audit_entries(limit=1000)} == {
            -1000 + i for i in range(6, 10)
        }
    finally:
        store.close()


def test_memory_audit_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    store = MemoryStore()
    monkeypatch.setattr(store, "_audit", deque(maxlen=5))
    store.append_audit([_entry("p", time.time()) for _ in range(12)])
    assert [e.seq for e in store.audit_entries(limit=100)] == [8, 9, 10, 11, 12]
