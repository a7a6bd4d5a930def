"""SqliteStore on its own: what it keeps, what it refuses, how it recovers and prunes."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from btexec.server.events import EventRecord
from btexec.server.store import maintenance, schema
from btexec.server.store import sqlite as store_module
from btexec.server.store.base import BlackboardSave
from btexec.server.store.sqlite import FIELDS, SqliteStore, StoreError, decode_events
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2
from sqlite_utils import Database

from .conftest import RUNNING, SUCCEEDED, events, record

SUSPENDED = ex.OPERATION_STATE_SUSPENDED
CANCELING = ex.OPERATION_STATE_CANCELING
ACCEPTED = ex.OPERATION_STATE_ACCEPTED


def packed(value: int) -> any_pb2.Any:
    out = any_pb2.Any()
    out.Pack(wrappers_pb2.Int64Value(value=value))
    return out


def test_the_stored_layout_is_the_event_record() -> None:
    """The fast path stores EventRecord as is; a changed EventRecord must change FIELDS."""
    assert EventRecord._fields == FIELDS


def test_a_second_store_on_the_same_file_is_refused(store: SqliteStore, path: Path) -> None:
    with pytest.raises(StoreError, match=r"is in use by another executive \(pid \d+, lock "):
        SqliteStore(path)
    store.close()
    SqliteStore(path).close()  # the lock goes with the first store


def test_a_file_that_is_not_sqlite_is_refused_untouched(path: Path) -> None:
    path.parent.mkdir(parents=True)
    content = b"these are somebody's notes, not a database\n" * 50
    path.write_bytes(content)
    with pytest.raises(StoreError, match="is not a btexec record \\(not an SQLite database"):
        SqliteStore(path)
    assert path.read_bytes() == content


def test_a_foreign_sqlite_database_is_refused_untouched(path: Path) -> None:
    path.parent.mkdir(parents=True)
    foreign = sqlite3.connect(path)
    foreign.execute("CREATE TABLE customers (name TEXT)")
    foreign.execute("INSERT INTO customers VALUES ('ada')")
    foreign.commit()
    foreign.close()
    with pytest.raises(StoreError, match=r"not a btexec record \(application_id 0x0, tables: cust"):
        SqliteStore(path)
    check = sqlite3.connect(path)
    assert check.execute("SELECT name FROM customers").fetchall() == [("ada",)]
    assert check.execute("PRAGMA journal_mode").fetchone() == ("delete",)
    check.close()


def test_a_record_from_a_newer_btexec_is_refused(store: SqliteStore, path: Path) -> None:
    store.close()
    raw = sqlite3.connect(path)
    raw.execute("PRAGMA user_version = 99")
    raw.close()
    with pytest.raises(
        StoreError, match=rf"newer btexec \(record schema 99; this one knows up to {schema.VERSION}"
    ):
        SqliteStore(path)


def test_a_damaged_record_is_refused_and_says_so(store: SqliteStore, path: Path) -> None:
    for index in range(30):
        store.save_operation(record(f"op{index}", SUCCEEDED))
        store.append_events(events(f"op{index}", 1, 200))
    store.close()
    data = bytearray(path.read_bytes())
    page = 4096
    data[3 * page : 3 * page + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="is damaged"):
        SqliteStore(path)


def test_a_path_that_cannot_hold_a_record_is_refused(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="is a directory"):
        SqliteStore(tmp_path)
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    with pytest.raises(StoreError, match=r"cannot use .*notes.txt/record.db for the record: "):
        SqliteStore(tmp_path / "notes.txt" / "record.db")
    for empty in ("", ":memory:"):
        with pytest.raises(StoreError, match="is not a file for the record"):
            SqliteStore(empty)


def test_a_damaged_event_batch_is_an_error_not_garbage(store: SqliteStore) -> None:
    store.append_events(events("a", 1, 3))
    with pytest.raises(StoreError, match="events of operations/a are damaged"):
        decode_events("operations/a", store_module.encode_events(events("a", 1, 3)), 4)
    with pytest.raises(StoreError, match="unreadable"):
        decode_events("operations/a", b"\x00garbage", 3)
    store.db.execute("UPDATE event_batches SET data = ? WHERE operation_id = 'a'", [b"\xe9"])
    with pytest.raises(StoreError, match="events of operations/a are unreadable"):
        store.events("a")


def test_migrations_run_in_order_and_bump_the_version(
    store: SqliteStore, path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The path from an old file: pretend this file is at version 0 and two steps exist."""
    store.save_operation(record("a", SUCCEEDED))
    store.close()
    raw = sqlite3.connect(path)
    raw.execute("PRAGMA user_version = 0")
    raw.close()
    steps: list[int] = []

    def step(version: int) -> schema.Migration:
        def migrate(db: Database) -> None:
            steps.append(version)
            db.execute(f"CREATE TABLE migrated_{version} (x INTEGER)")

        return migrate

    monkeypatch.setattr(schema, "VERSION", 2)
    monkeypatch.setattr(schema, "MIGRATIONS", {0: step(0), 1: step(1)})
    migrated = SqliteStore(path)
    try:
        assert steps == [0, 1]
        assert migrated.db.execute("PRAGMA user_version").fetchone() == (2,)
        assert {"migrated_0", "migrated_1"} <= set(migrated.db.table_names())
        got = migrated.get_operation("a")
        assert got is not None and got.state == SUCCEEDED
    finally:
        migrated.close()


def test_a_failing_migration_leaves_the_file_as_it_was(
    store: SqliteStore, path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store.close()
    raw = sqlite3.connect(path)
    raw.execute("PRAGMA user_version = 0")
    raw.close()

    def broken(db: Database) -> None:
        db.execute("CREATE TABLE half_done (x INTEGER)")
        db.execute("SELECT no_such_function()")

    monkeypatch.setattr(schema, "MIGRATIONS", {0: broken})
    with pytest.raises(StoreError, match="no such function"):
        SqliteStore(path)
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA user_version").fetchone() == (0,)
    assert "half_done" not in {r[0] for r in raw.execute("SELECT name FROM sqlite_master")}
    raw.close()
    monkeypatch.setattr(schema, "MIGRATIONS", {})
    with pytest.raises(StoreError, match="at record schema 0 and this btexec has no migration"):
        SqliteStore(path)


def test_the_file_is_in_wal_mode_with_the_btexec_header(store: SqliteStore, path: Path) -> None:
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    assert raw.execute("PRAGMA application_id").fetchone() == (schema.APPLICATION_ID,)
    assert raw.execute("PRAGMA user_version").fetchone() == (schema.VERSION,)
    assert raw.execute("PRAGMA page_size").fetchone() == (schema.PAGE_BYTES,)
    raw.close()
    assert store.db.execute("PRAGMA synchronous").fetchone() == (1,)  # NORMAL
    # A WAL started over in place (maintenance.py's RESTART) is cut back to this.
    limit = store.db.execute("PRAGMA journal_size_limit").fetchone()
    assert limit == (maintenance.wal_size_limit(),)


def test_a_record_with_another_page_size_keeps_it_and_takes_writes(tmp_path: Path) -> None:
    """Only a new file gets PAGE_BYTES: one an older btexec made (4 KB pages) opens as it is."""
    path = tmp_path / "old.db"
    first = SqliteStore(path)
    first.close()
    raw = sqlite3.connect(path)
    raw.execute("PRAGMA journal_mode = DELETE")  # the page size changes only outside WAL
    raw.execute("PRAGMA page_size = 4096")
    raw.execute("VACUUM")
    raw.close()
    reopened = SqliteStore(path)
    written = events("a", 1, 2)
    reopened.commit_group([(written, None)], [record("a", ACCEPTED)])
    reopened.close()
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA page_size").fetchone() == (4096,)
    assert raw.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    raw.close()
    again = SqliteStore(path)
    assert again.events("a") == written and again.get_operation("a") is not None
    again.close()


def test_the_final_tree_goes_in_after_the_runs_last_events(store: SqliteStore, path: Path) -> None:
    """The tree with node states is written after the batch watchers wait for, never lost."""
    pristine = record("a").tree
    rendered = bt.BehaviorTree()
    rendered.CopyFrom(pristine)
    rendered.root.state = bt.NodeState.NODE_STATE_SUCCEEDED
    for ident in ("a", "b"):
        store.save_operation(record(ident, RUNNING, 1.0, tree=pristine))
        store.save_operation(record(ident, SUCCEEDED, 1.0, tree=rendered))
        got = store.get_operation(ident)
        assert got is not None and got.state == SUCCEEDED and got.tree == pristine
        store.append_events(events(ident, 1, 2))  # the run's last events
    store.save_blackboard("a", 1, {})  # the next write writes a's (so would the thread)
    got = store.get_operation("a")
    assert got is not None and got.tree == rendered
    store.close()  # and closing writes b's
    reopened = SqliteStore(path)
    try:
        got = reopened.get_operation("b")
        assert got is not None and got.tree == rendered
    finally:
        reopened.close()


def test_a_refused_group_keeps_none_of_it(store: SqliteStore) -> None:
    """A group is one transaction (group_commit): a batch with a gap in it leaves no
    created row, no other batch and no blackboard of the group behind."""
    assert store.group_commit
    with pytest.raises(StoreError, match=r"lacks events 1\.\.2"):
        store.commit_group(
            [(events("b", 1, 1), None), (events("d", 3, 1), None)],
            [record("d", ACCEPTED)],
            [BlackboardSave("b", 1, {"x": packed(1)})],
        )
    assert store.get_operation("d") is None
    assert store.events("b") == [] and store.events("d") == []
    assert store.blackboard("b") == {}


def test_a_groups_batches_are_rows_like_those_written_one_by_one(
    store: SqliteStore, path: Path
) -> None:
    """Several batches go in one INSERT (their data sliced from one blob): each row has the
    same values and column types as a batch inserted on its own."""
    store.append_events(events("solo", 1, 3))
    g1, g2, g1_more = events("g1", 1, 2), events("g2", 1, 4), events("g1", 3, 1)
    store.commit_group([(g1, None), (g2, None), (g1_more, None)])
    conn = sqlite3.connect(path)
    try:
        rows = conn.execute(
            "SELECT operation_id, first_sequence, last_sequence, count, format, typeof(data), "
            "typeof(operation_id), typeof(first_sequence) FROM event_batches "
            "ORDER BY operation_id, first_sequence"
        ).fetchall()
    finally:
        conn.close()
    assert rows == [
        ("g1", 1, 2, 2, schema.EVENTS_FORMAT, "blob", "text", "integer"),
        ("g1", 3, 3, 1, schema.EVENTS_FORMAT, "blob", "text", "integer"),
        ("g2", 1, 4, 4, schema.EVENTS_FORMAT, "blob", "text", "integer"),
        ("solo", 1, 3, 3, schema.EVENTS_FORMAT, "blob", "text", "integer"),
    ]
    assert store.events("g1") == g1 + g1_more
    assert store.events("g2") == g2
    assert store.events("g1", 2) == g1_more


def wide_tree(name: str, children: int) -> bt.BehaviorTree:
    nodes = [bt.Node(id=i + 2, name=f"child {i:05d}", fail=bt.FailNode()) for i in range(children)]
    return bt.BehaviorTree(
        name=name, root=bt.Node(id=1, name="root", sequence=bt.SequenceNode(children=nodes))
    )


def with_states(tree: bt.BehaviorTree) -> bt.BehaviorTree:
    """The run's final tree: a new object with node states (as the executive renders it)."""
    final = bt.BehaviorTree()
    final.CopyFrom(tree)
    final.root.state = bt.NodeState.NODE_STATE_SUCCEEDED
    return final


@pytest.mark.parametrize("children", [2, 4000], ids=["small", "large"])
def test_a_final_tree_reaches_the_record_with_a_later_write(
    store: SqliteStore, children: int
) -> None:
    """A run's final tree is written after its last events: in the transaction of the next
    write when it is small (store_module.LATE_TREES_INLINE), in its own when it is not."""
    started = record("f", RUNNING, tree=wide_tree("f", children), last_sequence=1)
    store.save_operation(started)
    store.append_events(events("f", 1, 1))
    final = record("f", SUCCEEDED, tree=with_states(started.tree), last_sequence=2)
    assert (len(final.tree.SerializeToString()) > store_module.LATE_TREES_INLINE) == (children > 2)
    store.commit(events("f", 2, 1), final)
    store.append_events(events("other", 1, 1))  # the next write takes it
    got = store.get_operation("f")
    assert got is not None and got.state == SUCCEEDED and got.tree == final.tree


def test_a_final_tree_taken_by_a_refused_write_is_written_by_the_next(
    store: SqliteStore,
) -> None:
    started = record("f", RUNNING, last_sequence=1)
    store.save_operation(started)
    store.append_events(events("f", 1, 1))
    final = record("f", SUCCEEDED, tree=with_states(started.tree), last_sequence=2)
    store.commit(events("f", 2, 1), final)
    with pytest.raises(StoreError, match="lacks events"):
        store.append_events(events("other", 5, 1))  # a gap: refused, rolled back
    store.append_events(events("other", 1, 1))
    got = store.get_operation("f")
    assert got is not None and got.tree == final.tree


def test_a_group_refused_by_sqlite_itself_keeps_none_of_it(store: SqliteStore, path: Path) -> None:
    """The group's one statement is one transaction: when SQLite refuses one of its writes
    (here a trigger refuses operation b's batches), the created row, the other batches and
    the blackboards of the group are not kept either; the store goes on writing."""
    conn = sqlite3.connect(path)
    conn.execute(
        "CREATE TRIGGER refuse_b BEFORE INSERT ON event_batches WHEN NEW.operation_id = 'b' "
        "BEGIN SELECT RAISE(ABORT, 'b is refused'); END"
    )
    conn.commit()
    conn.close()
    with pytest.raises(StoreError, match="b is refused"):
        store.commit_group(
            [(events("a", 1, 2), None), (events("b", 1, 1), None)],
            [record("c", ACCEPTED)],
            [BlackboardSave("a", 1, {"x": packed(1)})],
        )
    assert store.get_operation("c") is None
    assert store.events("a") == [] and store.blackboard("a") == {}
    kept = events("a", 1, 2)
    store.commit_group([(kept, None)], [record("c", ACCEPTED)])
    assert store.events("a") == kept and store.get_operation("c") is not None


def test_a_row_missing_under_an_update_is_written_whole(store: SqliteStore, path: Path) -> None:
    """A row the store would UPDATE (its tree unchanged) that is no longer in the file is
    written whole, tree included, instead of the update finding nothing."""
    started = record("m", RUNNING, last_sequence=0)
    store.save_operation(started)
    conn = sqlite3.connect(path)
    conn.execute("DELETE FROM operations WHERE id = 'm'")
    conn.commit()
    conn.close()
    store.commit(events("m", 1, 1), record("m", RUNNING, tree=started.tree, last_sequence=1))
    got = store.get_operation("m")
    assert got is not None and got.tree == started.tree and got.last_sequence == 1


def test_a_group_is_one_statement_new_operations_included(store: SqliteStore) -> None:
    """A group's writes go to SQLite as one statement (store/sqlite_group.py): a created row,
    a new operation's first batch (its sequence checked by the statement, with no query of
    its own), another one's batch with its row, and a blackboard."""
    store.save_operation(record("k", ACCEPTED))
    store.commit(events("k", 1, 1), record("k", RUNNING, last_sequence=1))
    statements: list[str] = []
    store.db.conn.set_trace_callback(statements.append)
    try:
        store.commit_group(
            [(events("n", 1, 2), record("n", RUNNING, last_sequence=2)), (events("k", 2, 1), None)],
            [record("n", ACCEPTED)],
            [BlackboardSave("k", 1, {"x": packed(1)})],
        )
    finally:
        store.db.conn.set_trace_callback(None)
    # (the callback is told the statement again for each trigger it fires)
    ran = {s for s in statements if not s.startswith("--")}
    assert len(ran) == 1 and ran.pop().startswith("INSERT INTO temp.group_writes VALUES")
    got = store.get_operation("n")
    assert got is not None and (got.state, got.last_sequence) == (RUNNING, 2)
    assert [e.sequence for e in store.events("n")] == [1, 2]
    assert [e.sequence for e in store.events("k")] == [1, 2]
    assert store.blackboard("k") == {"x": packed(1)}


def test_a_new_operations_first_batch_must_follow_the_record(
    store: SqliteStore, path: Path
) -> None:
    """The statement's own check refuses a first batch that does not follow what the file
    holds for an operation the store has not written since it opened (a gap, or events it
    has already); the long way then says which, and nothing of the group is kept."""
    with pytest.raises(StoreError, match=r"lacks events 1\.\.2"):
        store.commit_group([(events("g", 3, 1), None)], [record("g", ACCEPTED)])
    assert store.get_operation("g") is None and store.events("g") == []
    g = events("g", 1, 1)
    store.commit_group([(g, None)], [record("g", ACCEPTED)])
    store.close()
    reopened = SqliteStore(path)  # it knows no operation's last event: each is checked
    try:
        with pytest.raises(StoreError, match=r"already has them up to 1"):
            reopened.commit_group([(events("h", 1, 2), None), (events("g", 1, 1), None)])
        assert reopened.events("h") == [] and reopened.events("g") == g
        h = events("h", 1, 2)
        reopened.commit_group([(h, None), (events("g", 2, 1), None)])
        assert reopened.events("h") == h
        assert [e.sequence for e in reopened.events("g")] == [1, 2]
    finally:
        reopened.close()
