"""PostgresStore's own checks, on a real server: its schema and migrations, cells kept
apart in one database, what it refuses, and a lost connection (tests/support/postgres.py)."""

from __future__ import annotations

import psycopg
import pytest
from btexec.server.store import postgres_schema
from btexec.server.store.base import AuditRecord, TreeRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.postgres import PostgresStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2

from .conftest import FAILED, RUNNING, SUCCEEDED, events, record, tree


def sql(url: str, statement: str, *parameters: object) -> list[tuple[object, ...]]:
    with psycopg.connect(url, autocommit=True) as conn:
        cursor = conn.execute(statement.encode(), list(parameters))
        return list(cursor) if cursor.description else []


def test_a_record_from_a_newer_btexec_is_refused(postgres_url: str) -> None:
    PostgresStore(postgres_url, "cell-a").close()
    sql(postgres_url, "UPDATE btexec.meta SET value = '99' WHERE key = 'schema_version'")
    with pytest.raises(
        StoreError,
        match=rf"newer btexec \(record schema 99; this one knows up to {postgres_schema.VERSION}",
    ):
        PostgresStore(postgres_url, "cell-a")


def test_someone_elses_schema_called_btexec_is_refused_untouched(postgres_url: str) -> None:
    sql(postgres_url, "CREATE SCHEMA btexec")
    sql(postgres_url, "CREATE TABLE btexec.customers (name text)")
    sql(postgres_url, "INSERT INTO btexec.customers VALUES ('ada')")
    with pytest.raises(StoreError, match=r"not a btexec record \(tables: customers\)"):
        PostgresStore(postgres_url, "cell-a")
    assert sql(postgres_url, "SELECT name FROM btexec.customers") == [("ada",)]
    assert sql(postgres_url, "SELECT to_regclass('btexec.operations')") == [(None,)]


def test_migrations_run_in_order_and_a_failing_one_changes_nothing(
    postgres_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = PostgresStore(postgres_url, "cell-a")
    store.save_operation(record("a", SUCCEEDED))
    store.close()
    version = postgres_schema.VERSION

    def broken(conn: psycopg.Connection[tuple[object, ...]]) -> None:
        conn.execute("CREATE TABLE btexec.half_done (x integer)")
        conn.execute("SELECT no_such_function()")

    monkeypatch.setattr(postgres_schema, "VERSION", version + 1)
    monkeypatch.setattr(postgres_schema, "MIGRATIONS", {version: broken})
    with pytest.raises(StoreError, match="no_such_function"):
        PostgresStore(postgres_url, "cell-a")
    assert sql(postgres_url, "SELECT value FROM btexec.meta WHERE key = 'schema_version'") == [
        (str(version),)
    ]
    assert sql(postgres_url, "SELECT to_regclass('btexec.half_done')") == [(None,)]

    monkeypatch.setattr(postgres_schema, "MIGRATIONS", {})
    with pytest.raises(StoreError, match=rf"at record schema {version} and this btexec has no"):
        PostgresStore(postgres_url, "cell-a")

    steps: list[int] = []

    def step(number: int) -> postgres_schema.Migration:
        def migrate(conn: psycopg.Connection[tuple[object, ...]]) -> None:
            steps.append(number)
            conn.execute(f"CREATE TABLE btexec.migrated_{number} (x integer)")

        return migrate

    monkeypatch.setattr(postgres_schema, "VERSION", version + 2)
    monkeypatch.setattr(
        postgres_schema, "MIGRATIONS", {version: step(version), version + 1: step(version + 1)}
    )
    migrated = PostgresStore(postgres_url, "cell-a")
    try:
        assert steps == [version, version + 1] and migrated.migrated_from == version
        assert sql(postgres_url, "SELECT value FROM btexec.meta WHERE key = 'schema_version'") == [
            (str(version + 2),)
        ]
        got = migrated.get_operation("a")
        assert got is not None and got.state == SUCCEEDED
    finally:
        migrated.close()


def test_cells_in_one_database_see_and_touch_only_their_own_rows(postgres_url: str) -> None:
    a = PostgresStore(postgres_url, "cell-a")
    b = PostgresStore(postgres_url, "cell-b")
    try:
        for store, ident in ((a, "a-run"), (b, "b-run")):
            store.save_operation(record(ident, RUNNING, 1.0))
            store.append_events(events(ident, 1, 3))
        for store, ident in ((a, "a-done"), (b, "b-done")):
            store.save_operation(record(ident, SUCCEEDED, 2.0, end_time=3.0, last_sequence=2))
            store.append_events(events(ident, 1, 2))
            store.save_blackboard(ident, 1, {"x": any_pb2.Any(type_url="t", value=b"v")})
        assert [r.operation_id for r in a.list_operations()] == ["a-run", "a-done"]
        assert [r.operation_id for r in b.list_operations()] == ["b-run", "b-done"]
        assert a.get_operation("b-run") is None and a.events("b-run") == []
        assert a.list_operations(after_id="b-run") == []
        assert b.blackboard("a-done") == {} and a.blackboard("a-done") != {}
        b.delete_operation("a-done")  # another cell's: nothing happens to it
        assert a.get_operation("a-done") is not None and len(a.events("a-done")) == 2
        assert b.prune(keep_operations=1) == []  # b's newest is b-done; a-done is not b's

        # Restart recovery and pruning: this cell's rows only.
        assert a.recover_interrupted() == ["a-run"]
        got = b.get_operation("b-run")
        assert got is not None and got.state == RUNNING and len(b.events("b-run")) == 3
        assert a.prune(keep_seconds=1.0) == ["a-done"]
        assert b.get_operation("b-done") is not None

        # Audit and registered trees are the cell's too.
        a.append_audit([AuditRecord(0, 1.0, "ada", "operator", "StartOperation", "x", 0, "")])
        assert b.audit_entries() == [] and len(a.audit_entries()) == 1
        a.save_tree(TreeRecord("pick", tree("pick"), 5.0))
        assert [t.tree_id for t in a.trees()] == ["pick"] and b.trees() == []
        b.delete_tree("pick")
        assert [t.tree for t in a.trees()] == [tree("pick")]

        # Every row carries its cell.
        for table in ("operations", "event_batches", "blackboards", "audit", "trees"):
            cells = {str(row[0]) for row in sql(postgres_url, f"SELECT cell FROM btexec.{table}")}
            assert cells <= {"cell-a", "cell-b"} and cells, table

        # Operation ids are unique across the fleet: cell-b cannot write over cell-a's.
        with pytest.raises(StoreError, match="a-run belongs to another cell of the record"):
            b.save_operation(record("a-run", SUCCEEDED))
        kept = a.get_operation("a-run")
        assert kept is not None and kept.state == FAILED
    finally:
        a.close()
        b.close()


def test_bad_cells_and_unreachable_servers_are_refused_clearly(postgres_url: str) -> None:
    for bad in ("", "Cell-A", "-a", "a" * 64, "a b"):
        with pytest.raises(StoreError, match=r"--cell .*: a cell name is 1-63 lowercase"):
            PostgresStore(postgres_url, bad)
    with pytest.raises(StoreError) as unreachable:
        PostgresStore("postgresql://someone:s3cret@127.0.0.1:1/fleet", "cell-a")
    message = str(unreachable.value)
    assert message.startswith("cannot reach the record postgresql://127.0.0.1:1/fleet: ")
    assert "check --db" in message and "s3cret" not in message


def test_commits_are_synchronous_whatever_the_database_default(postgres_url: str) -> None:
    """Acknowledged means durable: a server or database set to synchronous_commit = off
    would acknowledge commits it could still lose."""
    database = postgres_url.rsplit("/", 1)[1]
    sql(postgres_url, f'ALTER DATABASE "{database}" SET synchronous_commit = off')
    store = PostgresStore(postgres_url, "cell-a")
    try:
        assert sql(postgres_url, "SHOW synchronous_commit") == [("off",)]
        writer = store._link.conn
        assert writer is not None
        assert writer.execute("SHOW synchronous_commit").fetchone() == ("on",)
        # A dead executive host's session (and its cell's lock) is dropped in seconds.
        assert writer.execute("SHOW tcp_keepalives_idle").fetchone() == ("10",)
        with store._reading() as reader:
            assert reader.execute("SHOW synchronous_commit").fetchone() == ("on",)
    finally:
        store.close()


def _kill_writer_session(url: str, store: PostgresStore) -> None:
    writer = store._link.conn
    assert writer is not None
    pid = writer.info.backend_pid
    assert sql(url, "SELECT pg_terminate_backend(%s)", pid) == [(True,)]


def test_a_lost_connection_is_reopened_with_the_cell_lock_and_nothing_doubled(
    postgres_url: str,
) -> None:
    store = PostgresStore(postgres_url, "cell-a")
    try:
        store.save_operation(record("a", RUNNING))
        store.append_events(events("a", 1, 3))
        _kill_writer_session(postgres_url, store)
        store.append_events(events("a", 4, 3))  # reconnects, retries, commits once
        store.commit(events("a", 7, 1), record("a", SUCCEEDED, last_sequence=7))
        assert [e.sequence for e in store.events("a")] == list(range(1, 8))
        got = store.get_operation("a")
        assert got is not None and got.state == SUCCEEDED and got.last_sequence == 7
        assert store._link.reconnections == 1
        with pytest.raises(StoreError, match="is in use by another executive"):
            PostgresStore(postgres_url, "cell-a")  # the lock was taken again
    finally:
        store.close()


def test_a_cell_taken_while_the_connection_was_lost_stops_this_writer(postgres_url: str) -> None:
    first = PostgresStore(postgres_url, "cell-a")
    try:
        first.save_operation(record("a", RUNNING))
        _kill_writer_session(postgres_url, first)
        second = PostgresStore(postgres_url, "cell-a")  # the lock went with the session
        try:
            with pytest.raises(StoreError, match=r"took the cell while this executive's conn"):
                first.append_events(events("a", 1, 2))
            with pytest.raises(StoreError, match="records nothing more"):
                first.save_operation(record("b", RUNNING))
            assert second.events("a") == [] and second.get_operation("b") is None
        finally:
            second.close()
    finally:
        first.close()


def test_the_operation_row_keeps_the_latest_tree(postgres_url: str) -> None:
    """The tree is written when it is a new object (the final one, with node states)."""
    store = PostgresStore(postgres_url, "cell-a")
    try:
        pristine = tree("a")
        rendered = bt.BehaviorTree()
        rendered.CopyFrom(pristine)
        rendered.root.state = bt.NodeState.NODE_STATE_SUCCEEDED
        store.save_operation(record("a", RUNNING, 1.0, tree=pristine))
        store.save_operation(record("a", RUNNING, 1.0, tree=pristine, last_sequence=3))
        got = store.get_operation("a")
        assert got is not None and got.tree == pristine and got.last_sequence == 3
        store.commit([], record("a", SUCCEEDED, 1.0, tree=rendered, end_time=2.0))
        got = store.get_operation("a")
        assert got is not None and got.tree == rendered and got.state == SUCCEEDED
        assert got.state == ex.OPERATION_STATE_SUCCEEDED
    finally:
        store.close()
