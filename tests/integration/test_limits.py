"""What a client may pile up, against a real executive: each limit is hit, named, and the
rest of the executive is untouched; finished operations beyond --keep-in-memory are
answered from the record.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from btexec.client.blackboard import Blackboard
from btexec.client.descriptors import ProtoRegistry
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc, diagnostics_pb2, diagnostics_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.support.loop_lag import LOOP_LAG_LIMIT, loop_figures_sync, loop_lag_max_sync
from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started
from tests.surfaces.cli_support import btexec

from .trees import Counter, echo, seq, task, tree

BIG = 16 * 1024 * 1024  # the test client's own message limits: never the one under test


@pytest.fixture(scope="module")
def skills() -> Iterator[ServerProcess]:
    with started(skill_server_argv()) as server:
        yield server


Executive = Callable[..., "Stubs"]


class Stubs:
    def __init__(self, channel: grpc.Channel, address: str) -> None:
        self.channel = channel
        self.channel_address = address
        self.ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        self.board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
        self.diagnostics = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)

    def create(self, root: bt.Node) -> str:
        request = ex.CreateOperationRequest(behavior_tree=tree(root))
        return str(self.ops.CreateOperation(request).name)

    def run(self, root: bt.Node) -> str:
        name = self.create(root)
        self.ops.StartOperation(ex.StartOperationRequest(name=name))
        assert self.ops.WaitOperation(ex.WaitOperationRequest(name=name), timeout=30).done
        return name

    def diagnose(self) -> diagnostics_pb2.Diagnostics:
        return self.diagnostics.GetDiagnostics(diagnostics_pb2.GetDiagnosticsRequest())

    def until(self, what: str, holds: Callable[[diagnostics_pb2.Diagnostics], bool]) -> None:
        """Wait for the executive to report a state (no fixed sleeps)."""
        deadline = time.monotonic() + 10
        while not holds(self.diagnose()):
            assert time.monotonic() < deadline, f"the executive never reported {what}"
            time.sleep(0.01)

    def healthy(self) -> bool:
        health = health_pb2_grpc.HealthStub(self.channel)
        status = health.Check(health_pb2.HealthCheckRequest(), timeout=5).status
        return bool(status == health_pb2.HealthCheckResponse.SERVING)


@pytest.fixture
def executive(skills: ServerProcess, tmp_path: Path) -> Iterator[Executive]:
    """Start an executive with extra flags (SQLite record in tmp_path); stopped after."""
    stack: list[tuple[object, grpc.Channel]] = []

    def start(*flags: str) -> Stubs:
        argv = executive_argv(
            skills.address, extra=["--no-world", "--db", str(tmp_path / "record.db"), *flags]
        )
        server = started(argv)
        process = server.__enter__()
        options = [
            ("grpc.max_send_message_length", BIG),
            ("grpc.max_receive_message_length", BIG),
        ]
        channel = grpc.insecure_channel(process.address, options=options)
        stack.append((server, channel))
        return Stubs(channel, process.address)

    yield start
    for server, channel in stack:
        channel.close()
        server.__exit__(None, None, None)  # type: ignore[attr-defined]


def _exhausted(error: grpc.RpcError, flag: str) -> None:
    assert error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED, error
    assert flag in str(error.details()), error.details()


def sleeper(ids: Counter, seconds: float = 30.0) -> bt.Node:
    return task(ids, "sleep", basic_pb2.SleepParams(seconds=seconds))


def test_live_operations_past_the_limit_are_refused_naming_it(executive: Executive) -> None:
    cell = executive("--max-live-operations", "3")
    ids = Counter()
    accepted = cell.create(sleeper(ids))
    running = cell.create(sleeper(ids))
    cell.ops.StartOperation(ex.StartOperationRequest(name=running))
    finished = cell.run(task(ids, "noop"))  # a finished one does not count
    held = cell.create(sleeper(ids))
    with pytest.raises(grpc.RpcError) as refused:
        cell.create(task(ids, "noop"))
    _exhausted(refused.value, "--max-live-operations 3")
    # The others are untouched: readable, controllable, and health answers.
    assert cell.ops.GetOperation(ex.GetOperationRequest(name=finished)).done
    cell.ops.StartOperation(ex.StartOperationRequest(name=accepted))
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=running))
    assert cell.ops.WaitOperation(ex.WaitOperationRequest(name=running), timeout=10).done
    assert cell.healthy()
    # One ended: there is room again.
    cell.create(task(ids, "noop"))
    with pytest.raises(grpc.RpcError) as again:
        cell.create(task(ids, "noop"))
    _exhausted(again.value, "--max-live-operations")
    cell.ops.DeleteOperation(ex.DeleteOperationRequest(name=held))
    cell.create(task(ids, "noop"))


def _noops(count: int) -> bt.Node:
    """A Sequence of count - 1 noop Tasks: count nodes."""
    ids = Counter()
    return seq(ids, *[task(ids, "noop") for _ in range(count - 1)])


def test_live_nodes_past_the_limit_are_refused_naming_it(executive: Executive) -> None:
    cell = executive("--max-live-nodes", "50")
    noops = _noops
    first = cell.create(noops(30))
    with pytest.raises(grpc.RpcError) as refused:
        cell.create(noops(30))
    _exhausted(refused.value, "--max-live-nodes 50")
    assert "30" in str(refused.value.details())
    cell.create(noops(20))  # 50 in all: at the limit, not past it
    cell.ops.StartOperation(ex.StartOperationRequest(name=first))
    assert cell.ops.WaitOperation(ex.WaitOperationRequest(name=first), timeout=10).done
    cell.create(noops(30))  # the finished one's nodes no longer count
    assert cell.healthy()


def _tree_of_bytes(size: int) -> bt.Node:
    ids = Counter()
    return seq(ids, task(ids, "echo", echo(text="x" * size)))


def test_tree_bytes_past_the_limit_are_refused_naming_it(executive: Executive) -> None:
    cell = executive("--max-tree-bytes", "20000")
    cell.create(_tree_of_bytes(19_000))
    with pytest.raises(grpc.RpcError) as refused:
        cell.create(_tree_of_bytes(21_000))
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    details = str(refused.value.details())
    assert "--max-tree-bytes" in details and "20000" in details, details
    # Far larger than any request the executive accepts: gRPC refuses it before parsing.
    with pytest.raises(grpc.RpcError) as huge:
        cell.create(_tree_of_bytes(6 * 1024 * 1024))
    assert huge.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert cell.healthy()
    cell.create(_tree_of_bytes(100))


def test_watchers_past_the_limits_are_refused_naming_them(executive: Executive) -> None:
    cell = executive("--max-watchers", "3", "--max-watchers-per-operation", "2")
    ids = Counter()
    first, second = cell.create(sleeper(ids)), cell.create(sleeper(ids))
    for name in (first, second):
        cell.ops.StartOperation(ex.StartOperationRequest(name=name))

    def watch(name: str) -> Any:  # a stream: an iterator and a grpc.Call
        stream = cell.ops.WatchOperation(ex.WatchOperationRequest(name=name))
        next(stream)  # the stream is open on the executive once an event came
        return stream

    def refused(name: str, flag: str) -> None:
        with pytest.raises(grpc.RpcError) as error:
            watch(name)
        _exhausted(error.value, flag)

    streams = [watch(first), watch(first)]
    refused(first, "--max-watchers-per-operation 2")
    streams.append(watch(second))
    refused(second, "--max-watchers 3")
    assert cell.diagnose().watchers == 3
    # Open streams are untouched; a closed one frees its slot.
    assert cell.ops.GetOperation(ex.GetOperationRequest(name=first)).name == first
    streams[0].cancel()
    cell.until("2 watchers", lambda d: d.watchers == 2)
    streams.append(watch(second))
    for name in (first, second):
        cell.ops.CancelOperation(ex.CancelOperationRequest(name=name))
    cell.until("no watchers once the operations ended", lambda d: d.watchers <= 1)


def test_forgotten_operations_are_read_back_from_the_record(executive: Executive) -> None:
    cell = executive("--keep-in-memory", "2")
    ids = Counter()
    names = [cell.run(task(ids, "echo", echo(text=f"run {i}"), key="said")) for i in range(5)]
    cell.until("2 operations in memory", lambda d: d.operations_in_memory == 2)
    oldest = names[0]
    got = cell.ops.GetOperation(ex.GetOperationRequest(name=oldest))
    metadata = ex.RunMetadata()
    got.metadata.Unpack(metadata)
    assert got.done and metadata.state == ex.OPERATION_STATE_SUCCEEDED
    assert metadata.behavior_tree.root.state == bt.NodeState.NODE_STATE_SUCCEEDED
    assert cell.ops.WaitOperation(ex.WaitOperationRequest(name=oldest), timeout=5).done
    events = list(cell.ops.WatchOperation(ex.WatchOperationRequest(name=oldest), timeout=5))
    assert events and events[-1].operation_state == ex.OPERATION_STATE_SUCCEEDED
    assert [e.sequence for e in events] == list(range(events[0].sequence, events[-1].sequence + 1))
    listed = cell.ops.ListOperations(ex.ListOperationsRequest()).operations
    assert [op.name for op in listed] == names and all(op.done for op in listed)
    value = cell.board.GetValue(bb.GetValueRequest(operation=oldest, key="said"))
    result = basic_pb2.EchoResult()
    value.value.Unpack(result)
    assert result.text == "run 0"
    keys = cell.board.ListValues(bb.ListValuesRequest(operation=oldest))
    assert [v.key for v in keys.values] == ["said"]
    evaluated = cell.board.Evaluate(
        bb.EvaluateRequest(operation=oldest, cel_expression="said.text")
    )
    assert evaluated.value.string_value == "run 0"
    with pytest.raises(grpc.RpcError) as rerun:
        cell.ops.StartOperation(ex.StartOperationRequest(name=oldest, rerun=True))
    assert rerun.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "--keep-in-memory" in str(rerun.value.details())
    cell.ops.DeleteOperation(ex.DeleteOperationRequest(name=oldest))
    with pytest.raises(grpc.RpcError) as gone:
        cell.ops.GetOperation(ex.GetOperationRequest(name=oldest))
    assert gone.value.code() == grpc.StatusCode.NOT_FOUND
    # The newest are still in memory: a finished one there takes blackboard writes.
    value_any = any_pb2.Any()
    value_any.Pack(wrappers_pb2.Int64Value(value=7))
    cell.board.UpdateValue(bb.UpdateValueRequest(operation=names[-1], key="n", value=value_any))


def _put(cell: Stubs, operation: str, key: str, text: str) -> None:
    value = any_pb2.Any()
    value.Pack(wrappers_pb2.StringValue(value=text))
    cell.board.UpdateValue(bb.UpdateValueRequest(operation=operation, key=key, value=value))


def _pages(cell: Stubs, operation: str, **request: object) -> list[list[bb.BlackboardValue]]:
    pages, token = [], ""
    while True:
        answer = cell.board.ListValues(
            bb.ListValuesRequest(operation=operation, page_token=token, **request)  # type: ignore[arg-type]
        )
        pages.append(list(answer.values))
        token = answer.next_page_token
        if not token:
            return pages


def test_list_values_comes_in_pages_the_client_and_cli_read_whole(
    executive: Executive,
) -> None:
    cell = executive()
    ids = Counter()
    name = cell.run(task(ids, "noop"))
    small = [f"k{i:03d}" for i in range(250)]
    for key in small:
        _put(cell, name, key, key)
    large = [f"z{i}" for i in range(5)]
    for key in large:
        _put(cell, name, key, "v" * 400_000)
    everything = sorted(small + large)
    # Default page size (100), an explicit one, and the byte cap (about 1 MiB per page).
    default = _pages(cell, name)
    assert [len(p) for p in default] == [100, 100, 55]
    assert [v.key for p in default for v in p] == everything
    assert all(not v.HasField("value") for p in default for v in p)
    sized = _pages(cell, name, page_size=7)
    assert max(len(p) for p in sized) == 7 and [v.key for p in sized for v in p] == everything
    valued = _pages(cell, name, include_values=True, page_size=1000)
    assert [v.key for p in valued for v in p] == everything
    assert all(sum(v.ByteSize() for v in p) <= 1024 * 1024 for p in valued)
    assert [len(p) for p in valued] == [252, 2, 1]  # 400 KB values: two to a page
    with pytest.raises(grpc.RpcError) as negative:
        cell.board.ListValues(bb.ListValuesRequest(operation=name, page_size=-1))
    assert negative.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    # The client library and `btexec blackboard OP` read every page.
    board = Blackboard(cell.board, name, ProtoRegistry(), 30.0)
    assert board.keys() == everything
    address = cell.channel_address
    shown = btexec(address, "blackboard", name)
    assert shown.status == 0, shown.stderr
    assert sorted(json.loads(shown.stdout)) == everything


def _large(nodes: int) -> bt.Node:
    """A Sequence: a long sleep first (the operation stays running), then noops."""
    ids = Counter()
    return seq(ids, sleeper(ids), *[task(ids, "noop") for _ in range(nodes - 2)])


def test_list_operations_over_large_live_trees_keeps_the_loop_free(
    executive: Executive,
) -> None:
    cell = executive()
    names = [cell.create(_large(30_000)) for _ in range(3)]
    cell.ops.StartOperation(ex.StartOperationRequest(name=names[0]))
    loop_lag_max_sync(cell.channel_address, reset=True)
    for _ in range(3):
        listed = cell.ops.ListOperations(ex.ListOperationsRequest(), timeout=30).operations
        assert [op.name for op in listed] == names
    loop = loop_figures_sync(cell.channel_address)
    print(loop)
    assert loop.hold <= LOOP_LAG_LIMIT, loop
    metadata = ex.RunMetadata()
    listed[0].metadata.Unpack(metadata)
    assert metadata.state == ex.OPERATION_STATE_RUNNING
    assert metadata.behavior_tree.name == "test" and not metadata.behavior_tree.HasField("root")
    whole = ex.RunMetadata()
    cell.ops.GetOperation(ex.GetOperationRequest(name=names[0])).metadata.Unpack(whole)
    assert len(whole.behavior_tree.root.sequence.children) == 29_999


def test_a_refused_large_tree_leaves_no_memory_behind(executive: Executive) -> None:
    cell = executive("--max-nodes", "50000")
    too_many = tree(_noops(50_001))
    request = ex.CreateOperationRequest(behavior_tree=too_many)

    def refuse() -> None:
        with pytest.raises(grpc.RpcError) as refused:
            cell.ops.CreateOperation(request, timeout=60)
        assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "--max-nodes" in str(refused.value.details())

    refuse()  # the first refusal warms up code paths and gRPC's buffers
    before = cell.diagnose().rss_bytes
    for _ in range(3):
        refuse()
    grown = (cell.diagnose().rss_bytes - before) / 1e6
    print(f"RSS after 3 refused 50,001-node trees: {grown:+.1f} MB")
    assert grown < 10  # compiled up to the limit (no count first, no trim), they left 30 MB
    assert cell.healthy()
