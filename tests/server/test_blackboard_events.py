"""Blackboard writes through the one event seam (issue 11): every write is a numbered
event, recorded with the others, and a replay of events 1..N equals the operation as the
executive held it just after event N (node states and blackboard), on both stores."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from btexec.server.budget import BudgetLimits
from btexec.server.events import EventLog, is_write, to_proto
from btexec.server.operations import Operation, OperationManager
from btexec.server.replay import replay
from btexec.server.store.base import Store
from btexec.server.store.memory import MemoryStore
from btexec.server.store.sqlite import SqliteStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2

from tests.server.scripted import (
    ScriptedSkills,
    data_cel,
    data_proto,
    loop,
    remove,
    resolve,
    retry,
    seq,
    task,
    tree,
)

SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
ACCEPTED = bt.NODE_STATE_ACCEPTED
View = tuple[dict[tuple[str, int], int], dict[str, any_pb2.Any], int]


def writes_everywhere() -> Any:
    """Task results, a Data value and CEL result, Loop and Retry counters, a removal."""
    return seq(
        task("echo", key="first", text="one", name="first"),
        data_proto("fixed", wrappers_pb2.StringValue(value="v")),
        loop(data_cel("doubled", "first.text + first.text"), max_times=3, key="turn", name="loop"),
        retry(task("fail_n_times", key="tried", n=1, tag="r"), max_tries=3, key="tries"),
        remove("fixed"),
        task("echo", key="last", text="two", name="last"),
    )


def watch_views(operation: Operation) -> dict[int, View]:
    """The operation as held just after each event (a node's or the operation's state,
    and a value, are set before their event is emitted)."""
    views: dict[int, View] = {}
    log = operation.log

    def view() -> None:
        states = {
            (node.tree_id, node.node_id): node.state
            for node in operation.compiled.nodes()
            if node.state
        }
        views[log.last_sequence] = (states, operation.blackboard.snapshot(), operation.state)

    def wrap(method: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            result = method(*args, **kwargs)
            view()
            return result

        return wrapped

    log.emit = wrap(EventLog.emit.__get__(log))  # type: ignore[method-assign]
    log.emit_write = wrap(EventLog.emit_write.__get__(log))  # type: ignore[method-assign]
    return views


def make_store(kind: str, path: Path) -> Store:
    return MemoryStore() if kind == "memory" else SqliteStore(path / "record.db")


@pytest.mark.parametrize("kind", ["memory", "sqlite"])
async def test_every_write_is_an_event_and_a_replay_equals_what_was_held(
    kind: str, tmp_path: Path
) -> None:
    store = make_store(kind, tmp_path)
    manager = OperationManager(ScriptedSkills(), resolve, store)  # type: ignore[arg-type]
    operation = manager.create(tree(writes_everywhere()))
    views = watch_views(operation)
    manager.start(operation.id)
    await operation.done.wait()
    await manager.writer.drain()
    assert operation.state == SUCCEEDED
    last = operation.log.last_sequence
    recorded = store.events(operation.id)
    assert [e.sequence for e in recorded] == list(range(1, last + 1))  # no gap: one sequence
    writes = [e for e in recorded if is_write(e)]
    keys = [e.key for e in writes]
    # Every kind of write: a Task result, Data (proto and CEL), Loop and Retry counters,
    # a failed try's counter, the removal.
    assert keys[:2] == ["first", "fixed"]
    assert keys.count("turn") >= 3 and keys.count("doubled") == 3
    assert keys.count("tries") >= 2 and "tried" in keys and keys[-1] == "last"
    removal = next(e for e in writes if e.key == "fixed" and e.value is None)
    assert removal.node_name == "" and removal.new_state == 0 and removal.operation_state == 0
    assert all(e.new_state == 0 and e.operation_state == 0 for e in writes)

    for n in sorted(views):  # every N, the end included
        held_states, held_values, held_state = views[n]
        replayed = replay(recorded, n)
        assert replayed.sequence == n
        # A node without an event yet is as the execution started it: ACCEPTED.
        held_states = {
            k: v for k, v in held_states.items() if v != ACCEPTED or k in replayed.node_states
        }
        assert replayed.node_states == held_states, n
        assert replayed.values == held_values, n
        assert replayed.operation_state == held_state, n
    assert replay(recorded).values == store.blackboard(operation.id)  # the final blackboard
    await manager.close()
    store.close()


async def test_a_rerun_starts_with_an_empty_blackboard_in_the_replay(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "record.db")
    manager = OperationManager(ScriptedSkills(), resolve, store)  # type: ignore[arg-type]
    operation = manager.create(tree(seq(task("echo", key="a", text="x"))))
    manager.start(operation.id)
    await operation.done.wait()
    assert operation.task is not None
    ended = asyncio.get_running_loop().create_future()
    # After the task's own done callback (registered first) has run: a rerun before it
    # would race with it (it would end the rerun CANCELED).
    operation.task.add_done_callback(lambda _: ended.set_result(None))
    await ended
    end_of_first = operation.log.last_sequence
    operation.blackboard.set_any("by_client", _string("c"))  # as UpdateValue does
    manager.start(operation.id, rerun=True)
    await operation.done.wait()
    await manager.writer.drain()
    recorded = store.events(operation.id)
    client = recorded[end_of_first]  # the write after the end, before the rerun
    assert (client.key, client.execution, client.node_name) == ("by_client", 1, "")
    assert set(replay(recorded, end_of_first + 1).values) == {"a", "by_client"}
    rerun_start = recorded[end_of_first + 1]
    assert rerun_start.execution == 2 and rerun_start.operation_state
    at_start = replay(recorded, rerun_start.sequence)
    assert at_start.values == {} and at_start.node_states == {}
    assert set(replay(recorded).values) == {"a"}
    await manager.close()
    store.close()


def test_the_wire_form_of_a_write_round_trips() -> None:
    from btexec.server.events import EventRecord, from_proto

    packed = _string("hello")
    base = ("operations/x", 4, 1, "", 3, "n", 0, 0, 0, "", 1_000, 0)
    for record in (
        EventRecord(*base, "k", packed.type_url, packed.value),
        EventRecord(*base, "gone", "", None),
    ):
        event = to_proto(record)
        assert event.HasField("blackboard") and event.blackboard.key == record.key
        assert event.blackboard.deleted == (record.value is None)
        assert from_proto(event) == record
    counter = to_proto(EventRecord(*base, "turn", "", 7))
    unpacked = wrappers_pb2.Int64Value()
    assert counter.blackboard.value.Unpack(unpacked) and unpacked.value == 7
    assert not to_proto(EventRecord(*base)).HasField("blackboard")


def _string(text: str) -> any_pb2.Any:
    packed = any_pb2.Any()
    packed.Pack(wrappers_pb2.StringValue(value=text))
    return packed


async def test_large_values_count_toward_the_record_budget() -> None:
    """A hundred 10 KB writes are ~1 MB of record: past a 200 KB budget, whatever their
    count of events (~400, ~26 KB at the fixed share alone)."""
    limits = BudgetLimits(max_record_bytes=200_000, max_events_per_second=0)
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore(), budget=limits)  # type: ignore[arg-type]
    big = wrappers_pb2.StringValue(value="x" * 10_000)
    operation = manager.create(tree(loop(data_proto("big", big), max_times=100)))
    manager.start(operation.id)
    await operation.done.wait()
    assert operation.state == ex.OPERATION_STATE_FAILED
    assert operation.failure is not None
    assert "--max-record-bytes-per-operation" in operation.failure.message
    await manager.close()


def test_btexec_events_json_shows_a_value_of_an_unknown_type_as_base64() -> None:
    import json

    from btexec.client.cli.events import event_json
    from btexec.server.events import EventRecord

    base = ("operations/x", 4, 1, "", 3, "n", 0, 0, 0, "", 1_000, 0)
    unknown = to_proto(EventRecord(*base, "k", "type.googleapis.com/no.Such", b"\x08\x01"))
    item = json.loads(event_json(unknown))
    assert item["blackboard"] == {
        "key": "k",
        "value": {"@type": "type.googleapis.com/no.Such", "base64": "CAE="},
    }
    known = json.loads(event_json(to_proto(EventRecord(*base, "s", *_packed("hi")))))
    assert known["blackboard"]["value"]["value"] == "hi"


def _packed(text: str) -> tuple[str, bytes]:
    value = _string(text)
    return value.type_url, value.value


async def test_large_written_values_are_held_in_memory_within_a_byte_bound(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The event log and the memory store keep a bounded history by count, and by the
    bytes of written values too: a few events can be large."""
    from btexec.server import events as events_module
    from btexec.server.store import memory

    monkeypatch.setattr(events_module, "VALUE_BYTES_KEPT", 3_000)
    monkeypatch.setattr(memory, "MAX_VALUE_BYTES_PER_OPERATION", 5_000)
    store = MemoryStore()

    class Recorder:
        def on_events(self, batch: list[Any]) -> None:
            store.append_events(batch)
            log.committed(batch[-1].sequence)

        def on_close(self) -> None:
            pass

    async def history(after: int) -> list[Any]:
        return store.events("x", after)

    log = EventLog("operations/x", Recorder(), history)
    log.reopen(1)
    value = _string("v" * 1_000)
    for _ in range(20):  # 20 KB of values in 20 events, far below the count bounds
        log.emit_write("big", value.type_url, value.value, 1_000)
        log._flush()
    assert log.value_bytes <= 3_000 + 1_010 and len(log.records) <= 4
    assert log.value_bytes == sum(len(r.value) for r in log.records if r.value)
    kept = store.events("x")
    # The longest tail of whole values within the store's 5,000 bytes, ending at the last.
    assert len(kept) == 5_000 // len(value.value)
    assert [r.sequence for r in kept] == list(range(21 - len(kept), 21))
