"""WatchOperationBatches: WatchOperation's events, several to a message.

Real executive and skill-server processes (module fixture in conftest.py).
"""

from __future__ import annotations

import grpc
import pytest
from btexec.v1 import executive_pb2 as ex

from .conftest import Cell
from .trees import Counter, seq, task, tree


def _finished(cell: Cell, tasks: int) -> str:
    ids = Counter()
    root = seq(ids, *[task(ids, "noop") for _ in range(tasks)])
    name = cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root))).name
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    assert cell.ops.WaitOperation(ex.WaitOperationRequest(name=name), timeout=30).done
    return name


def _batches(cell: Cell, name: str, after: int = 0) -> list[ex.NodeStateEventBatch]:
    request = ex.WatchOperationBatchesRequest(name=name, after_sequence=after)
    return list(cell.ops.WatchOperationBatches(request, timeout=30))


def test_batches_hold_exactly_the_events_watch_operation_sends(cell: Cell) -> None:
    ids = Counter()
    root = seq(ids, *[task(ids, "noop") for _ in range(8)])
    name = cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root))).name
    live = cell.ops.WatchOperationBatches(ex.WatchOperationBatchesRequest(name=name), timeout=30)
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    batches = list(live)  # watched while it ran
    assert batches and all(batch.events for batch in batches)
    events = [event for batch in batches for event in batch.events]
    one_by_one = list(cell.ops.WatchOperation(ex.WatchOperationRequest(name=name), timeout=30))
    assert events == one_by_one
    assert [e.sequence for e in events] == list(range(1, len(events) + 1))
    assert events[-1].operation_state == ex.OPERATION_STATE_SUCCEEDED


def test_what_was_committed_already_comes_in_one_message(cell: Cell) -> None:
    name = _finished(cell, 10)
    batches = _batches(cell, name)
    assert len(batches) == 1  # every event in one message (WatchOperation: one each)
    assert len(batches[0].events) == len(
        list(cell.ops.WatchOperation(ex.WatchOperationRequest(name=name), timeout=30))
    )


def test_batches_resume_after_a_sequence(cell: Cell) -> None:
    name = _finished(cell, 4)
    everything = [e for b in _batches(cell, name) for e in b.events]
    rest = [e for b in _batches(cell, name, after=5) for e in b.events]
    assert rest == everything[5:]


def test_bad_requests_get_one_clear_error(cell: Cell) -> None:
    with pytest.raises(grpc.RpcError) as empty:
        _batches(cell, "")
    assert empty.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "name" in (empty.value.details() or "")
    with pytest.raises(grpc.RpcError) as missing:
        _batches(cell, "operations/no-such-operation")
    assert missing.value.code() == grpc.StatusCode.NOT_FOUND
    assert "no-such-operation" in (missing.value.details() or "")
    name = _finished(cell, 1)  # the executive goes on serving
    assert _batches(cell, name)[-1].events[-1].operation_state == ex.OPERATION_STATE_SUCCEEDED
