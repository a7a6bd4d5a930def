"""The client's Executive and Operation against a real executive and basic.py process:
run/run_async/wait, progress lines, failures, Debug suspend and resume, cancel, timeouts,
rejected trees, and a watch that survives a dropped connection."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from typing import Any

import grpc
import pytest
from btexec.client import (
    BT,
    ExecutionCanceled,
    ExecutionFailed,
    Executive,
    ExecutiveUnavailable,
    InvalidRequest,
    NoOperation,
    NotFound,
    OperationState,
    Solution,
    Timeout,
    WrongState,
    connect,
)
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from google.protobuf import wrappers_pb2

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started

from .proxy import dropping_proxy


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


def test_run_async_then_wait_prints_one_line_per_change(
    solution: Solution, capsys: pytest.CaptureFixture[str]
) -> None:
    skills, executive = solution.skills, solution.executive
    first, second = skills.echo(text="a"), skills.echo(text="b")
    operation = executive.run_async([first, second])
    assert executive.operation is operation and operation.name.startswith("operations/")
    assert operation.wait(timeout=30, show_progress=True) is operation
    assert operation.state is OperationState.SUCCEEDED and operation.done
    lines = capsys.readouterr().out.splitlines()
    sequences = [event.sequence for event in operation.events]
    assert sequences == list(range(1, len(sequences) + 1))
    assert len(lines) == len(operation.events)
    assert lines[0].endswith("operation RUNNING")
    assert lines[-1].endswith("operation SUCCEEDED")
    assert any(line.endswith("node #1 (sequence) RUNNING -> SUCCEEDED") for line in lines)
    assert any(line.endswith("node #3 'echo' RUNNING -> SUCCEEDED") for line in lines)


def test_run_async_can_print_progress_in_the_background(
    solution: Solution, capsys: pytest.CaptureFixture[str]
) -> None:
    operation = solution.executive.run_async(solution.skills.noop(), show_progress=True)
    assert operation.progress_thread is not None
    operation.progress_thread.join(30)
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].endswith("operation SUCCEEDED")
    assert len(lines) == len(operation.events) >= 5
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED
    assert capsys.readouterr().out == ""  # the events were printed once


def test_run_takes_trees_nodes_skills_lists_and_protos(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    echo = skills.echo(text="x")
    for runnable in (
        BT.BehaviorTree("named", BT.Sequence([echo])),
        BT.Sequence([echo]),
        echo,
        [echo, [echo]],
        BT.BehaviorTree("proto", echo).proto(),
    ):
        assert executive.run(runnable, timeout=30).state is OperationState.SUCCEEDED
        assert executive.get_value(echo.result.text) == "x"


def test_failure_names_node_reason_and_message(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    with pytest.raises(ExecutionFailed) as raised:
        executive.run([skills.noop(), BT.Task(skills.fail(message="no part", code=7), name="pick")])
    message = str(raised.value)
    assert "failed at node 'pick' (id 3" in message
    assert "SKILL_ERROR" in message and "no part" in message
    assert raised.value.failure is not None and raised.value.failure.node_id == 3
    assert raised.value.operation.state is OperationState.FAILED


def test_debug_suspends_run_and_resume_continues(
    solution: Solution, capsys: pytest.CaptureFixture[str]
) -> None:
    skills, executive = solution.skills, solution.executive
    after = skills.echo(text="after")
    operation = executive.run([BT.Debug(name="pause"), after], timeout=30, show_progress=True)
    assert operation.state is OperationState.SUSPENDED
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].endswith("operation SUSPENDED")
    assert len(lines) == len(operation.events)
    assert not executive.is_available(after.result)
    executive.resume()
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED
    assert executive.get_value(after.result.text) == "after"

    executive.run(BT.Debug(fail_on_resume=True, name="stop here"), timeout=30)
    executive.resume()
    with pytest.raises(ExecutionFailed, match=r"'stop here'.*FAILED_ON_RESUME"):
        executive.operation.wait(timeout=30)


def test_counters_read_as_ints_while_a_debug_node_holds_the_loop(solution: Solution) -> None:
    executive = solution.executive
    loop = BT.Loop(max_times=2, do_child=BT.Debug(name="look"))
    operation = executive.run(loop, timeout=30)
    assert executive.get_value(loop.loop_counter) == 0
    assert isinstance(executive.get_value(loop.loop_counter), int)
    message = operation.blackboard.get_message(loop.loop_counter_key)
    assert isinstance(message, wrappers_pb2.Int64Value) and message.value == 0
    assert executive.get_value(f"{loop.loop_counter} + 10") == 10
    executive.resume()
    operation.wait(timeout=30)
    assert operation.state is OperationState.SUSPENDED
    assert executive.get_value(loop.loop_counter) == 1
    executive.resume()
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED
    assert not executive.is_available(loop.loop_counter)


def test_suspend_at_the_next_node_boundary(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    later = skills.echo(text="later")
    operation = executive.run_async([skills.sleep(seconds=0.5), later])
    executive.suspend()
    operation.wait(timeout=30)
    assert operation.state is OperationState.SUSPENDED
    assert not executive.is_available(later.result)
    executive.resume()
    operation.wait(timeout=30)
    assert executive.get_value(later.result.text) == "later"


def test_cancel_stops_a_running_skill(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    # An hour's sleep: only the cancellation can end it before cancel's deadline.
    operation = executive.run_async(skills.sleep(seconds=3600))
    executive.cancel(timeout=60)
    assert operation.state is OperationState.CANCELED
    with pytest.raises(ExecutionCanceled, match=r"was canceled"):
        operation.wait(timeout=5)


def test_timeout_leaves_the_operation_running(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    with pytest.raises(Timeout, match=r"did not end in time; it is still RUNNING"):
        executive.run(skills.sleep(seconds=30), timeout=0.5)
    assert executive.operation.update().state is OperationState.RUNNING
    executive.cancel(timeout=10)


def test_rejected_trees_name_what_is_wrong(solution: Solution) -> None:
    executive = solution.executive
    unknown = bt_pb2.BehaviorCall(skill_id="grasp", return_value_name="grasp_result")
    with pytest.raises(InvalidRequest, match=r"CreateOperation: INVALID_ARGUMENT: .*grasp"):
        executive.run(BT.Task(unknown))
    with pytest.raises(InvalidRequest, match=r"INVALID_ARGUMENT"):
        executive.run(BT.Branch(if_condition="1 +", then_child=BT.Fail()))


def test_blackboard_errors(solution: Solution) -> None:
    executive = solution.executive
    executive.run(solution.skills.noop())
    with pytest.raises(NotFound, match=r"no value under 'nothing_here'"):
        executive.get_value("nothing_here")
    assert executive.is_available("nothing_here") is False
    with pytest.raises(Timeout, match=r"'nothing_here' .* did not appear within 0.2 s"):
        executive.await_value("nothing_here", timeout=0.2)


def test_no_operation_yet(solution: Solution) -> None:
    fresh = Executive(solution.channel)
    with pytest.raises(NoOperation, match=r"run a tree first"):
        fresh.get_value("x")


def test_connect_to_nothing_fails_clearly() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{probe.getsockname()[1]}"
    with pytest.raises(ExecutiveUnavailable, match=rf"no executive answered at {address}"):
        connect(address, timeout=0.5)


def test_watch_reconnects_after_a_dropped_connection(executive_process: ServerProcess) -> None:
    with dropping_proxy(executive_process.address) as proxy, connect(proxy.address) as solution:
        skills = solution.skills
        done = skills.echo(text="done")
        operation = solution.executive.run_async([skills.sleep(seconds=1.5), done])
        stub = operation._connection.executive
        watch = stub.WatchOperationBatches  # what the client follows events on
        watches: list[executive_pb2.WatchOperationBatchesRequest] = []

        def counting_watch(
            request: executive_pb2.WatchOperationBatchesRequest, **kwargs: Any
        ) -> Any:
            watches.append(request)
            return watch(request, **kwargs)

        stub.WatchOperationBatches = counting_watch  # type: ignore[assignment]
        dropper = threading.Timer(0.5, proxy.drop)
        dropper.start()
        try:
            operation.wait(timeout=30)
        finally:
            dropper.cancel()
        assert proxy.drops == 1
        assert len(watches) >= 2 and watches[-1].after_sequence > 0  # resumed where it was
        assert operation.state is OperationState.SUCCEEDED
        sequences = [event.sequence for event in operation.events]
        assert sequences == list(range(1, len(sequences) + 1))  # nothing lost, nothing twice
        assert solution.executive.get_value(done.result.text) == "done"


def test_register_a_skill_server_then_use_its_skills() -> None:
    with (
        started(executive_argv(extra=["--no-world"])) as executive,
        connect(executive.address) as solution,
        started(skill_server_argv()) as skill_server,
        started(skill_server_argv()) as twin,
    ):
        assert len(solution.skills) == 0
        with pytest.raises(AttributeError, match=r"no skill 'echo'; the executive has: no skills"):
            _ = solution.skills.echo
        skills = solution.register_skill_server(skill_server.address)
        assert skills is solution.skills and "echo" in skills
        echo = skills.echo(text="late")
        solution.executive.run(echo, timeout=30)
        assert solution.executive.get_value(echo.result.text) == "late"
        assert solution.register_skill_server(skill_server.address).ids() == skills.ids()
        with pytest.raises(WrongState, match=r"RegisterSkillServer .*: FAILED_PRECONDITION"):
            solution.register_skill_server(twin.address)  # the same ids, served elsewhere


def test_unreachable_executive_during_a_call() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{probe.getsockname()[1]}"
    channel = grpc.insecure_channel(address)
    try:
        with pytest.raises(ExecutiveUnavailable, match=r"CreateOperation: UNAVAILABLE"):
            Executive(channel, rpc_timeout=2).run(BT.Fail())
    finally:
        channel.close()
