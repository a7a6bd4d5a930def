"""Every Blackboard RPC answers only once what it tells is in the record (DESIGN §10; the
service's one _committed_first): with the store's writes held back after a write to a
running operation's blackboard, no read, write, wait or evaluation answers until the
record has that write; then each answers with what it said it would."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from btexec.server.services.blackboard_service import BlackboardService
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, empty_pb2, wrappers_pb2
from google.protobuf.message import Message

from tests.server.scripted import task
from tests.store.test_committed_before_told import Cell

Rpc = Callable[[BlackboardService, str, Any], Awaitable[Message]]


def _int(value: int) -> any_pb2.Any:
    packed = any_pb2.Any()
    packed.Pack(wrappers_pb2.Int64Value(value=value))
    return packed


def _told(value: bb.BlackboardValue) -> int:
    out = wrappers_pb2.Int64Value()
    value.value.Unpack(out)
    return out.value


RPCS: dict[str, tuple[Rpc, Callable[[Message], bool]]] = {
    "GetValue": (
        lambda s, op, c: s.GetValue(bb.GetValueRequest(operation=op, key="k"), c),
        lambda answer: _told(answer) == 5,  # type: ignore[arg-type]
    ),
    "ListValues": (
        lambda s, op, c: s.ListValues(bb.ListValuesRequest(operation=op, include_values=True), c),
        lambda answer: [_told(v) for v in answer.values] == [5],  # type: ignore[attr-defined]
    ),
    "UpdateValue": (
        lambda s, op, c: s.UpdateValue(
            bb.UpdateValueRequest(operation=op, key="other", value=_int(7)), c
        ),
        lambda answer: _told(answer) == 7,  # type: ignore[arg-type]
    ),
    "DeleteValue": (
        lambda s, op, c: s.DeleteValue(bb.DeleteValueRequest(operation=op, key="k"), c),
        lambda answer: answer == empty_pb2.Empty(),
    ),
    "AwaitValue": (
        lambda s, op, c: s.AwaitValue(bb.AwaitValueRequest(operation=op, key="k"), c),
        lambda answer: _told(answer) == 5,  # type: ignore[arg-type]
    ),
    "Evaluate": (
        lambda s, op, c: s.Evaluate(bb.EvaluateRequest(operation=op, cel_expression="k + 1"), c),
        lambda answer: answer.value.number_value == 6,  # type: ignore[attr-defined]
    ),
}


@pytest.fixture
async def cell() -> Any:
    made = Cell()
    yield made
    await made.close()


@pytest.mark.parametrize("rpc", list(RPCS))
async def test_each_blackboard_answer_waits_for_the_record(cell: Cell, rpc: str) -> None:
    call, expected = RPCS[rpc]
    name, operation = await cell.create(task("block"))
    await cell.service.StartOperation(ex.StartOperationRequest(name=name), cell.context)
    while not cell.skills.called("block"):
        await asyncio.sleep(0)
    service = BlackboardService(cell.manager)
    cell.store.gate.clear()
    write = asyncio.ensure_future(
        service.UpdateValue(
            bb.UpdateValueRequest(operation=name, key="k", value=_int(5)), cell.context
        )
    )
    while "k" not in operation.blackboard:
        await asyncio.sleep(0)
    answer = asyncio.ensure_future(call(service, name, cell.context))
    for _ in range(50):  # plenty of loop turns for an answer that would not wait
        await asyncio.sleep(0)
    assert not write.done() and not answer.done(), "answered before the record had it"
    assert not [e for e in cell.store.events(operation.id) if e.key == "k"]
    cell.store.gate.set()
    assert _told(await write) == 5
    assert expected(await answer)
    assert [e for e in cell.store.events(operation.id) if e.key == "k"]
