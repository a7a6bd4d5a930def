"""Per-execution budgets (budget.py): events, event rate, record bytes, blackboard bytes,
and the bounded in-memory history of the memory store."""

from __future__ import annotations

import asyncio
import time

import pytest
from btexec.server import budget as budget_module
from btexec.server import events as events_module
from btexec.server.blackboard import Blackboard, BlackboardFull
from btexec.server.budget import BudgetLimits, EventBudget, parse_size, size_text
from btexec.server.events import EventRecord
from btexec.server.operations import OperationManager
from btexec.server.services.messages import record_message
from btexec.server.store import memory
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2
from google.rpc import code_pb2

from .scripted import ScriptedSkills, data_proto, loop, resolve, seq, tree

R = bt.FailureReason
NO_LIMITS = BudgetLimits(0, 0, 0, 0)


def _budget(limits: BudgetLimits) -> tuple[EventBudget, list[str]]:
    reasons: list[str] = []
    return EventBudget(limits, reasons.append), reasons


def test_past_the_event_total_the_budget_runs_out_once_naming_the_flag() -> None:
    events, reasons = _budget(BudgetLimits(max_events=100, max_events_per_second=0))
    for _ in range(100):
        events.charge("")
    assert reasons == []
    for _ in range(5):
        events.charge("")
    assert reasons == [
        "the operation exceeded its budget of 100 events per execution (--max-events-per-operation)"
    ]


def test_more_events_than_a_window_allows_run_the_rate_budget_out() -> None:
    events, reasons = _budget(BudgetLimits(max_events=0, max_events_per_second=10))
    for _ in range(10 * budget_module.RATE_WINDOW_SECONDS + 1):
        events.charge("")
    assert len(reasons) == 1
    assert "budget of 10 events per second" in reasons[0]
    assert "--max-events-per-second" in reasons[0]


def test_one_whole_pass_of_a_large_tree_fits_a_window_and_a_second_pass_does_not() -> None:
    """A 1,000-node tree of instant nodes emits its events at once: not a flood. Going round
    again at once (a Loop without end) is."""
    reasons: list[str] = []
    nodes = 1_000
    events = EventBudget(
        BudgetLimits(max_events=0, max_events_per_second=10), reasons.append, nodes
    )
    for _ in range(budget_module.EVENTS_PER_NODE * nodes):
        events.charge("")
    assert reasons == []
    for _ in range(budget_module.EVENTS_PER_NODE * nodes):
        events.charge("")
    assert len(reasons) == 1 and "--max-events-per-second" in reasons[0]


def test_a_rate_under_the_budget_never_runs_it_out(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [1000.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    events, reasons = _budget(BudgetLimits(max_events=0, max_events_per_second=10))
    window = budget_module.RATE_WINDOW_SECONDS
    for _ in range(50):  # 50 windows, each window's worth of events spread over a bit more
        for _ in range(10 * window):
            events.charge("")
        clock[0] += window + 0.5
    assert reasons == [] and events.events == 500 * window


def test_record_bytes_count_each_event_and_its_message() -> None:
    events, reasons = _budget(BudgetLimits(max_events=0, max_record_bytes=1000))
    events.charge("x" * 900)
    assert reasons == [] and events.record_bytes == budget_module.EVENT_RECORD_BYTES + 900
    events.charge("y" * 100)
    assert reasons == [
        "the operation exceeded its budget of 1,000 bytes of record per execution "
        "(--max-record-bytes-per-operation)"
    ]


def test_sizes_parse_and_print_in_binary_units() -> None:
    assert parse_size("4GiB") == 4 * 1024**3 and parse_size("64M") == 64 * 1024**2
    assert parse_size("1000") == 1000 and parse_size("2 kb") == 2048
    assert size_text(4 * 1024**3) == "4 GiB" and size_text(1500) == "1,500 bytes"
    for bad in ("12X", "-1", "M", "1.5G"):
        with pytest.raises(ValueError, match=r"is not a size|negative"):
            parse_size(bad)


def _packed(size: int) -> any_pb2.Any:
    packed = any_pb2.Any()
    packed.Pack(wrappers_pb2.BytesValue(value=b"x" * size))
    return packed


def test_the_blackboard_counts_its_bytes_through_overwrite_remove_and_clear() -> None:
    board = Blackboard(resolve, max_bytes=10_000)
    board.set_any("a", _packed(1000))
    one = board.bytes
    assert 1000 < one < 1100
    board.set_any("a", _packed(1000))  # an overwrite replaces, it does not add
    board.set_counter("n", 5)
    assert board.bytes == one + len("n") + 16
    board.remove("a")
    assert board.bytes == len("n") + 16
    board.clear()
    assert board.bytes == 0


def test_check_room_refuses_a_write_past_the_budget_and_writes_nothing() -> None:
    full: list[str] = []
    board = Blackboard(resolve, max_bytes=3000, on_full=full.append)
    board.set_any("a", _packed(2000))
    board.check_room("a", _packed(2500))  # replaces a: fits
    with pytest.raises(BlackboardFull, match=r"past its budget of 3,000 bytes .*max-blackboard"):
        board.check_room("b", _packed(1500))
    assert "b" not in board and full == []


async def _run(manager: OperationManager, root: bt.Node) -> ex.OperationState.ValueType:
    operation = manager.create(tree(root))
    manager.start(operation.id)
    await operation.done.wait()
    await operation.log.wait_committed(operation.log.last_sequence)
    return operation.state  # type: ignore[return-value]


async def test_a_never_ending_loop_fails_resource_exhausted_with_status_resource_exhausted() -> (
    None
):
    limits = BudgetLimits(max_events=0, max_events_per_second=100)
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore(), budget=limits)  # type: ignore[arg-type]
    try:
        operation = manager.create(tree(loop(data_proto("x", wrappers_pb2.Int64Value(value=1)))))
        manager.start(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        assert operation.state == ex.OPERATION_STATE_FAILED
        assert operation.failure is not None
        assert operation.failure.reason == R.FAILURE_REASON_RESOURCE_EXHAUSTED
        assert "--max-events-per-second" in operation.failure.message
        last = operation.log.records[-1]
        assert last.operation_state == ex.OPERATION_STATE_FAILED
        assert last.failure_reason == R.FAILURE_REASON_RESOURCE_EXHAUSTED
        # Stopped promptly: the window's events, then the next node boundary awaits
        # (ExecutionContext.yield_soon); before, up to 5 ms more of Data nodes ran (~5,000
        # events on this machine, more on a faster one).
        assert operation.log.last_sequence < 1000 + 500
        error = record_message(operation.record()).error
        assert error.code == code_pb2.RESOURCE_EXHAUSTED
        assert "RESOURCE_EXHAUSTED" in error.message and "events per second" in error.message
        # A rerun starts with a fresh budget (and is stopped again).
        manager.start(operation.id, rerun=True)
        await operation.done.wait()
        assert operation.failure is not None
        assert operation.failure.reason == R.FAILURE_REASON_RESOURCE_EXHAUSTED
    finally:
        await manager.close()


async def test_a_tree_writing_past_the_blackboard_budget_fails_the_operation() -> None:
    limits = BudgetLimits(max_blackboard_bytes=4096)
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore(), budget=limits)  # type: ignore[arg-type]
    big = wrappers_pb2.BytesValue(value=b"x" * 3000)
    try:
        root = seq(data_proto("a", big), data_proto("b", big), data_proto("c", big))
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await operation.done.wait()
        assert operation.state == ex.OPERATION_STATE_FAILED
        assert operation.failure is not None
        assert operation.failure.reason == R.FAILURE_REASON_RESOURCE_EXHAUSTED
        assert "budget of 4 KiB of blackboard values" in operation.failure.message
        # The write past the budget is kept; the run stops at its next await (budget.py).
        assert operation.blackboard.bytes < 4096 + 2 * 3100
    finally:
        await manager.close()


async def test_without_limits_the_same_trees_run_as_before() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore(), budget=NO_LIMITS)  # type: ignore[arg-type]
    big = wrappers_pb2.BytesValue(value=b"x" * 3000)
    try:
        root = seq(data_proto("a", big), data_proto("b", big), data_proto("c", big))
        assert await _run(manager, root) == ex.OPERATION_STATE_SUCCEEDED
    finally:
        await manager.close()


def _event(sequence: int) -> EventRecord:
    return EventRecord("operations/x", sequence, 1, "t", 1, "n", 1, 2, 0, "", 0)


def test_the_memory_store_keeps_a_bounded_tail_of_each_operations_events(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert memory.MAX_EVENTS_PER_OPERATION == 100_000
    monkeypatch.setattr(memory, "MAX_EVENTS_PER_OPERATION", 50)
    store = MemoryStore()
    for start in range(1, 1001, 100):
        store.append_events([_event(s) for s in range(start, start + 100)])
    kept = store.events("x")
    assert [e.sequence for e in kept] == list(range(951, 1001))
    assert [e.sequence for e in store.events("x", 990)] == list(range(991, 1001))
    assert [e.sequence for e in store.events("x", 10)] == list(range(951, 1001))
    assert store.events("x", 1000) == []


async def test_a_watcher_from_the_start_gets_what_the_bounded_memory_store_kept(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Fewer events kept in the store than the log dropped: the watcher skips the gap (once)
    instead of asking the store again and again."""
    monkeypatch.setattr(events_module, "KEEP_IN_MEMORY", 20)
    monkeypatch.setattr(memory, "MAX_EVENTS_PER_OPERATION", 15)
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())  # type: ignore[arg-type]
    try:
        root = loop(data_proto("x", wrappers_pb2.Int64Value(value=1)), max_times=200)
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        async with asyncio.timeout(5):
            seen = [record.sequence async for record in operation.log.follow(0)]
        last = operation.log.last_sequence
        assert last > 600 and seen[-1] == last
        assert seen[0] > 1 and seen == list(range(seen[0], last + 1))  # a gap, then all
    finally:
        await manager.close()
