"""Disabled nodes: skipped visibly, never calling their skill (issue 12)."""

from __future__ import annotations

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import executive_pb2 as ex

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, seq, task, tree

from .session import Session

Settings = bt.ExecutionSettings


def counted(ids: Counter, tag: str, name: str, key: str = "") -> bt.Node:
    """A Task whose skill counts its calls per tag in the skill server (fail_n_times, n=0)."""
    return task(ids, "fail_n_times", basic_pb2.FailNTimesParams(n=0, tag=tag), key=key, name=name)


def disabled(node: bt.Node, result: int = 0) -> bt.Node:
    node.decorators.execution_settings.mode = Settings.MODE_DISABLED
    node.decorators.execution_settings.disabled_result_state = result  # type: ignore[assignment]
    return node


def _attempt(cell: Cell, session: Session, key: str) -> int:
    value = cell.board.GetValue(bb.GetValueRequest(operation=session.name, key=key)).value
    result = basic_pb2.FailNTimesResult()
    value.Unpack(result)
    return result.attempt


def test_a_disabled_task_never_calls_its_skill(cell: Cell) -> None:
    ids = Counter()
    root = seq(
        ids,
        disabled(counted(ids, "disabled-once", "off")),
        counted(ids, "disabled-once", "on", key="on_result"),
        name="root",
    )
    session = Session(cell, tree(root))
    session.start()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("off", "SELECTED"),
        ("off", "SUCCEEDED", "DISABLED"),
        ("on", "SELECTED"),
        ("on", "RUNNING"),
        ("on", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert _attempt(cell, session, "on_result") == 1  # the disabled one made no call


def test_a_disabled_node_with_a_failed_result_makes_a_fallback_move_on(cell: Cell) -> None:
    ids = Counter()
    tries = [
        bt.FallbackNode.Try(
            node=disabled(task(ids, "noop", name="first"), Settings.DISABLED_RESULT_STATE_FAILED)
        ),
        bt.FallbackNode.Try(node=disabled(task(ids, "noop", name="auto"))),  # unset: FAILED here
        bt.FallbackNode.Try(node=task(ids, "noop", name="last")),
    ]
    root = bt.Node(id=ids(), name="fb", fallback=bt.FallbackNode(tries=tries))
    session = Session(cell, tree(root))
    session.start()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("fb", "SELECTED"),
        ("fb", "RUNNING"),
        ("first", "SELECTED"),
        ("first", "FAILED", "DISABLED"),
        ("auto", "SELECTED"),
        ("auto", "FAILED", "DISABLED"),
        ("last", "SELECTED"),
        ("last", "RUNNING"),
        ("last", "SUCCEEDED"),
        ("fb", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_disabling_a_not_yet_selected_node_at_run_time_takes_effect(cell: Cell) -> None:
    ids = Counter()
    root = seq(
        ids,
        task(ids, "sleep", basic_pb2.SleepParams(seconds=2.0), name="nap"),  # outlasts the RPCs
        counted(ids, "runtime-off", "later"),
        counted(ids, "runtime-off", "check", key="check_result"),
        name="root",
    )
    session = Session(cell, tree(root))
    session.start()
    session.until("nap", "RUNNING")
    tree_id = session.metadata().behavior_tree.tree_id
    off = Settings(mode=Settings.MODE_DISABLED)
    with pytest.raises(grpc.RpcError) as running:  # nap runs now: too late for it
        cell.ops.SetNodeExecutionSettings(
            ex.SetNodeExecutionSettingsRequest(
                name=session.name, tree_id=tree_id, node_id=1, execution_settings=off
            )
        )
    assert running.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert f"node 1 of tree '{tree_id}' is RUNNING" in str(running.value.details())
    cell.ops.SetNodeExecutionSettings(
        ex.SetNodeExecutionSettingsRequest(
            name=session.name, tree_id=tree_id, node_id=2, execution_settings=off
        )
    )
    assert session.until_stop() == [
        ("nap", "SUCCEEDED"),
        ("later", "SELECTED"),
        ("later", "SUCCEEDED", "DISABLED"),
        ("check", "SELECTED"),
        ("check", "RUNNING"),
        ("check", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert _attempt(cell, session, "check_result") == 1
    with pytest.raises(grpc.RpcError) as missing:
        cell.ops.SetNodeExecutionSettings(
            ex.SetNodeExecutionSettingsRequest(
                name=session.name, tree_id="nope", node_id=2, execution_settings=off
            )
        )
    assert missing.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "no node 2 in tree 'nope'" in str(missing.value.details())
