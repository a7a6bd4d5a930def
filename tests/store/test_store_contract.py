"""The store contract on every backend: SQLite, PostgreSQL (a real server) and memory.

What a store keeps, refuses, recovers and prunes, as the executive relies on it. Tests of
one backend's own checks are in test_sqlite_store.py and test_postgres_store.py.
"""

from __future__ import annotations

import threading

import pytest
from btexec.server.store.base import BlackboardSave, Store
from btexec.server.store.errors import StoreError
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2

from .conftest import FAILED, RUNNING, SUCCEEDED, Backend, events, record

SUSPENDED = ex.OPERATION_STATE_SUSPENDED
CANCELING = ex.OPERATION_STATE_CANCELING
ACCEPTED = ex.OPERATION_STATE_ACCEPTED


def packed(value: int) -> any_pb2.Any:
    out = any_pb2.Any()
    out.Pack(wrappers_pb2.Int64Value(value=value))
    return out


def test_operation_events_and_blackboard_round_trip(backend: Backend) -> None:
    store = backend.open()
    failure = ex.NodeFailure(
        tree_id="sub",
        node_id=4,
        node_name="grip",
        failure_reason=bt.FAILURE_REASON_SKILL_ERROR,
        failure_message="no",
    )
    store.save_operation(record("a", RUNNING, 10.0, start_time=11.0))
    final = record("a", FAILED, 10.0, start_time=11.0, end_time=12.5, failure=failure)
    final.blackboard_keys = ["y"]
    final.last_sequence = 9
    store.save_operation(final)
    first, second = events("a", 1, 4), events("a", 5, 5)
    store.append_events(first)
    store.append_events(second)
    store.save_blackboard("a", 1, {"x": packed(1), "y": packed(2)})
    store.save_blackboard("a", 2, {"y": packed(3)})  # replaces, not merges
    store.close()

    reopened = backend.open()
    try:
        got = reopened.get_operation("a")
        assert got == final and final == got  # every field, the tree too
        assert got is not None
        assert got.state == FAILED
        assert (got.create_time, got.start_time, got.end_time) == (10.0, 11.0, 12.5)
        assert got.failure == failure
        assert got.tree == record("a").tree
        assert got.last_sequence == 9
        assert reopened.events("a") == first + second
        assert reopened.events("a", 3) == (first + second)[3:]
        assert reopened.events("a", 5) == second[1:]
        assert reopened.events("a", 9) == []
        assert reopened.blackboard("a") == {"y": packed(3)}
        assert reopened.get_operation("missing") is None
        assert reopened.events("missing") == []
    finally:
        reopened.close()


def test_every_backend_has_every_member_of_the_store_protocol(backend: Backend) -> None:
    """The executive calls these without probing (no getattr): a backend lacking one would
    fail only when that path runs (a restart, a retention pass, a fleet announcement)."""
    store = backend.open()
    declared = [name for name in vars(Store) if not name.startswith("_")]
    assert {"prune", "recover_interrupted", "announce", "group_commit"} <= set(declared)
    assert [name for name in declared if not hasattr(store, name)] == []
    assert isinstance(store.group_commit, bool)


def test_a_batch_of_several_operations_is_split(backend: Backend) -> None:
    store = backend.open()
    mixed = events("a", 1, 2) + events("b", 1, 3) + events("a", 3, 1)
    store.append_events(mixed)
    assert [e.sequence for e in store.events("a")] == [1, 2, 3]
    assert [e.sequence for e in store.events("b")] == [1, 2, 3]


def test_events_must_continue_the_sequence(durable: Backend) -> None:
    store = durable.open()
    store.append_events(events("a", 1, 3))
    with pytest.raises(StoreError, match=r"events 2\.\.4 of operations/a: the record already"):
        store.append_events(events("a", 2, 3))
    with pytest.raises(StoreError, match="not contiguous"):
        store.append_events(events("a", 4, 1) + events("a", 6, 1))
    store.append_events(events("a", 4, 2))  # the refusals committed nothing
    assert [e.sequence for e in store.events("a")] == [1, 2, 3, 4, 5]
    # After a failed batch nothing later is recorded: no gap, and nothing a watcher
    # could be shown that the record lacks.
    with pytest.raises(StoreError, match=r"the record lacks events 6\.\.7 \(an earlier write"):
        store.append_events(events("a", 8, 2))
    with pytest.raises(StoreError, match=r"the record lacks events 1\.\.2"):
        store.append_events(events("b", 3, 1))


def test_list_filters_by_state_and_pages_in_creation_order(backend: Backend) -> None:
    store = backend.open()
    for index, state in enumerate([SUCCEEDED, FAILED, SUCCEEDED, RUNNING]):
        store.save_operation(record(f"op{index}", state, 100.0 + index))
    store.save_operation(record("same-time-b", SUCCEEDED, 200.0))
    store.save_operation(record("same-time-a", SUCCEEDED, 200.0))
    ids = [r.operation_id for r in store.list_operations()]
    assert ids == ["op0", "op1", "op2", "op3", "same-time-a", "same-time-b"]
    assert [r.operation_id for r in store.list_operations([SUCCEEDED], limit=2)] == [
        "op0",
        "op2",
    ]
    assert [r.operation_id for r in store.list_operations([SUCCEEDED], after_id="op2")] == [
        "same-time-a",
        "same-time-b",
    ]
    assert [r.operation_id for r in store.list_operations(after_id="same-time-a")] == [
        "same-time-b"
    ]
    assert store.list_operations(after_id="nope") == []


def test_delete_removes_every_trace(backend: Backend) -> None:
    store = backend.open()
    store.save_operation(record("a", SUCCEEDED))
    store.append_events(events("a", 1, 3))
    store.save_blackboard("a", 1, {"x": packed(1)})
    store.delete_operation("a")
    assert store.get_operation("a") is None
    assert store.events("a") == []
    assert store.blackboard("a") == {}


def test_recovery_fails_what_was_running_with_a_contiguous_terminal_event(durable: Backend) -> None:
    store = durable.open()
    for ident, state in [("run", RUNNING), ("held", SUSPENDED), ("stopping", CANCELING)]:
        store.save_operation(record(ident, state, last_sequence=99))  # claims more than committed
        store.append_events(events(ident, 1, 4))
    done_events = events("done", 1, 1)
    done_events.append(done_events[-1]._replace(sequence=2, node_id=0, operation_state=SUCCEEDED))
    store.commit(done_events, record("done", SUCCEEDED, last_sequence=2))
    store.save_operation(record("waiting", ACCEPTED))
    # Killed between committing its terminal event and its final row: the event says.
    store.save_operation(record("ended", RUNNING))
    ended = events("ended", 1, 2)
    ended.append(ended[-1]._replace(sequence=3, node_id=0, operation_state=SUCCEEDED))
    store.append_events(ended)
    store.close()

    reopened = durable.open()
    try:
        assert sorted(reopened.recover_interrupted()) == ["ended", "held", "run", "stopping"]
        for ident in ("run", "held", "stopping"):
            got = reopened.get_operation(ident)
            assert got is not None and got.state == FAILED
            assert got.failure == ex.NodeFailure(
                failure_reason=bt.FAILURE_REASON_EXECUTIVE_RESTARTED,
                failure_message="executive restarted",
            )
            assert got.end_time is not None and got.last_sequence == 5
            stored = reopened.events(ident)
            assert [e.sequence for e in stored] == [1, 2, 3, 4, 5]
            last = stored[-1]
            assert (last.operation_state, last.failure_reason, last.failure_message) == (
                FAILED,
                bt.FAILURE_REASON_EXECUTIVE_RESTARTED,
                "executive restarted",
            )
            assert (last.node_id, last.execution) == (0, 1)
        settled = reopened.get_operation("ended")
        assert settled is not None and settled.state == SUCCEEDED and settled.failure is None
        assert settled.last_sequence == 3 and reopened.events("ended") == ended
        done = reopened.get_operation("done")
        waiting = reopened.get_operation("waiting")
        assert (
            done is not None and done.state == SUCCEEDED and reopened.events("done") == done_events
        )
        assert waiting is not None and waiting.state == ACCEPTED
        assert reopened.recover_interrupted() == []  # nothing left to recover
    finally:
        reopened.close()


def test_prune_by_count_keeps_the_newest_and_never_what_runs(backend: Backend) -> None:
    store = backend.open()
    for index in range(6):
        state = RUNNING if index == 0 else SUCCEEDED
        store.save_operation(record(f"op{index}", state, 100.0 + index))
        store.append_events(events(f"op{index}", 1, 3))
        store.save_blackboard(f"op{index}", 1, {"x": packed(index)})
    assert store.prune(keep_operations=2, protect={"op1"}) == ["op2", "op3"]
    assert [r.operation_id for r in store.list_operations()] == ["op0", "op1", "op4", "op5"]
    assert store.events("op2") == [] and store.blackboard("op3") == {}
    assert len(store.events("op4")) == 3
    assert store.prune() == []  # no limits, nothing goes
    assert store.prune(keep_operations=1, limit=1) == ["op1"]  # oldest first, a few at a time


def test_prune_by_age_uses_the_end_time(backend: Backend) -> None:
    store = backend.open()
    store.save_operation(record("old", SUCCEEDED, 100.0, end_time=200.0))
    store.save_operation(record("new", SUCCEEDED, 100.0, end_time=4e9))
    store.save_operation(record("running", RUNNING, 50.0))
    assert store.prune(keep_seconds=60.0) == ["old"]
    assert [r.operation_id for r in store.list_operations()] == ["running", "new"]


def test_a_pruned_operation_can_be_recorded_again(backend: Backend) -> None:
    """A rerun racing its own pruning: the next save re-creates the row, tree included."""
    store = backend.open()
    store.save_operation(record("a", SUCCEEDED, 1.0, end_time=2.0))
    store.append_events(events("a", 1, 3))
    assert store.prune(keep_seconds=1.0) == ["a"]
    store.save_operation(record("a", RUNNING, 1.0))
    store.append_events(events("a", 4, 2))
    got = store.get_operation("a")
    assert got is not None and got.tree.name == "a"
    assert [e.sequence for e in store.events("a")] == [4, 5]


def test_reads_from_other_threads_see_commits_while_the_writer_writes(backend: Backend) -> None:
    store = backend.open()
    store.save_operation(record("a"))
    errors: list[BaseException] = []
    seen: list[list[int]] = [[], [], []]
    done = threading.Event()

    def read(lengths: list[int]) -> None:
        try:
            while not done.is_set() or not lengths:
                got = store.events("a")
                assert [e.sequence for e in got] == list(range(1, len(got) + 1))
                lengths.append(len(got))
        except BaseException as error:
            errors.append(error)

    readers = [threading.Thread(target=read, args=(lengths,)) for lengths in seen]
    for thread in readers:
        thread.start()
    for batch in range(50):
        store.append_events(events("a", batch * 20 + 1, 20))
    done.set()
    for thread in readers:
        thread.join()
    assert errors == []
    for lengths in seen:  # each reader saw whole batches, never going back
        assert lengths == sorted(lengths) and all(n % 20 == 0 for n in lengths)
    assert len(store.events("a")) == 1000


def test_an_event_batch_and_the_row_of_its_state_commit_together(durable: Backend) -> None:
    """Store.commit is all or nothing: a refused batch leaves the row as it was too."""
    store = durable.open()
    store.save_operation(record("a", ACCEPTED, execution=0))
    started = events("a", 1, 1)
    started[0] = started[0]._replace(node_id=0, operation_state=RUNNING)
    store.commit(started, record("a", RUNNING, last_sequence=1))
    got = store.get_operation("a")
    assert got is not None and (got.state, got.last_sequence) == (RUNNING, 1)
    with pytest.raises(StoreError, match=r"lacks events 2\.\.2"):  # a gap: refused
        store.commit(events("a", 3, 1), record("a", SUCCEEDED, last_sequence=3))
    got = store.get_operation("a")
    assert got is not None and (got.state, got.last_sequence) == (RUNNING, 1)
    assert store.events("a") == started


def test_recovery_brings_finished_rows_and_their_events_into_line(durable: Backend) -> None:
    """A record written before rows went with their events: a finished row whose events end
    earlier gets its end appended; one whose terminal event is later takes that event's."""
    store = durable.open()
    store.save_operation(record("ahead", SUCCEEDED, last_sequence=20))  # its events end at 17
    store.append_events(events("ahead", 1, 17))
    failure = ex.NodeFailure(node_id=3, failure_reason=bt.FAILURE_REASON_SKILL_ERROR)
    store.save_operation(record("behind", FAILED, last_sequence=1, failure=failure))
    behind = events("behind", 1, 2)
    behind.append(behind[-1]._replace(sequence=3, node_id=0, operation_state=FAILED))
    store.append_events(behind)
    store.close()

    reopened = durable.open()
    try:
        assert reopened.recover_interrupted() == []
        ahead = reopened.get_operation("ahead")
        stored = reopened.events("ahead")
        assert ahead is not None and ahead.state == SUCCEEDED and ahead.last_sequence == 18
        assert [e.sequence for e in stored] == list(range(1, 19))
        assert stored[-1].operation_state == SUCCEEDED and stored[-1].node_id == 0
        got = reopened.get_operation("behind")
        assert got is not None and (got.state, got.last_sequence) == (FAILED, 3)
        assert got.failure == failure  # the row's (it names the node), not only the event's
        assert reopened.events("behind") == behind
    finally:
        reopened.close()


def test_a_second_store_on_the_same_record_is_refused(durable: Backend) -> None:
    """One executive per record (SQLite: per file; PostgreSQL: per cell), and the lock goes
    with the store that held it."""
    store = durable.open()
    with pytest.raises(StoreError, match=r"is in use by another executive \(pid \d+"):
        durable.open()
    store.close()
    durable.open().close()


def test_audit_entries_are_kept_in_order_and_filtered(backend: Backend) -> None:
    from btexec.server.store.base import AuditRecord

    store = backend.open()
    entries = [
        AuditRecord(0, 100.0 + i, f"p{i % 2}", "operator", "StartOperation", f"o{i}", 0, "")
        for i in range(5)
    ]
    store.append_audit(entries)
    kept = store.audit_entries()
    assert [e.operation for e in kept] == ["o0", "o1", "o2", "o3", "o4"]
    assert [e.seq for e in kept] == sorted(e.seq for e in kept) and kept[0].seq > 0
    assert [e.operation for e in store.audit_entries(principal="p1")] == ["o1", "o3"]
    assert [e.operation for e in store.audit_entries(after_seq=kept[2].seq)] == ["o3", "o4"]
    assert [e.operation for e in store.audit_entries(since=103.0, limit=1)] == ["o3"]


def test_a_group_commits_created_rows_batches_rows_and_blackboards(backend: Backend) -> None:
    """Store.commit_group: a created row, the batch with its first state's row, another
    operation created and finished in the same group (its final tree differs), and
    blackboards (the later of one operation's wins) are all kept as if written apart."""
    store = backend.open()
    created_a, created_c = record("a", ACCEPTED, execution=0), record("c", ACCEPTED)
    started = events("a", 1, 2)
    started[0] = started[0]._replace(node_id=0, operation_state=RUNNING)
    running = record("a", RUNNING, tree=created_a.tree, last_sequence=2)
    final_tree = bt.BehaviorTree()
    final_tree.CopyFrom(created_c.tree)
    final_tree.name = "c, with its node states"
    finished = record("c", SUCCEEDED, tree=final_tree, last_sequence=1)
    ended = events("c", 1, 1)
    store.commit_group(
        [(started, running), (ended, finished)],
        [created_a, created_c],
        [BlackboardSave("a", 1, {"x": packed(1)}), BlackboardSave("a", 1, {"y": packed(2)})],
    )
    store.close()
    reopened = backend.open()
    try:
        got = reopened.get_operation("a")
        assert got is not None and (got.state, got.last_sequence) == (RUNNING, 2)
        assert got.tree == created_a.tree
        assert reopened.events("a") == started
        assert reopened.blackboard("a") == {"y": packed(2)}
        got = reopened.get_operation("c")
        assert got is not None and (got.state, got.last_sequence) == (SUCCEEDED, 1)
        assert got.tree == final_tree
        assert reopened.events("c") == ended
    finally:
        reopened.close()
