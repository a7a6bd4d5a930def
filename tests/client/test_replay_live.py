"""Blackboard writes over WatchOperation against a real executive (issue 11): the client's
progress shows them, its replay at every event agrees with the executive's own rules, the
end agrees with GetOperation and ListValues, a client's UpdateValue is an event told only
once committed, and `btexec events` prints writes as lines."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from btexec.client import Solution, connect
from btexec.client.replay import replay
from btexec.examples.v1 import basic_pb2
from btexec.server.events import from_proto
from btexec.server.replay import replay as server_replay
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2

from tests.support.processes import (
    ServerProcess,
    executive_argv,
    skill_server_argv,
    start_server,
    started,
)
from tests.surfaces.cli_support import btexec


@pytest.fixture(scope="module")
def executive_process() -> Iterator[ServerProcess]:
    with (
        started(skill_server_argv()) as skill_server,
        started(executive_argv(skill_server.address, extra=["--no-world"])) as executive,
    ):
        yield executive


@pytest.fixture(scope="module")
def solution(executive_process: ServerProcess) -> Iterator[Solution]:
    with connect(executive_process.address) as solution:
        yield solution


def _tree() -> bt.BehaviorTree:
    """A Loop of three Data writes (its counter, which it removes at its end, and a CEL
    value), a long value, then its removal."""
    data = bt.Node(id=3, name="count", data=bt.DataNode())
    data.data.create_or_update.blackboard_key = "total"
    data.data.create_or_update.cel_expression = "turn + 1"
    loop = bt.Node(id=2, name="loop", loop=bt.LoopNode(max_times=3, loop_counter_key="turn"))
    loop.loop.do.CopyFrom(data)
    fixed = bt.Node(id=4, name="fixed", data=bt.DataNode())
    fixed.data.create_or_update.blackboard_key = "note"
    fixed.data.create_or_update.proto.Pack(wrappers_pb2.StringValue(value="x" * 200))
    gone = bt.Node(id=5, name="gone", data=bt.DataNode())
    gone.data.remove.blackboard_key = "note"
    root = bt.Node(id=1, name="root", sequence=bt.SequenceNode(children=[loop, fixed, gone]))
    return bt.BehaviorTree(name="writes", root=root)


def test_writes_stream_replay_and_show_as_lines(
    solution: Solution, executive_process: ServerProcess, capsys: pytest.CaptureFixture[str]
) -> None:
    operation = solution.executive.run(_tree(), show_progress=True)
    printed = capsys.readouterr().out.splitlines()
    events = operation.events
    assert [e.sequence for e in events] == list(range(1, len(events) + 1))
    writes = [e for e in events if e.HasField("blackboard")]
    assert [w.blackboard.key for w in writes].count("total") == 3
    assert writes[-1].blackboard.key == "note" and writes[-1].blackboard.deleted
    assert any("blackboard total = 3" in line for line in printed), printed
    assert any("blackboard turn deleted" in line for line in printed), printed
    assert any("blackboard note deleted" in line for line in printed), printed
    note = next(line for line in printed if "blackboard note = " in line)
    value = note.split(" (by ")[0]  # the writer, when a node wrote it, comes after the value
    assert value.endswith('..."') or value.endswith("...")  # a long value is cut short

    # The client's replay and the executive's agree at every event.
    records = [from_proto(e) for e in events]
    for n in range(1, len(events) + 1):
        ours, theirs = replay(events, n), server_replay(records, n)
        assert ours.node_states == theirs.node_states, n
        assert ours.values == theirs.values, n
        assert ours.operation_state == theirs.operation_state, n
    # Mid-loop, the replay holds the total so far.
    first_total = next(e.sequence for e in events if e.blackboard.key == "total")
    at_first = operation.replay(first_total)
    total = wrappers_pb2.Int64Value()
    assert at_first.values["total"].Unpack(total) and total.value == 1
    assert at_first.sequence == first_total

    # The end equals what GetOperation and ListValues answer.
    end = operation.replay()
    assert end.operation_state == ex.OPERATION_STATE_SUCCEEDED
    assert end.values["total"].Unpack(total) and total.value == 3
    listed = solution.executive._connection.blackboard.ListValues(  # type: ignore[attr-defined]
        bb.ListValuesRequest(operation=operation.name, include_values=True)
    )
    assert {v.key: v.value for v in listed.values} == end.values
    held = {}
    for tree_id, node in operation.update().nodes():
        held[(tree_id, node.id)] = node.state
    assert {k: v for k, v in held.items() if k in end.node_states} == end.node_states

    # `btexec events` shows the writes as lines.
    shown = btexec(executive_process.address, "events", operation.name)
    assert shown.status == 0, shown.stderr
    assert any(" blackboard total = 1" in line for line in shown.lines), shown.stdout
    assert any(" blackboard turn deleted" in line for line in shown.lines), shown.stdout


def test_a_clients_write_is_an_event_in_the_record(executive_process: ServerProcess) -> None:
    with grpc.insecure_channel(executive_process.address) as channel:
        executive = executive_pb2_grpc.ExecutiveServiceStub(channel)
        board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
        created = executive.CreateOperation(ex.CreateOperationRequest(behavior_tree=_tree()))
        executive.StartOperation(ex.StartOperationRequest(name=created.name))
        done = executive.WaitOperation(ex.WaitOperationRequest(name=created.name))
        assert done.done
        metadata = ex.RunMetadata()
        done.metadata.Unpack(metadata)
        value = any_pb2.Any()
        value.Pack(wrappers_pb2.StringValue(value="from a client"))
        board.UpdateValue(bb.UpdateValueRequest(operation=created.name, key="k", value=value))
        board.DeleteValue(bb.DeleteValueRequest(operation=created.name, key="total"))
        after = list(
            executive.WatchOperation(
                ex.WatchOperationRequest(name=created.name, after_sequence=metadata.last_sequence)
            )
        )
        assert [e.blackboard.key for e in after] == ["k", "total"]
        assert after[0].blackboard.value == value and not after[0].node_name
        assert after[1].blackboard.deleted and after[1].sequence == metadata.last_sequence + 2
        got = board.GetValue(bb.GetValueRequest(operation=created.name, key="k"))
        assert got.value == value


def test_after_a_crash_the_record_holds_every_write_a_client_was_told(tmp_path: Path) -> None:
    """Killed -9 after a client's write to a finished run and mid-run in another: after the
    restart each blackboard is what its events replay to, the client's write included."""
    db = tmp_path / "record.db"
    value = any_pb2.Any()
    value.Pack(wrappers_pb2.StringValue(value="told"))
    with started(skill_server_argv()) as skills:
        argv = executive_argv(skills.address, extra=["--no-world", "--db", str(db)])
        first = start_server(argv)
        try:
            with grpc.insecure_channel(first.address) as channel:
                executive = executive_pb2_grpc.ExecutiveServiceStub(channel)
                board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
                finished = executive.CreateOperation(
                    ex.CreateOperationRequest(behavior_tree=_tree())
                )
                executive.StartOperation(ex.StartOperationRequest(name=finished.name))
                assert executive.WaitOperation(ex.WaitOperationRequest(name=finished.name)).done
                board.UpdateValue(
                    bb.UpdateValueRequest(operation=finished.name, key="k", value=value)
                )
                running = executive.CreateOperation(
                    ex.CreateOperationRequest(behavior_tree=_slow())
                )
                executive.StartOperation(ex.StartOperationRequest(name=running.name))
                board.AwaitValue(bb.AwaitValueRequest(operation=running.name, key="before"))
        finally:
            first.process.kill()  # no cleanup of any kind
            first.process.wait(10)
        with started(argv) as second, grpc.insecure_channel(second.address) as channel:
            executive = executive_pb2_grpc.ExecutiveServiceStub(channel)
            board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
            for name in (finished.name, running.name):
                listed = board.ListValues(bb.ListValuesRequest(operation=name, include_values=True))
                events = list(executive.WatchOperation(ex.WatchOperationRequest(name=name)))
                assert {v.key: v.value for v in listed.values} == replay(events).values, name
            got = board.GetValue(bb.GetValueRequest(operation=finished.name, key="k"))
            assert got.value == value
            held = board.GetValue(bb.GetValueRequest(operation=running.name, key="before"))
            assert held.value.type_url.endswith("StringValue")


def _slow() -> bt.BehaviorTree:
    """A value, then a long sleep (interrupted by the kill)."""
    before = bt.Node(id=2, name="before", data=bt.DataNode())
    before.data.create_or_update.blackboard_key = "before"
    before.data.create_or_update.proto.Pack(wrappers_pb2.StringValue(value="written"))
    nap = bt.Node(id=3, name="nap", task=bt.TaskNode())
    nap.task.call_behavior.skill_id = "sleep"
    nap.task.call_behavior.parameters.Pack(basic_pb2.SleepParams(seconds=120))
    root = bt.Node(id=1, name="root", sequence=bt.SequenceNode(children=[before, nap]))
    return bt.BehaviorTree(name="slow", root=root)
