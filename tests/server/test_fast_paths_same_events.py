"""The control-flow shortcuts (issue 10) give the events of the general path they stand for.

The same trees run twice in-process: as the executive runs them, and with every shortcut
turned off (an attached debugger that stops nowhere sends every node through the full
`RuntimeNode.run`; conditions are awaited; literal writes go through `set_any`; state
changes through `EventLog.emit`). The committed events must be equal field for field,
but for the operation's name and the times; the final rows too. The last test shows the
comparison sees a difference of one field in one event.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from btexec.server import debugging
from btexec.server.blackboard import Blackboard, Prepared, Writer
from btexec.server.events import EventLog, EventRecord
from btexec.server.nodes import base, choices, composites, repeats
from btexec.server.operations import OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.server.tree_scope import ScopedBlackboard
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2

from .scripted import (
    ScriptedSkills,
    branch,
    cel,
    data_cel,
    data_proto,
    fail,
    fallback,
    loop,
    remove,
    resolve,
    retry,
    selector,
    seq,
    tree,
)

S = bt.NodeState
TRUE = wrappers_pb2.BoolValue(value=True)
FALSE = wrappers_pb2.BoolValue(value=False)


def number(value: int) -> wrappers_pb2.Int64Value:
    return wrappers_pb2.Int64Value(value=value)


def control_flow() -> bt.Node:
    """Every kind the shortcuts touch: literal writes and removals, Branch with and without
    else, keyless and keyed Loops (max_times, while), Selector, Fallback, Retry, decorator
    conditions true and false, a condition error, a value too big to read inline, CEL
    Data, Fail; instant Sequences, Loops and Branches (nodes/base.py: inline runs), nested,
    failing inside, and ones too big or decorated to be instant."""
    big = wrappers_pb2.BytesValue(value=b"x" * 40_000)  # over blackboard.SLICE_BYTES
    return seq(
        data_proto("flag", TRUE, name="set flag"),
        data_proto("off", FALSE, name="set off"),
        data_proto("big", big, name="set big"),
        branch(cel("flag"), data_proto("x", number(1), name="then"), fail(name="no"), name="b1"),
        branch(cel("off"), fail(name="not taken"), data_proto("x", number(2)), name="b2"),
        branch(cel("off"), fail(name="no else"), name="b3"),
        loop(data_proto("y", number(3), name="y"), max_times=3, name="keyless"),
        loop(
            seq(data_proto("w", number(1)), remove("w"), data_proto("w", number(2)), name="s"),
            max_times=2,
            name="inline sequence loop",
        ),
        loop(data_proto("v", number(1)), max_times=70, name="too many to be inline"),
        branch(
            cel("flag"),
            seq(data_proto("u", number(1), condition=cel("flag"), name="decorated child")),
            name="not inline: a decorated child",
        ),
        branch(cel("flag"), loop(seq(remove("u")), max_times=2), name="branch over a loop"),
        loop(
            seq(data_proto("z", number(4)), remove("z", name="rm")),
            max_times=4,
            while_=cel("flag"),
            key="i",
            name="keyed",
        ),
        loop(
            branch(cel("flag"), data_proto("flag", FALSE, name="flag off")),
            while_=cel("flag"),
            name="while",
        ),
        selector((cel("off"), fail()), (cel("true"), data_proto("s", number(5))), name="sel"),
        fallback(
            (None, fail("first try", name="f1")),
            (None, retry(fail("always", name="f2"), max_tries=2, name="retry")),
            (None, branch(cel("missing"), data_proto("m", number(6)), name="error")),
            (None, branch(cel("big"), data_proto("m", number(7)), name="too big")),
            (None, loop(seq(data_proto("t", number(1)), fail("inner")), max_times=3, name="l")),
            (None, branch(cel("true"), seq(fail("deep", name="deep")), name="fails inside")),
            (cel("off"), data_proto("m", number(8), name="not tried")),
            (None, data_proto("d", number(9), condition=cel("off"), name="refused")),
            (None, data_proto("d", number(10), condition=cel("true"), name="decorated")),
            name="fallback",
        ),
        data_cel("c", "1 + 2", name="cel data"),
        remove("nothing", name="rm missing"),
        seq(name="empty"),
    )


def failing() -> bt.Node:
    return seq(
        loop(data_proto("y", number(1)), max_times=2),
        branch(cel("true"), fail("the end", name="end"), name="last"),
    )


def _emit_node_event(
    self: EventLog,
    execution: int,
    tree_id: str,
    node_id: int,
    node_name: str,
    old: int,
    new: int,
    reason: int = 0,
    message: str = "",
) -> None:
    self.emit(execution, tree_id, node_id, node_name, old, new, reason, message)  # type: ignore[arg-type]


def _emit_node_started(
    self: EventLog, execution: int, tree_id: str, node_id: int, node_name: str, old: int
) -> None:
    self.emit(execution, tree_id, node_id, node_name, old, S.NODE_STATE_SELECTED)  # type: ignore[arg-type]
    self.emit(execution, tree_id, node_id, node_name, S.NODE_STATE_SELECTED, S.NODE_STATE_RUNNING)


def _set_any(self: Blackboard, write: Prepared, node: Writer | None = None) -> None:
    self.set_any(write.key, write.value, node)


@contextmanager
def general_path(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every shortcut off, for the runs inside."""
    with monkeypatch.context() as patch:
        patch.setattr(debugging.Debugger, "active", lambda self: True)
        for module in (base, choices, repeats):
            patch.setattr(module, "holds_now", lambda condition, ctx: None)
        patch.setattr(Blackboard, "set_prepared", _set_any)
        patch.setattr(EventLog, "node_event", _emit_node_event)
        patch.setattr(EventLog, "node_started", _emit_node_started)
        yield


def _seen(record: EventRecord) -> EventRecord:
    """What a watcher compares: every field but the operation's name and the time."""
    return record._replace(operation="", time_ns=0)


Outcome = tuple[list[EventRecord], bytes, int, bytes]
"""A run's events (as `_seen`), final row's tree (serialized), state and failure."""


class Counted:
    """How often the inline runs of composites ran (so the fast runs are seen to use them)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.calls = 0
        for kind in (composites.Sequence, repeats.Loop, choices.Branch):
            original = kind.execute_now

            def counted(node: Any, ctx: Any, original: Any = original) -> Any:
                self.calls += 1
                return original(node, ctx)

            monkeypatch.setattr(kind, "execute_now", counted)


async def run_twice(root: bt.Node) -> list[Outcome]:
    """The events and final row of the tree run twice in one operation (a rerun goes over
    what the first run prepared, and over nodes that are no longer fresh)."""
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())  # type: ignore[arg-type]
    outcomes: list[Outcome] = []
    try:
        operation = manager.create(tree(root))
        for rerun in (False, True):
            start = operation.log.last_sequence
            manager.start(operation.id, rerun=rerun)
            await operation.done.wait()
            await operation.log.wait_committed(operation.log.last_sequence)
            seen = [_seen(r) for r in await manager.stored_events(operation.id, start)]
            row = manager.store.get_operation(operation.id)
            assert row is not None
            failure = row.failure.SerializeToString() if row.failure is not None else b""
            outcomes.append((seen, row.tree.SerializeToString(), row.state, failure))
    finally:
        await manager.close()
    return outcomes


@pytest.mark.parametrize(
    ("root", "final"),
    [(control_flow, ex.OPERATION_STATE_SUCCEEDED), (failing, ex.OPERATION_STATE_FAILED)],
    ids=["control_flow", "failing"],
)
async def test_shortcuts_give_the_general_paths_events(
    root: Any, final: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    message = root()  # one tree for both: the same node ids
    with monkeypatch.context() as patch:
        inline = Counted(patch)
        fast = await run_twice(message)
    with general_path(monkeypatch):
        general = await run_twice(message)
    assert fast == general
    assert inline.calls >= 4  # the fast runs did run composites inline
    assert [run[2] for run in fast] == [final, final]  # the runs did end as they should


async def test_the_comparison_sees_one_field_of_one_event(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A shortcut that got one field wrong (RUNNING's old state, here) is caught."""
    message = failing()
    general = await run_twice(message)

    def wrong(
        self: EventLog, execution: int, tree_id: str, node_id: int, node_name: str, old: int
    ) -> None:
        self.emit(execution, tree_id, node_id, node_name, old, S.NODE_STATE_SELECTED)  # type: ignore[arg-type]
        self.emit(execution, tree_id, node_id, node_name, old, S.NODE_STATE_RUNNING)  # type: ignore[arg-type]

    with monkeypatch.context() as patch:
        patch.setattr(EventLog, "node_started", wrong)
        broken = await run_twice(message)
    assert broken != general
    assert [len(run[0]) for run in broken] == [len(run[0]) for run in general]


async def test_a_scoped_prepared_write_is_the_scoped_plain_write() -> None:
    """A tree call's Data node (tree_scope.py): the key and its size are the scoped ones."""
    value = any_pb2.Any()
    value.Pack(number(11))
    boards = []
    for prepared in (True, False):
        board = Blackboard(resolve)
        board.log = EventLog("operations/x")
        scope = ScopedBlackboard(board, "root-3-call")
        if prepared:
            scope.set_prepared(Prepared("k", value))
        else:
            scope.set_any("k", value)
        boards.append((board, [_seen(r) for r in board.log.records]))
    (one, one_events), (two, two_events) = boards
    assert one_events == two_events
    assert one_events[0].key == "root-3-call/k"
    assert one.bytes == two.bytes == len("root-3-call/k") + value.ByteSize()
    assert one.get_any("root-3-call/k") == two.get_any("root-3-call/k")
