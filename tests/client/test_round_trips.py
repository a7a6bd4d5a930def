"""run() in two calls: CreateOperation with start (no StartOperation), and a watch whose last
message is the operation as it ended (with_operation: no GetOperation). Against an executive
older than those fields (a proxy clears them from the requests, as such an executive would
ignore them) the client makes the four calls it always made. Either way it sees every event,
the same end, the same failure text and the same step-wise suspension; and the executive
refuses a bad execution_mode on create before it creates anything."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Iterator

import grpc
import pytest
from btexec.client import BT, ExecutionFailed, OperationState, Solution, connect
from btexec.client.states import NodeState
from btexec.client.tree import as_tree
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc
from google.longrunning import operations_pb2

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started
from tests.watching.conftest import per_event
from tests.watching.proxy import Context, Forward, RecordingProxy

SERVICE = "/btexec.v1.ExecutiveService/"
UNKNOWN_MODE = ex.ExecutionMode.ValueType(99)


def _without_start(raw: bytes) -> bytes:
    request = ex.CreateOperationRequest.FromString(raw)
    request.ClearField("start")
    request.ClearField("execution_mode")
    return request.SerializeToString()


def _without_operation(raw: bytes) -> bytes:
    request = ex.WatchOperationBatchesRequest.FromString(raw)
    request.ClearField("with_operation")
    return request.SerializeToString()


# What an executive older than the fields never reads.
NEWER_FIELDS: dict[str, Callable[[bytes], bytes]] = {
    SERVICE + "CreateOperation": _without_start,
    SERVICE + "WatchOperationBatches": _without_operation,
}


class OlderExecutiveProxy(RecordingProxy):
    """The recording proxy, clearing the newer fields from the requests it forwards."""

    def _forwarding(self, method: str) -> Forward:
        forward = super()._forwarding(method)
        clear = NEWER_FIELDS.get(method)
        if clear is None:
            return forward

        async def older(requests: AsyncIterator[bytes], context: Context) -> AsyncIterator[bytes]:
            async def cleared() -> AsyncIterator[bytes]:
                async for raw in requests:
                    yield clear(raw)

            async for response in forward(cleared(), context):
                yield response

        return older


@pytest.fixture(scope="module")
def executive() -> Iterator[ServerProcess]:
    with (
        started(skill_server_argv()) as skill_server,
        started(executive_argv(skill_server.address, extra=["--no-world"])) as server,
    ):
        yield server


@pytest.fixture(params=["current executive", "older executive"])
def proxy(request: pytest.FixtureRequest, executive: ServerProcess) -> Iterator[RecordingProxy]:
    proxy = (
        OlderExecutiveProxy(executive.address)
        if request.param == "older executive"
        else RecordingProxy(executive.address)
    )
    proxy.start()
    try:
        yield proxy
    finally:
        proxy.close()


@pytest.fixture
def solution(proxy: RecordingProxy) -> Iterator[Solution]:
    with connect(proxy.address) as solution:
        proxy.methods.clear()  # the catalog's calls on connecting
        yield solution


def _calls(proxy: RecordingProxy) -> list[str]:
    return [method.rsplit("/", 1)[-1] for method in proxy.methods]


def _get(address: str, name: str) -> operations_pb2.Operation:
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        return stub.GetOperation(ex.GetOperationRequest(name=name), timeout=60)


def test_run_sees_every_event_and_ends_as_get_operation_says(
    solution: Solution, proxy: RecordingProxy, executive: ServerProcess
) -> None:
    skills = solution.skills
    operation = solution.executive.run([skills.echo(text="a"), skills.echo(text="b")])
    assert operation.state is OperationState.SUCCEEDED
    assert operation.events == per_event(executive.address, operation.name)
    assert operation.proto == _get(executive.address, operation.name)
    assert {NodeState(node.state) for _, node in operation.nodes()} == {NodeState.SUCCEEDED}
    if isinstance(proxy, OlderExecutiveProxy):
        expected = ["CreateOperation", "StartOperation", "WatchOperationBatches", "GetOperation"]
    else:
        expected = ["CreateOperation", "WatchOperationBatches"]
    assert _calls(proxy) == expected


def test_a_failure_names_its_node_either_way(solution: Solution, executive: ServerProcess) -> None:
    failing = solution.skills.fail(message="boom", code=7)
    text = r"at node 'fail' \(id \d+, tree \w+\): SKILL_ERROR: .*\(code 7\): boom$"
    with pytest.raises(ExecutionFailed, match=text) as caught:
        solution.executive.run(BT.Sequence([solution.skills.noop(), failing]))
    operation = caught.value.operation
    assert operation.state is OperationState.FAILED
    assert operation.events == per_event(executive.address, operation.name)
    assert operation.failure is not None and "boom" in operation.failure.failure_message


def test_step_wise_suspends_before_the_first_node_either_way(solution: Solution) -> None:
    operation = solution.executive.run_async(solution.skills.noop(), step_wise=True)
    try:
        assert operation.wait(timeout=60).state is OperationState.SUSPENDED
    finally:
        operation.cancel(timeout=60)
    assert operation.state is OperationState.CANCELED


def test_create_with_start_refuses_an_unknown_mode_and_creates_nothing(
    executive: ServerProcess,
) -> None:
    with grpc.insecure_channel(executive.address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        before = stub.ListOperations(ex.ListOperationsRequest(page_size=1000), timeout=60)
        with connect(executive.address) as solution:
            tree = as_tree(solution.skills.noop(), "test").proto()
        request = ex.CreateOperationRequest(
            behavior_tree=tree, start=True, execution_mode=UNKNOWN_MODE
        )
        with pytest.raises(grpc.RpcError) as caught:
            stub.CreateOperation(request, timeout=60)
        after = stub.ListOperations(ex.ListOperationsRequest(page_size=1000), timeout=60)
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "execution_mode: unknown mode 99" in (caught.value.details() or "")
    assert len(after.operations) == len(before.operations)


def test_a_watch_with_operation_ends_with_it_alone(executive: ServerProcess) -> None:
    with connect(executive.address) as solution:
        name = solution.executive.run(solution.skills.noop()).name
    with grpc.insecure_channel(executive.address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = ex.WatchOperationBatchesRequest(name=name)
        plain = list(stub.WatchOperationBatches(request, timeout=60))
        request = ex.WatchOperationBatchesRequest(name=name, with_operation=True)
        ended = list(stub.WatchOperationBatches(request, timeout=60))
    assert all(batch.events and not batch.HasField("operation") for batch in plain)
    assert ended[:-1] == plain
    assert not ended[-1].events and ended[-1].operation == _get(executive.address, name)
