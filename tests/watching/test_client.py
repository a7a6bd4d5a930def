"""The Python client follows operations on WatchOperationBatches, or on WatchOperation when
the executive has no batch stream (tried once per connection), with the same events in the
same order, the same errors, timeouts and cancellation either way (btexec.client.watching)."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import grpc
import pytest
from btexec.client import NotFound, OperationState, Solution, Timeout, connect
from btexec.client.connection import Connection
from btexec.client.descriptors import ProtoRegistry
from btexec.client.operation import Operation
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2

from tests.support.processes import ServerProcess
from tests.watching.conftest import expected_watches, per_event
from tests.watching.proxy import BATCHES, RecordingProxy


@pytest.fixture
def solution(proxy: RecordingProxy) -> Iterator[Solution]:
    with connect(proxy.address) as solution:
        yield solution


@pytest.fixture
def connection(proxy: RecordingProxy) -> Iterator[Connection]:
    with grpc.insecure_channel(proxy.address) as channel:
        yield Connection.on(channel, ProtoRegistry())


def test_wait_and_history_see_every_event_in_order(
    solution: Solution,
    proxy: RecordingProxy,
    executive: ServerProcess,
    capsys: pytest.CaptureFixture[str],
) -> None:
    skills = solution.skills
    first = solution.executive.run([skills.echo(text="a"), skills.echo(text="b")])
    second = solution.executive.run_async(skills.noop())
    second.wait(timeout=60, show_progress=True)
    history = first.history()
    for operation in (first, second):
        assert operation.state is OperationState.SUCCEEDED
        assert operation.events == per_event(executive.address, operation.name)
    assert history == first.events
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(second.events) and lines[-1].endswith("operation SUCCEEDED")
    assert proxy.watches() == expected_watches(proxy, 3)  # a fallback is learnt once


def test_a_replay_up_to_an_event_reads_the_same_events(
    solution: Solution, proxy: RecordingProxy, executive: ServerProcess
) -> None:
    operation = solution.executive.run(solution.skills.echo(text="r"))
    events = per_event(executive.address, operation.name)
    middle = events[len(events) // 2].sequence
    assert operation.history(middle) == events[: len(events) // 2 + 1]
    assert operation.replay(middle).sequence == middle
    assert proxy.watches() == expected_watches(proxy, 3)  # run, history, replay


def test_an_unknown_operation_is_not_found_either_way(connection: Connection) -> None:
    operation = Operation(connection, operations_pb2.Operation(name="operations/nope"))
    with pytest.raises(NotFound, match=r"^WatchOperation: NOT_FOUND: .*nope"):
        operation.history()


def test_a_wait_past_its_timeout_raises_timeout_and_leaves_it_running(
    solution: Solution, proxy: RecordingProxy
) -> None:
    operation = solution.executive.run_async(solution.skills.sleep(seconds=600))
    try:
        with pytest.raises(Timeout, match="did not end in time"):
            operation.wait(timeout=1)
        assert operation.update().state is OperationState.RUNNING
    finally:
        operation.cancel(wait=False)
    assert "WatchOperationBatches" in proxy.watches()


def test_a_cancelled_stream_raises_cancelled(
    connection: Connection, solution: Solution, proxy: RecordingProxy
) -> None:
    """cancel() from another thread stops a stream that waits for events, as it stopped a
    WatchOperation call: the reader gets CANCELLED."""
    operation = solution.executive.run_async(solution.skills.sleep(seconds=600))
    try:
        stream = connection.watching.events(operation.name)
        seen: list[ex.NodeStateEvent] = []
        first = threading.Event()
        outcome: list[BaseException] = []

        def read() -> None:
            try:
                for event in stream:
                    seen.append(event)
                    first.set()
            except grpc.RpcError as error:
                outcome.append(error)
            first.set()

        reader = threading.Thread(target=read)
        reader.start()
        assert first.wait(60)  # the stream is open and delivering
        stream.cancel()
        reader.join(60)
        assert not reader.is_alive()
        assert seen and seen[0].sequence == 1
        assert [error.code() for error in outcome] == [grpc.StatusCode.CANCELLED]  # type: ignore[attr-defined]
        assert stream.batched is (BATCHES not in proxy.refused)
    finally:
        operation.cancel(wait=False)
