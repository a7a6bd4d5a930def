"""Operations over the wire: concurrency, watching with resume, cancel, suspend, health.

Real executive and skill-server processes (module fixture in conftest.py).
"""

from __future__ import annotations

import threading
import time

import grpc
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import executive_pb2 as ex
from grpc_health.v1 import health_pb2, health_pb2_grpc

from .conftest import Cell
from .trees import Counter, seq, task, tree

S = bt.NodeState


def _create(cell: Cell, root: bt.Node) -> str:
    return cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root))).name


def _state(cell: Cell, name: str) -> int:
    metadata = ex.RunMetadata()
    cell.ops.GetOperation(ex.GetOperationRequest(name=name)).metadata.Unpack(metadata)
    return metadata.state


def _wait_state(cell: Cell, name: str, state: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while _state(cell, name) != state:
        assert time.monotonic() < deadline, f"{name} never reached {state}"
        time.sleep(0.02)


def test_health_and_reflection_are_served(cell: Cell) -> None:
    health = health_pb2_grpc.HealthStub(cell.channel)
    for service in (
        "",
        "btexec.v1.ExecutiveService",
        "btexec.v1.BlackboardService",
        "btexec.v1.SkillRegistry",
    ):
        reply = health.Check(health_pb2.HealthCheckRequest(service=service))
        assert reply.status == health_pb2.HealthCheckResponse.SERVING


def _until_running(cell: Cell, name: str, node_name: str) -> None:
    """Watch the operation until its node `node_name` reports RUNNING (its skill called)."""
    watch = cell.ops.WatchOperation(ex.WatchOperationRequest(name=name), timeout=30)
    for event in watch:
        if event.node_name == node_name and event.new_state == S.NODE_STATE_RUNNING:
            watch.cancel()
            return
    raise AssertionError(f"{node_name} of {name} never reported RUNNING")


def _cancel(cell: Cell, name: str) -> None:
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=name))
    assert cell.ops.WaitOperation(ex.WaitOperationRequest(name=name), timeout=30).done
    assert _state(cell, name) == ex.OPERATION_STATE_CANCELED


def test_several_operations_run_at_once(cell: Cell) -> None:
    # Each sleeps for an hour: the three are RUNNING together only if they run at once.
    names = [
        _create(cell, task(Counter(), "sleep", basic_pb2.SleepParams(seconds=3600), name="nap"))
        for _ in range(3)
    ]
    for name in names:
        cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    for name in names:
        _until_running(cell, name, "nap")
    assert all(_state(cell, name) == ex.OPERATION_STATE_RUNNING for name in names)
    for name in names:
        _cancel(cell, name)


def test_watch_resumes_from_a_sequence_number_without_loss(cell: Cell) -> None:
    ids = Counter()
    root = seq(ids, *[task(ids, "sleep", basic_pb2.SleepParams(seconds=0.05)) for _ in range(8)])
    name = _create(cell, root)
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    first = cell.ops.WatchOperation(ex.WatchOperationRequest(name=name))
    seen = []
    for event in first:
        seen.append(event)
        if len(seen) == 7:
            first.cancel()  # the client goes away mid-run
            break
    rest = list(
        cell.ops.WatchOperation(
            ex.WatchOperationRequest(name=name, after_sequence=seen[-1].sequence)
        )
    )
    sequences = [e.sequence for e in seen + rest]
    assert sequences == list(range(1, len(sequences) + 1))
    assert rest[-1].operation_state == ex.OPERATION_STATE_SUCCEEDED


def test_events_are_pushed_while_the_run_goes_on(cell: Cell) -> None:
    ids = Counter()
    name = _create(
        cell,
        seq(
            ids,
            task(ids, "sleep", basic_pb2.SleepParams(seconds=3600), name="nap"),
            task(ids, "noop", name="after"),
        ),
    )
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    arrived: list[ex.NodeStateEvent] = []
    for event in cell.ops.WatchOperation(ex.WatchOperationRequest(name=name), timeout=30):
        arrived.append(event)
        if event.node_name == "nap" and event.new_state == S.NODE_STATE_RUNNING:
            # Pushed while the hour-long sleep goes on, not batched at its end: the run is
            # still going and nothing after the nap has happened.
            assert _state(cell, name) == ex.OPERATION_STATE_RUNNING
            cell.ops.CancelOperation(ex.CancelOperationRequest(name=name))
    nap = [e.new_state for e in arrived if e.node_name == "nap"]
    assert nap[-3:] == [S.NODE_STATE_RUNNING, S.NODE_STATE_CANCELING, S.NODE_STATE_CANCELED]
    assert ("after", S.NODE_STATE_RUNNING) not in [(e.node_name, e.new_state) for e in arrived]
    assert _state(cell, name) == ex.OPERATION_STATE_CANCELED


def test_cancel_cancels_the_skill_call_in_the_skill_server(cell: Cell) -> None:
    name = _create(
        cell, task(Counter(), "sleep", basic_pb2.SleepParams(seconds=3600), name="long nap")
    )
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    _until_running(cell, name, "long nap")
    _cancel(cell, name)  # an hour-long sleep ends only if the skill call is cancelled
    events = list(cell.ops.WatchOperation(ex.WatchOperationRequest(name=name)))
    nap = [e.new_state for e in events if e.node_name == "long nap"]
    assert nap[-2:] == [S.NODE_STATE_CANCELING, S.NODE_STATE_CANCELED]


def test_parallel_cancel_siblings_cancels_the_sleeping_sibling(cell: Cell) -> None:
    ids = Counter()
    parallel = bt.Node(
        id=ids(),
        parallel=bt.ParallelNode(
            children=[
                task(ids, "sleep", basic_pb2.SleepParams(seconds=3600), name="sleeper"),
                task(ids, "fail", basic_pb2.FailParams(message="stop", code=3), name="failer"),
            ]
        ),
    )
    name = _create(cell, parallel)
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    events = list(cell.ops.WatchOperation(ex.WatchOperationRequest(name=name), timeout=60))
    order = [
        (e.node_name, e.new_state)
        for e in events
        if e.node_name in ("sleeper", "failer") and e.new_state != S.NODE_STATE_UNSPECIFIED
    ]
    failed = order.index(("failer", S.NODE_STATE_FAILED))
    canceling = order.index(("sleeper", S.NODE_STATE_CANCELING))
    # The hour-long sleeper ended because its sibling failed: cancelled after that failure.
    assert failed < canceling < order.index(("sleeper", S.NODE_STATE_CANCELED))
    assert ("sleeper", S.NODE_STATE_SUCCEEDED) not in order
    assert _state(cell, name) == ex.OPERATION_STATE_FAILED


def test_suspend_and_resume_between_nodes(cell: Cell) -> None:
    ids = Counter()
    name = _create(
        cell,
        seq(
            ids,
            # Long enough that the SuspendOperation sent right after the start arrives while
            # the sleep runs, even on a loaded machine (the suspend then waits for its end).
            task(ids, "sleep", basic_pb2.SleepParams(seconds=2.0)),
            task(ids, "echo", basic_pb2.EchoParams(text="after"), key="after"),
        ),
    )
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    cell.ops.SuspendOperation(ex.SuspendOperationRequest(name=name))
    _wait_state(cell, name, ex.OPERATION_STATE_SUSPENDED)
    values = cell.board.ListValues(bb.ListValuesRequest(operation=name))
    assert "after" not in [v.key for v in values.values]
    cell.ops.ResumeOperation(ex.ResumeOperationRequest(name=name))
    cell.ops.WaitOperation(ex.WaitOperationRequest(name=name), timeout=10)
    assert _state(cell, name) == ex.OPERATION_STATE_SUCCEEDED


def test_await_value_returns_when_the_key_appears(cell: Cell) -> None:
    ids = Counter()
    name = _create(
        cell,
        seq(
            ids,
            task(ids, "sleep", basic_pb2.SleepParams(seconds=0.3)),
            task(ids, "echo", basic_pb2.EchoParams(text="late"), key="late"),
        ),
    )
    result: list[bb.BlackboardValue] = []
    waiter = threading.Thread(
        target=lambda: result.append(
            cell.board.AwaitValue(bb.AwaitValueRequest(operation=name, key="late"), timeout=10)
        )
    )
    waiter.start()
    cell.ops.StartOperation(ex.StartOperationRequest(name=name))
    waiter.join(10)
    echoed = basic_pb2.EchoResult()
    assert result and result[0].value.Unpack(echoed)
    assert echoed.text == "late"
    timeout = bb.AwaitValueRequest(operation=name, key="never")
    timeout.timeout.FromMilliseconds(200)
    try:
        cell.board.AwaitValue(timeout, timeout=5)
    except grpc.RpcError as error:
        assert error.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        assert "never" in error.details()
    else:
        raise AssertionError("AwaitValue of a key that never appears returned")


def test_list_operations_pages_and_filters(cell: Cell) -> None:
    names = [_create(cell, task(Counter(), "noop")) for _ in range(3)]
    accepted = cell.ops.ListOperations(
        ex.ListOperationsRequest(states=[ex.OPERATION_STATE_ACCEPTED], page_size=2)
    )
    assert len(accepted.operations) == 2 and accepted.next_page_token
    more = cell.ops.ListOperations(
        ex.ListOperationsRequest(
            states=[ex.OPERATION_STATE_ACCEPTED], page_size=100, page_token=accepted.next_page_token
        )
    )
    listed = [op.name for op in accepted.operations] + [op.name for op in more.operations]
    assert set(names) <= set(listed)
    assert len(listed) == len(set(listed))
