"""Bad input, end to end: each gets one clear error and the executive goes on.

Every case runs against a real executive and a real skill-server process while
another operation is running; the last test checks that operation was not
disturbed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import skill_pb2
from google.protobuf import any_pb2, wrappers_pb2

from .conftest import Cell
from .trees import Counter, cel, echo, seq, task, tree

R = bt.FailureReason
S = bt.NodeState


@pytest.fixture(scope="module")
def background(cell: Cell) -> Iterator[str]:
    """A healthy operation that runs while the bad input arrives: an endless Loop of short
    sleeps (counting its iterations in `ticks`), so it is still running whenever a test
    looks at it, however slow the machine; the last test cancels it (and so does the end
    of the module, if that test did not run)."""
    ids = Counter()
    tick = task(ids, "sleep", basic_pb2.SleepParams(seconds=0.2), name="tick")
    loop = bt.Node(id=ids(), name="forever", loop=bt.LoopNode(do=tick, loop_counter_key="ticks"))
    op = cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(loop)))
    cell.ops.StartOperation(ex.StartOperationRequest(name=op.name))
    yield op.name
    if not cell.ops.GetOperation(ex.GetOperationRequest(name=op.name)).done:
        cell.ops.CancelOperation(ex.CancelOperationRequest(name=op.name))
        cell.ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=30)


def _state(cell: Cell, name: str) -> int:
    metadata = ex.RunMetadata()
    cell.ops.GetOperation(ex.GetOperationRequest(name=name)).metadata.Unpack(metadata)
    return int(metadata.state)


def _deep(depth: int) -> bt.Node:
    ids = Counter()
    node = task(ids, "noop")
    for _ in range(depth):
        node = seq(ids, node)
    return node


def _no_then() -> bt.Node:
    ids = Counter()
    branch = bt.BranchNode()
    getattr(branch, "if").CopyFrom(cel("true"))
    return bt.Node(id=ids(), branch=branch)


def _with_condition(condition: bt.Condition, ids: Counter | None = None) -> bt.Node:
    node = task(ids or Counter(), "noop")
    node.decorators.condition.CopyFrom(condition)
    return node


def _data_unknown_type() -> bt.Node:
    write = bt.DataNode.CreateOrUpdate(blackboard_key="k")
    write.proto.type_url = "type.googleapis.com/no.such.Message"
    return bt.Node(id=1, data=bt.DataNode(create_or_update=write))


def _bad_tree_id() -> bt.BehaviorTree:
    t = tree(task(Counter(), "noop"))
    t.tree_id = "has spaces!"
    return t


def _dup_ids() -> bt.Node:
    ids = Counter()
    return seq(ids, task(ids, "noop", node_id=7), task(ids, "noop", node_id=7))


def _nested_same_counter() -> bt.Node:
    ids = Counter()
    inner = bt.Node(
        id=ids(), loop=bt.LoopNode(do=task(ids, "noop"), max_times=2, loop_counter_key="i")
    )
    return bt.Node(id=ids(), loop=bt.LoopNode(do=inner, max_times=2, loop_counter_key="i"))


def _no_kind() -> bt.Node:
    return seq(Counter(), bt.Node(id=5, name="empty"))


BAD_TREES: dict[str, tuple[Callable[[], bt.BehaviorTree | bt.Node], str]] = {
    "unknown skill": (
        lambda: seq(Counter(), task(Counter(), "grasp", node_id=9)),
        "root.sequence.children[0].task: unknown skill 'grasp'",
    ),
    "duplicate node id": (_dup_ids, "duplicate node id 7"),
    "missing node id": (lambda: bt.Node(task=task(Counter(), "noop").task), "node id missing"),
    "node without kind": (_no_kind, "root.sequence.children[0]: node 5 has no kind"),
    "no root": (lambda: bt.BehaviorTree(name="empty"), "root: missing"),
    "branch without then": (_no_then, "root.branch.then: missing"),
    "CEL syntax error": (
        lambda: _with_condition(cel("score >")),
        "root.decorators.condition.blackboard.cel_expression: CEL does not compile",
    ),
    "empty CEL": (lambda: _with_condition(cel("  ")), "empty CEL expression"),
    "non-boolean condition": (lambda: _with_condition(cel("1 + 2")), "is int, not bool"),
    "empty condition": (lambda: _with_condition(bt.Condition()), "empty condition"),
    "wrong parameter type": (
        lambda: task(Counter(), "enable_motion", echo("x")),
        "skill 'enable_motion' takes btexec.examples.v1.EnableMotionParams, "
        "got btexec.examples.v1.EchoParams",
    ),
    "assignment to a missing field": (
        lambda: task(Counter(), "echo", assign={"txet": "'a'"}),
        "txet",
    ),
    "assignment index on a scalar": (
        lambda: task(Counter(), "echo", assign={"text[0]": "'a'"}),
        "text",
    ),
    "bad assignment path": (
        lambda: task(Counter(), "echo", assign={"values[*].x[": "1"}),
        "parameter_path",
    ),
    "negative timeout": (
        lambda: task(Counter(), "noop", timeout=-1),
        "timeout: -1 s is negative; a timeout must be positive",
    ),
    "tree deeper than the limit": (lambda: _deep(30), "deeper than 20 levels"),
    "unknown Data proto type": (_data_unknown_type, "no.such.Message"),
    "malformed tree id": (_bad_tree_id, "tree_id: 'has spaces!' must match"),
    "nested Loop reusing its parent's counter key": (
        _nested_same_counter,
        "root.loop.do.loop.loop_counter_key: counter key 'i' is already the counter of the "
        "enclosing node at root",
    ),
}


@pytest.mark.parametrize("case", list(BAD_TREES))
def test_bad_tree_is_one_invalid_argument(cell: Cell, background: str, case: str) -> None:
    build, expected = BAD_TREES[case]
    built = build()
    request_tree = built if isinstance(built, bt.BehaviorTree) else tree(built)
    with pytest.raises(grpc.RpcError) as info:
        cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=request_tree))
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert expected in info.value.details(), info.value.details()
    assert "\n" not in info.value.details()


def _run(cell: Cell, root: bt.Node) -> ex.RunMetadata:
    op = cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root)))
    cell.ops.StartOperation(ex.StartOperationRequest(name=op.name))
    done = cell.ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=30)
    assert done.done
    metadata = ex.RunMetadata()
    done.metadata.Unpack(metadata)
    return metadata


def _failure(cell: Cell, root: bt.Node) -> tuple[ex.NodeFailure, str]:
    op = cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root)))
    cell.ops.StartOperation(ex.StartOperationRequest(name=op.name))
    done = cell.ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=30)
    assert done.done and done.HasField("error")
    failure = ex.NodeFailure()
    assert done.error.details[0].Unpack(failure)
    return failure, done.error.message


def test_cel_over_unknown_key_fails_the_node_at_run_time(cell: Cell, background: str) -> None:
    failure, message = _failure(cell, _with_condition(cel("no_such_key.score > 0.5")))
    assert failure.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert "no_such_key" in failure.failure_message
    assert len(message) < 400


def test_non_boolean_condition_at_run_time(cell: Cell, background: str) -> None:
    ids = Counter()
    root = seq(ids, task(ids, "echo", echo("text"), key="e"), _with_condition(cel("e.text"), ids))
    failure, _ = _failure(cell, root)
    assert failure.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert "not bool" in failure.failure_message


def test_assignment_of_the_wrong_type_fails_with_invalid_parameters(
    cell: Cell, background: str
) -> None:
    failure, _ = _failure(cell, task(Counter(), "echo", assign={"number": "'abc'"}))
    assert failure.failure_reason == R.FAILURE_REASON_INVALID_PARAMETERS
    assert "number" in failure.failure_message


def test_skill_error_carries_its_code_and_message(cell: Cell, background: str) -> None:
    failure, message = _failure(
        cell,
        task(
            Counter(), "fail", basic_pb2.FailParams(message="gripper jammed", code=42), name="jam"
        ),
    )
    assert failure.failure_reason == R.FAILURE_REASON_SKILL_ERROR
    assert "gripper jammed" in failure.failure_message and "42" in failure.failure_message
    assert "'jam'" in message


def test_task_timeout_cancels_the_call(cell: Cell, background: str) -> None:
    failure, _ = _failure(
        cell, task(Counter(), "sleep", basic_pb2.SleepParams(seconds=5), timeout=0.2)
    )
    assert failure.failure_reason == R.FAILURE_REASON_TIMEOUT


def test_unknown_operation_is_not_found(cell: Cell, background: str) -> None:
    for call in (
        lambda: cell.ops.GetOperation(ex.GetOperationRequest(name="operations/nope")),
        lambda: cell.ops.StartOperation(ex.StartOperationRequest(name="operations/nope")),
        lambda: list(cell.ops.WatchOperation(ex.WatchOperationRequest(name="operations/nope"))),
        lambda: cell.board.GetValue(bb.GetValueRequest(operation="operations/nope", key="k")),
    ):
        with pytest.raises(grpc.RpcError) as info:
            call()
        assert info.value.code() == grpc.StatusCode.NOT_FOUND
        assert "nope" in info.value.details()


def test_start_of_a_finished_operation_is_failed_precondition(cell: Cell, background: str) -> None:
    op = cell.ops.CreateOperation(
        ex.CreateOperationRequest(behavior_tree=tree(task(Counter(), "noop")))
    )
    cell.ops.StartOperation(ex.StartOperationRequest(name=op.name))
    cell.ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=10)
    for call in (
        lambda: cell.ops.StartOperation(ex.StartOperationRequest(name=op.name)),
        lambda: cell.ops.CancelOperation(ex.CancelOperationRequest(name=op.name)),
        lambda: cell.ops.ResumeOperation(ex.ResumeOperationRequest(name=op.name)),
    ):
        with pytest.raises(grpc.RpcError) as info:
            call()
        assert info.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "SUCCEEDED" in info.value.details()
    rerun = cell.ops.StartOperation(ex.StartOperationRequest(name=op.name, rerun=True))
    assert not rerun.done


def test_delete_of_a_running_operation_is_failed_precondition(cell: Cell, background: str) -> None:
    with pytest.raises(grpc.RpcError) as info:
        cell.ops.DeleteOperation(ex.DeleteOperationRequest(name=background))
    assert info.value.code() == grpc.StatusCode.FAILED_PRECONDITION


def test_blackboard_bad_requests(cell: Cell, background: str) -> None:
    with pytest.raises(grpc.RpcError) as info:
        cell.board.GetValue(bb.GetValueRequest(operation=background, key="absent"))
    assert info.value.code() == grpc.StatusCode.NOT_FOUND
    with pytest.raises(grpc.RpcError) as info:
        cell.board.Evaluate(bb.EvaluateRequest(operation=background, cel_expression="1 +"))
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(grpc.RpcError) as info:
        cell.board.Evaluate(bb.EvaluateRequest(operation=background, cel_expression="nokey.x"))
    assert info.value.code() == grpc.StatusCode.NOT_FOUND
    assert "nokey" in info.value.details()
    unknown = any_pb2.Any(type_url="type.googleapis.com/no.such.Type", value=b"")
    with pytest.raises(grpc.RpcError) as info:
        cell.board.UpdateValue(bb.UpdateValueRequest(operation=background, key="k", value=unknown))
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    corrupt = any_pb2.Any(
        type_url="type.googleapis.com/google.protobuf.Int64Value", value=b"\xff\xff\xff"
    )
    with pytest.raises(grpc.RpcError) as info:
        cell.board.UpdateValue(bb.UpdateValueRequest(operation=background, key="k", value=corrupt))
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "not a valid google.protobuf.Int64Value" in info.value.details()
    with pytest.raises(grpc.RpcError) as info:
        cell.board.AwaitValue(bb.AwaitValueRequest(operation=background, key=""), timeout=5)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    huge = any_pb2.Any()
    huge.Pack(wrappers_pb2.BytesValue(value=b"x" * (5 * 1024 * 1024)))
    with pytest.raises(grpc.RpcError) as info:
        cell.board.UpdateValue(
            bb.UpdateValueRequest(operation=background, key="k", value=huge), timeout=10
        )
    assert info.value.code() in (
        grpc.StatusCode.INVALID_ARGUMENT,
        grpc.StatusCode.RESOURCE_EXHAUSTED,
    )


def test_register_unreachable_skill_server_is_unavailable(cell: Cell, background: str) -> None:
    with pytest.raises(grpc.RpcError) as info:
        cell.registry.RegisterSkillServer(
            skill_pb2.RegisterSkillServerRequest(address="127.0.0.1:1"), timeout=30
        )
    assert info.value.code() == grpc.StatusCode.UNAVAILABLE
    assert "127.0.0.1:1" in info.value.details()


def test_background_operation_was_not_disturbed(cell: Cell, background: str) -> None:
    # Still running after all the bad input, and still going: its loop counter moves on.
    assert _state(cell, background) == ex.OPERATION_STATE_RUNNING
    ticks = bb.GetValueRequest(operation=background, key="ticks")
    before = cell.board.GetValue(ticks).value
    watch = cell.ops.WatchOperation(ex.WatchOperationRequest(name=background), timeout=60)
    for event in watch:  # each finished tick is followed by the counter's next value
        finished = event.node_name == "tick" and event.new_state == S.NODE_STATE_SUCCEEDED
        if finished and cell.board.GetValue(ticks).value != before:
            watch.cancel()
            break
    else:
        raise AssertionError("the background operation ended before it was cancelled")
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=background))
    done = cell.ops.WaitOperation(ex.WaitOperationRequest(name=background), timeout=30)
    assert done.done
    assert _state(cell, background) == ex.OPERATION_STATE_CANCELED
    events = list(cell.ops.WatchOperation(ex.WatchOperationRequest(name=background)))
    assert [e.sequence for e in events] == list(range(1, len(events) + 1))
    assert not [e for e in events if e.new_state == S.NODE_STATE_FAILED]


def test_skill_server_down_fails_the_task_with_unavailable() -> None:
    from tests.support.processes import executive_argv, skill_server_argv, started

    with (
        started(skill_server_argv()) as skills,
        started(executive_argv(skills.address, extra=["--no-world"])) as executive,
        grpc.insecure_channel(executive.address) as channel,
    ):
        from btexec.v1 import executive_pb2_grpc

        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        skills.stop()
        op = ops.CreateOperation(
            ex.CreateOperationRequest(behavior_tree=tree(task(Counter(), "noop", name="orphan")))
        )
        ops.StartOperation(ex.StartOperationRequest(name=op.name))
        done = ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=30)
        failure = ex.NodeFailure()
        assert done.error.details[0].Unpack(failure)
        assert failure.failure_reason == R.FAILURE_REASON_SKILL_UNAVAILABLE
        assert skills.address in failure.failure_message
        # The executive still serves: a tree without skills runs.
        fine = ops.CreateOperation(
            ex.CreateOperationRequest(behavior_tree=tree(bt.Node(id=1, sequence=bt.SequenceNode())))
        )
        ops.StartOperation(ex.StartOperationRequest(name=fine.name))
        assert ops.WaitOperation(ex.WaitOperationRequest(name=fine.name), timeout=10).response


def test_a_max_depth_protobuf_cannot_decode_is_refused_at_start_up() -> None:
    """--max-depth above 47 could never be reached (protobuf decodes no deeper request)."""
    import subprocess

    from tests.support.processes import BTEXEC

    done = subprocess.run(
        [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", ":memory:", "--max-depth", "48"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    errors = [line for line in done.stderr.splitlines() if "--max-depth" in line]
    assert errors == [
        "btexec serve: argument --max-depth: at most 47 (protobuf decodes no deeper request), "
        "got 48 (see btexec serve --help)"
    ], done.stderr
    assert "listening" not in done.stdout
