"""The PostgreSQL server goes away under a running executive, and comes back.

Within --db-outage-limit the executive rides it out: its trees keep running, their events
wait unseen, and once the server is back every one is committed, in order, none lost; a
watcher sees the whole run. Past the limit the running operation fails with the reason, and
new operations work again once the server is back. Each test stops and restarts its own
cluster (tests/support/postgres.py), never the session's.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.server.store.fleet_query import FleetReader
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2

from tests.fleet.fleet import cell_argv
from tests.store.test_restart import Client, Ids, echo, metadata, task
from tests.support.postgres import PostgresServer, postgres_cluster
from tests.support.processes import ServerProcess, started

OUTAGE_SECONDS = 2.0
"""How long the database stays down: the scenario (an outage of this length), not a wait for
something to happen; what the test checks is what the executive did meanwhile."""


@pytest.fixture
def own_server() -> Iterator[PostgresServer]:
    with postgres_cluster() as server:
        yield server


def sleeps(ids: Ids, times: int, seconds: float) -> bt.Node:
    """A Loop of short sleep skill calls: a run that lasts, with events all along."""
    loop = bt.LoopNode(max_times=times)
    loop.do.CopyFrom(task(ids, "sleep", basic_pb2.SleepParams(seconds=seconds), name="nap"))
    return bt.Node(id=ids(), name="naps", loop=loop)


class Watcher:
    """WatchOperation from the start in a thread: every event, and the error it ended with."""

    def __init__(self, client: Client, name: str) -> None:
        self.events: list[ex.NodeStateEvent] = []
        self.error: grpc.RpcError | None = None
        self.some = threading.Event()
        self._stream = client.ops.WatchOperation(ex.WatchOperationRequest(name=name))
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            for event in self._stream:
                self.events.append(event)
                if len(self.events) >= 10:
                    self.some.set()
        except grpc.RpcError as error:
            self.error = error

    def join(self) -> None:
        self.thread.join(60)
        assert not self.thread.is_alive()


def wait_done(client: Client, name: str) -> ex.RunMetadata:
    request = ex.WaitOperationRequest(name=name)
    request.timeout.FromSeconds(60)
    done = client.ops.WaitOperation(request, timeout=70)
    assert done.done, done
    return metadata(done)


def run_once_reconnected(client: Client, root: bt.Node) -> operations_pb2.Operation:
    deadline = time.monotonic() + 30
    while True:
        try:
            return client.run(root)
        except grpc.RpcError as error:
            if "unreachable for" not in (error.details() or "") or time.monotonic() > deadline:
                raise
        time.sleep(0.1)


def test_a_database_restart_mid_run_loses_no_committed_event(
    own_server: PostgresServer, skills: ServerProcess
) -> None:
    url = own_server.create_database()
    ids = Ids()
    argv = cell_argv(url, "cell-a", skills.address, "--db-outage-limit", "60")
    with started(argv) as executive:
        client = Client(executive.address)
        try:
            name = client.create(sleeps(ids, 150, 0.02))
            watcher = Watcher(client, name)
            client.ops.StartOperation(ex.StartOperationRequest(name=name))
            assert watcher.some.wait(30), watcher.events
            seen_before = list(watcher.events)

            own_server.stop("fast")  # every connection is closed under the executive
            down_from = time.time_ns()
            time.sleep(OUTAGE_SECONDS)
            down_until = time.time_ns()
            own_server.start()  # same port, same data

            final = wait_done(client, name)
            assert final.state == ex.OPERATION_STATE_SUCCEEDED, final
            watcher.join()
            assert watcher.error is None, watcher.error

            stored = client.events(name)
            assert [e.sequence for e in stored] == list(range(1, len(stored) + 1))
            assert stored[: len(seen_before)] == seen_before  # nothing committed was lost
            assert watcher.events == stored  # the watcher saw the whole run, in order
            assert final.last_sequence == stored[-1].sequence
            naps = [e for e in stored if e.node_name == "nap" and e.new_state == 4]
            assert len(naps) == 150
            # The tree kept running while the database was away: naps ended meanwhile.
            assert any(down_from < e.time.ToNanoseconds() < down_until for e in naps), (
                "no node ran while the record was unreachable"
            )

            # The record itself holds every event, read without the executive.
            with FleetReader(url) as reader:
                assert [e.sequence for e in reader.events(name)] == [e.sequence for e in stored]
                (row,) = reader.operations("cell-a")
                assert row.state == ex.OPERATION_STATE_SUCCEEDED
            output = "".join(executive.output)
            assert "lost the connection to the record" in output, output
            assert "is reachable again after" in output, output

            after = client.run(echo(ids, "after the outage", "said"))
            assert metadata(after).state == ex.OPERATION_STATE_SUCCEEDED
        finally:
            client.close()


def test_past_the_outage_limit_the_running_operation_fails_with_the_reason(
    own_server: PostgresServer, skills: ServerProcess
) -> None:
    url = own_server.create_database()
    ids = Ids()
    argv = cell_argv(url, "cell-a", skills.address, "--db-outage-limit", "1")
    with started(argv) as executive:
        client = Client(executive.address)
        try:
            name = client.create(sleeps(ids, 100_000, 0.02))
            watcher = Watcher(client, name)
            client.ops.StartOperation(ex.StartOperationRequest(name=name))
            assert watcher.some.wait(30), watcher.events
            committed_before = list(watcher.events)

            own_server.stop("fast")
            watcher.join()  # the run fails once the bound is passed: the stream ends
            assert watcher.error is not None
            message = watcher.error.details() or ""
            assert "has been unreachable for" in message, message
            assert "more than --db-outage-limit 1 s" in message, message
            assert watcher.events[: len(committed_before)] == committed_before

            own_server.start()
            # New operations are recorded again once the executive has reconnected (it tries
            # again at most RETRY_MOST s apart; until then a write is refused at once, with
            # the reason): polled for, bounded.
            after = run_once_reconnected(client, echo(ids, "after the outage", "said"))
            assert metadata(after).state == ex.OPERATION_STATE_SUCCEEDED

            # The failed one ends in the record too, saying why; its committed events stay.
            with FleetReader(url) as reader:
                rows = {op.operation_id: op for op in reader.operations("cell-a")}
                failed = rows[name.removeprefix("operations/")]
                assert failed.state == ex.OPERATION_STATE_FAILED
                assert "unreachable" in (failed.failure_message or "")
                stored = reader.events(name)
            assert [e.sequence for e in stored] == list(range(1, len(stored) + 1))
            assert stored[-1].operation_state == ex.OPERATION_STATE_FAILED
            # The executive itself answers for it as it does after any lost record: DATA_LOSS,
            # with the reason (its in-memory end was never recorded by it).
            with pytest.raises(grpc.RpcError) as lost:
                client.get(name)
            assert lost.value.code() == grpc.StatusCode.DATA_LOSS
            assert "unreachable for" in (lost.value.details() or "")
        finally:
            client.close()
