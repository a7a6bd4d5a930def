"""After a crash, an interrupted execution's blackboard is the one its write events say
(every write is an event): not an older saved copy, and not another execution's."""

from __future__ import annotations

import pickle

from btexec.server.events import EventRecord
from btexec.server.replay import replay
from btexec.server.store.event_batches import OLD_WIDTH, decode_events, encode_events
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2

from tests.store.conftest import Backend, record

NAME = "operations/op"


def _text(value: str) -> any_pb2.Any:
    packed = any_pb2.Any()
    packed.Pack(wrappers_pb2.StringValue(value=value))
    return packed


def _state(sequence: int, execution: int, state: int) -> EventRecord:
    return EventRecord(NAME, sequence, execution, "", 0, "", 0, 0, 0, "", 1, state)


def _write(sequence: int, execution: int, key: str, value: any_pb2.Any | None) -> EventRecord:
    if value is None:
        return EventRecord(NAME, sequence, execution, "", 2, "n", 0, 0, 0, "", 1, 0, key, "", None)
    return EventRecord(
        NAME, sequence, execution, "", 2, "n", 0, 0, 0, "", 1, 0, key, value.type_url, value.value
    )


def test_an_interrupted_execution_gets_the_blackboard_of_its_events(durable: Backend) -> None:
    store = durable.open()
    running = ex.OPERATION_STATE_RUNNING
    store.save_operation(record("op", running, execution=2))
    events = [
        _state(1, 1, running),
        _write(2, 1, "first", _text("from execution 1")),
        _state(3, 1, ex.OPERATION_STATE_SUCCEEDED),
        _state(4, 2, running),  # the rerun: starts with an empty blackboard
        _write(5, 2, "a", _text("one")),
        _counter(6, 2),
        _write(7, 2, "b", _text("two")),
        _write(8, 2, "a", None),
        _write(9, 2, "b", _text("three")),
    ]
    store.append_events(events)
    store.save_blackboard("op", 2, {"stale": _text("an older copy")})
    store.close()

    store = durable.open()  # the executive restarts on the record
    try:
        assert store.recover_interrupted() == ["op"]
        held = store.blackboard("op")
        assert held == replay(store.events("op")).values
        counter = wrappers_pb2.Int64Value()
        assert set(held) == {"b", "turn"} and held["turn"].Unpack(counter) and counter.value == 4
        assert held["b"] == _text("three")
    finally:
        store.close()


def _counter(sequence: int, execution: int) -> EventRecord:
    """A Loop counter's write: an int, stored as such."""
    return EventRecord(NAME, sequence, execution, "", 3, "loop", 0, 0, 0, "", 1, 0, "turn", "", 4)


def test_batches_stored_before_write_events_read_back() -> None:
    event = _state(1, 1, ex.OPERATION_STATE_RUNNING)
    old = pickle.dumps(list(event)[:OLD_WIDTH], 5)  # a row written before this version
    assert decode_events(NAME, old, 1) == [event]
    write = _write(2, 1, "k", _text("v"))
    assert decode_events(NAME, encode_events([event, write]), 2) == [event, write]
