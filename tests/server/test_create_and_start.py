"""CreateOperation with start is one call: when the start fails after the create, the caller
gets the error and no ACCEPTED operation is left behind (DESIGN §10: the create was never
acknowledged, so taking it back loses nothing told). The ExecutiveService in process, over a
real SQLite record broken with triggers (as tests/store/test_manager_record.py does)."""

from __future__ import annotations

import re
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from btexec.server.operations import ErrorKind, OperationError, OperationManager
from btexec.server.services.executive_service import ExecutiveService
from btexec.server.store.sqlite import SqliteStore
from btexec.v1 import executive_pb2 as ex

from .scripted import ScriptedSkills, resolve, task, tree

OPERATION = re.compile(r"operation '([0-9a-f]{32})'")


class Aborted(Exception):
    def __init__(self, code: grpc.StatusCode, details: str) -> None:
        super().__init__(f"{code}: {details}")
        self.code = code
        self.details = details


class Context:
    """What the services use of a gRPC context here: no deadline; abort raises Aborted."""

    def time_remaining(self) -> float | None:
        return None

    async def abort(self, code: grpc.StatusCode, details: str) -> None:
        raise Aborted(code, details)


class Cell:
    def __init__(self, path: Path) -> None:
        self.store = SqliteStore(path)
        self.skills = ScriptedSkills()
        self.manager = OperationManager(self.skills, resolve, self.store)  # type: ignore[arg-type]
        self.service = ExecutiveService(self.manager)
        self.context: Any = Context()

    def break_record(self, *triggers: str) -> None:
        """SQL triggers that make writes fail, installed while the writer is idle."""
        for number, when in enumerate(triggers):
            self.store.db.execute(
                f"CREATE TRIGGER broken_{number} {when} "
                "BEGIN SELECT RAISE(ABORT, 'injected write error'); END"
            )

    async def create_and_start(self) -> Aborted:
        request = ex.CreateOperationRequest(behavior_tree=tree(task("echo")), start=True)
        with pytest.raises(Aborted) as refused:
            await self.service.CreateOperation(request, self.context)
        return refused.value

    async def listed(self) -> list[tuple[str, int]]:
        answer = await self.service.ListOperations(ex.ListOperationsRequest(), self.context)
        found = []
        for operation in answer.operations:
            metadata = ex.RunMetadata()
            operation.metadata.Unpack(metadata)
            found.append((operation.name, metadata.state))
        return found

    async def not_found(self, ident: str) -> bool:
        request = ex.GetOperationRequest(name=f"operations/{ident}")
        try:
            await self.service.GetOperation(request, self.context)
        except Aborted as error:
            return error.code == grpc.StatusCode.NOT_FOUND
        return False


@pytest.fixture
async def cell(tmp_path: Path) -> AsyncIterator[Cell]:
    made = Cell(tmp_path / "record.db")
    yield made
    await made.manager.close()


def named(error: Aborted) -> str:
    found = OPERATION.search(error.details)
    assert found, f"the error names no operation: {error.details}"
    return found.group(1)


async def test_a_start_whose_record_breaks_leaves_no_operation(cell: Cell) -> None:
    """The created row is committed, then no event can be: the start's RUNNING and the
    FAILED end that follows both fail to be written (DATA_LOSS)."""
    cell.break_record("BEFORE INSERT ON event_batches")
    error = await cell.create_and_start()
    assert error.code == grpc.StatusCode.DATA_LOSS
    ident = named(error)
    assert await cell.listed() == []
    assert await cell.not_found(ident)
    assert cell.store.get_operation(ident) is None
    assert cell.manager.held(ident) is None
    assert "injected write error" in error.details
    assert "nothing of its run reached the record: no operation was created" in error.details


async def test_a_refused_start_leaves_no_operation(
    cell: Cell, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A start refused after the create (injected: the manager's start raises)."""

    def refuse(ident: str, *args: Any) -> Any:
        raise OperationError(ErrorKind.PRECONDITION, f"operation '{ident}' refused (injected)")

    monkeypatch.setattr(cell.manager, "start", refuse)
    error = await cell.create_and_start()
    assert error.code == grpc.StatusCode.FAILED_PRECONDITION
    assert "refused (injected)" in error.details
    ident = named(error)
    assert await cell.listed() == []
    assert await cell.not_found(ident)
    assert cell.store.get_operation(ident) is None
    assert not cell.skills.calls


async def test_when_it_cannot_be_deleted_either_the_error_says_it_stays_accepted(
    cell: Cell,
) -> None:
    """The record takes no event and no deletion: the row stays, and the error says so
    and how to remove it."""
    cell.break_record("BEFORE INSERT ON event_batches", "BEFORE DELETE ON operations")
    error = await cell.create_and_start()
    assert error.code == grpc.StatusCode.DATA_LOSS
    ident = named(error)
    assert "could not be deleted from the record either" in error.details
    assert "lists it ACCEPTED" in error.details
    assert await cell.listed() == [(f"operations/{ident}", ex.OPERATION_STATE_ACCEPTED)]
