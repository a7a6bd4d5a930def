"""Committed before told (DESIGN §10), in process and fast: a store whose writes the test
holds back shows that no answer leaves before the write that holds it, and that a state's
row reaches the store in the same call as the batch with its state event."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Sequence
from typing import Any

import pytest
from btexec.server.events import EventRecord
from btexec.server.operations import Operation, OperationManager
from btexec.server.services.executive_service import ExecutiveService
from btexec.server.store.base import OperationRecord
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2

from tests.server.scripted import ScriptedSkills, resolve, seq, task, tree

ACCEPTED = ex.OPERATION_STATE_ACCEPTED
RUNNING = ex.OPERATION_STATE_RUNNING
CANCELING = ex.OPERATION_STATE_CANCELING
SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
CANCELED = ex.OPERATION_STATE_CANCELED
FAILED = ex.OPERATION_STATE_FAILED


class HeldStore(MemoryStore):
    """A memory store whose writer-thread calls wait while `gate` is closed; it notes every
    write (kind, events, row) in order."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gate.set()
        self.writes: list[tuple[str, list[EventRecord], OperationRecord | None]] = []
        self.failing = 0  # how many of the next event writes fail (an injected disk error)

    def _held(self) -> None:
        assert self.gate.wait(10), "the test never opened the gate"

    def _fail_if_asked(self) -> None:
        if self.failing:
            self.failing -= 1
            raise OSError("No space left on device (injected)")

    def save_operation(self, record: OperationRecord) -> None:
        self._held()
        super().save_operation(record)
        self.writes.append(("row", [], record))

    def append_events(self, events: Sequence[EventRecord]) -> None:
        self._held()
        self._fail_if_asked()
        super().append_events(events)
        self.writes.append(("events", list(events), None))

    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        self._held()
        self._fail_if_asked()
        with self._lock:
            MemoryStore.append_events(self, events)
            MemoryStore.save_operation(self, row)
        self.writes.append(("commit", list(events), row))


class Context:
    """What the services use of a gRPC context here: no deadline; an abort fails the test."""

    def time_remaining(self) -> float | None:
        return None

    async def abort(self, code: Any, details: str) -> None:
        raise AssertionError(f"{code}: {details}")


def done_tree(answer: operations_pb2.Operation) -> bt.BehaviorTree:
    return metadata(answer).behavior_tree


def walk(node: bt.Node) -> list[bt.Node]:
    """The node and its descendants (the kinds these trees use)."""
    return [node, *(n for child in node.sequence.children for n in walk(child))]


def metadata(answer: operations_pb2.Operation) -> ex.RunMetadata:
    out = ex.RunMetadata()
    answer.metadata.Unpack(out)
    return out


class Cell:
    def __init__(self) -> None:
        self.store = HeldStore()
        self.skills = ScriptedSkills()
        self.release = asyncio.Event()

        async def block(params: dict[str, Any]) -> dict[str, Any]:
            await self.release.wait()
            return {}

        async def hold(params: dict[str, Any]) -> dict[str, Any]:
            await self.finish.wait()
            return {}

        self.finish = asyncio.Event()
        self.skills.skills["block"] = block
        self.skills.skills["hold"] = hold
        self.manager = OperationManager(self.skills, resolve, self.store)  # type: ignore[arg-type]
        self.service = ExecutiveService(self.manager)
        self.context: Any = Context()

    async def create(self, root: Any) -> tuple[str, Operation]:
        request = ex.CreateOperationRequest(behavior_tree=tree(root))
        answer = await self.service.CreateOperation(request, self.context)
        return answer.name, self.manager.operations[answer.name.removeprefix("operations/")]

    async def held_back(self, call: Any, until: Any) -> asyncio.Task[Any]:
        """Start `call` with the store's writes held, run the loop until `until()` holds
        in memory, and check that the answer is still waiting for the record."""
        self.store.gate.clear()
        answer = asyncio.create_task(call)
        for _ in range(1000):
            if until():
                break
            await asyncio.sleep(0)
        assert until(), "the executive never got there in memory"
        for _ in range(50):  # plenty of loop turns for an answer that would not wait
            await asyncio.sleep(0)
        assert not answer.done(), "answered before the record had it"
        self.store.gate.set()
        return answer

    async def close(self) -> None:
        """Lets everything held go, then stops the manager (a fixture's teardown)."""
        self.release.set()
        self.finish.set()
        self.store.gate.set()
        await self.manager.close()

    def recorded(self, ident: str) -> OperationRecord:
        record = self.store.get_operation(ident)
        assert record is not None
        return record


@pytest.fixture
async def cell() -> Any:
    made = Cell()
    yield made
    await made.close()


async def test_create_answers_once_its_row_is_committed(cell: Cell) -> None:
    request = ex.CreateOperationRequest(behavior_tree=tree(task("echo")))
    answer = await cell.held_back(
        cell.service.CreateOperation(request, cell.context), lambda: cell.manager.operations
    )
    created = await answer
    ident = created.name.removeprefix("operations/")
    assert metadata(created).state == ACCEPTED
    assert cell.recorded(ident).state == ACCEPTED


async def test_start_answers_once_running_is_committed_with_its_event(cell: Cell) -> None:
    name, operation = await cell.create(task("block"))
    request = ex.StartOperationRequest(name=name)
    answer = await cell.held_back(
        cell.service.StartOperation(request, cell.context), lambda: operation.state == RUNNING
    )
    started = metadata(await answer)
    assert (started.state, started.last_sequence) == (RUNNING, 1)
    recorded = cell.recorded(operation.id)
    assert recorded.state == RUNNING and recorded.last_sequence >= 1
    assert cell.store.events(operation.id)[0].operation_state == RUNNING


async def test_wait_answers_only_once_the_end_is_committed(cell: Cell) -> None:
    name, operation = await cell.create(seq(task("block"), task("echo")))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    wait = cell.service.WaitOperation(ex.WaitOperationRequest(name=name), cell.context)
    cell.release.set()  # the run ends in memory while the record is held back
    answer = await cell.held_back(wait, operation.done.is_set)
    done = await answer
    told = metadata(done)
    assert told.state == SUCCEEDED and done.done
    recorded = cell.recorded(operation.id)
    events = cell.store.events(operation.id)
    assert (recorded.state, recorded.last_sequence) == (SUCCEEDED, told.last_sequence)
    assert events[-1].sequence == told.last_sequence and events[-1].operation_state == SUCCEEDED


async def test_get_shows_node_states_only_once_their_events_are_committed(cell: Cell) -> None:
    name, operation = await cell.create(seq(task("block"), task("echo"), task("hold")))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    while not cell.skills.called("block"):
        await asyncio.sleep(0)
    cell.store.gate.clear()
    cell.release.set()  # block and echo end, hold begins: in memory only
    while not cell.skills.called("hold"):
        await asyncio.sleep(0)
    get = cell.service.GetOperation(ex.GetOperationRequest(name=name), cell.context)
    answer = await cell.held_back(get, lambda: True)
    done = await answer
    told = metadata(done)
    assert told.state == RUNNING
    assert cell.store.events(operation.id)[-1].sequence >= told.last_sequence > 1
    states = {node.name: node.state for node in walk(done_tree(done).root)}
    assert states["echo"] == bt.NODE_STATE_SUCCEEDED and states["hold"] == bt.NODE_STATE_RUNNING
    cell.finish.set()


async def test_cancel_and_its_end_are_told_once_committed(cell: Cell) -> None:
    name, operation = await cell.create(task("block"))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    cancel = cell.service.CancelOperation(ex.CancelOperationRequest(name=name), cell.context)
    answer = await cell.held_back(cancel, operation.done.is_set)
    assert metadata(await answer).state in (CANCELING, CANCELED)
    wait = cell.service.WaitOperation(ex.WaitOperationRequest(name=name), cell.context)
    told = metadata(await wait)
    assert told.state == CANCELED
    assert cell.recorded(operation.id).state == CANCELED
    assert cell.store.events(operation.id)[-1].sequence == told.last_sequence


async def test_each_state_row_is_written_with_the_batch_of_its_state_event(cell: Cell) -> None:
    name, operation = await cell.create(seq(task("echo"), task("block")))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    cell.release.set()
    await cell.service.WaitOperation(ex.WaitOperationRequest(name=name), cell.context)
    writes = [w for w in cell.store.writes if w[2] is None or w[2].operation_id == operation.id]
    assert writes[0][0] == "row" and writes[0][2] is not None
    assert writes[0][2].state == ACCEPTED  # created: the only row without an event
    states = []
    for kind, events, row in writes[1:]:
        changes = [e.operation_state for e in events if e.operation_state]
        if kind == "events":
            assert not changes, "a state event went to the store without its row"
            continue
        assert kind == "commit" and row is not None and changes
        assert row.state == changes[-1] and row.last_sequence == events[-1].sequence
        states += changes
    assert states == [RUNNING, SUCCEEDED]


async def test_after_a_failed_write_the_failure_is_told_once_recorded(cell: Cell) -> None:
    """The run's events after the last commit are dropped; its FAILED end is numbered on
    from there and told once it is committed, row and events agreeing."""
    name, operation = await cell.create(seq(task("block"), task("echo")))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    cell.store.failing = 1
    cell.release.set()
    done = await cell.service.WaitOperation(ex.WaitOperationRequest(name=name), cell.context)
    told = metadata(done)
    assert told.state == FAILED and "No space left on device" in done.error.message
    events = cell.store.events(operation.id)
    assert [e.sequence for e in events] == list(range(1, told.last_sequence + 1))
    assert events[-1].operation_state == FAILED
    assert cell.recorded(operation.id).state == FAILED


async def test_an_end_that_cannot_be_recorded_is_not_told(cell: Cell) -> None:
    """The store refuses the end too: the answer says the record cannot be written
    (DATA_LOSS: retrying, as after UNAVAILABLE, would not help), never FAILED or SUCCEEDED,
    which the record does not hold."""
    name, operation = await cell.create(seq(task("block"), task("echo")))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    cell.store.failing = 1000
    cell.release.set()
    wait = cell.service.WaitOperation(ex.WaitOperationRequest(name=name), cell.context)
    with pytest.raises(AssertionError, match=r"DATA_LOSS.*No space left on device"):
        await wait  # Context.abort raises AssertionError with the code and the message
    assert operation.state == FAILED  # in memory
    assert cell.recorded(operation.id).state == RUNNING  # what the record holds
    cell.store.failing = 0
