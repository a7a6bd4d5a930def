"""Fixtures: an OperationManager over scripted skills and an in-memory store."""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest
from btexec.server.events import EventRecord, is_write
from btexec.server.operations import Operation, OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt

from .scripted import ScriptedSkills, resolve

S = bt.NodeState


@dataclass
class Harness:
    manager: OperationManager
    skills: ScriptedSkills

    async def run(self, tree: bt.BehaviorTree) -> Operation:
        operation = self.manager.create(tree)
        self.manager.start(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        return operation


def transitions(operation: Operation, name: str) -> list[int]:
    """The new states a named node went through, in order (its blackboard writes left out)."""
    return [e.new_state for e in operation.log.records if e.node_name == name and not is_write(e)]


def node_events(operation: Operation) -> list[EventRecord]:
    return [e for e in operation.log.records if e.node_id]


@pytest.fixture
async def harness() -> AsyncIterator[Harness]:
    skills = ScriptedSkills()
    manager = OperationManager(skills, resolve, MemoryStore())  # type: ignore[arg-type]
    yield Harness(manager, skills)
    await manager.close()
