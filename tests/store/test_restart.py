"""The record across real executive processes: SIGKILL mid-run and restart, two
executives on one file, bad files and paths at start, a full disk, retention.

Every executive here runs on a file (`--db PATH`) next to the example skill server.
The read-only and full-disk cases mount a tiny tmpfs, so they need root (as the
test machine runs).
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2
from google.protobuf.message import Message

from tests.support.processes import BTEXEC, REPO, ServerProcess, skill_server_argv, started

S = bt.NodeState
RESTARTED = bt.FAILURE_REASON_EXECUTIVE_RESTARTED


def executive_argv(db: Path, skills: str, *extra: str) -> list[str]:
    return [
        BTEXEC,
        "serve",
        "--listen",
        "127.0.0.1:0",
        "--db",
        str(db),
        "--no-world",
        "--skill-server",
        skills,
        *extra,
    ]


@pytest.fixture(scope="module")
def skills() -> Iterator[ServerProcess]:
    with started(skill_server_argv()) as server:
        yield server


class Client:
    def __init__(self, address: str) -> None:
        self.channel = grpc.insecure_channel(address)
        self.ops = executive_pb2_grpc.ExecutiveServiceStub(self.channel)
        self.board = blackboard_pb2_grpc.BlackboardServiceStub(self.channel)

    def create(self, root: bt.Node) -> str:
        request = ex.CreateOperationRequest(behavior_tree=bt.BehaviorTree(name="t", root=root))
        return str(self.ops.CreateOperation(request).name)

    def run(self, root: bt.Node) -> operations_pb2.Operation:
        name = self.create(root)
        self.ops.StartOperation(ex.StartOperationRequest(name=name))
        request = ex.WaitOperationRequest(name=name)
        request.timeout.FromSeconds(30)
        done = self.ops.WaitOperation(request, timeout=40)
        assert done.done, done
        return done

    def get(self, name: str) -> operations_pb2.Operation:
        return self.ops.GetOperation(ex.GetOperationRequest(name=name))

    def events(self, name: str, after: int = 0) -> list[ex.NodeStateEvent]:
        request = ex.WatchOperationRequest(name=name, after_sequence=after)
        return list(self.ops.WatchOperation(request, timeout=30))

    def listed(self) -> list[operations_pb2.Operation]:
        return list(self.ops.ListOperations(ex.ListOperationsRequest()).operations)

    def values(self, name: str) -> list[bb.BlackboardValue]:
        request = bb.ListValuesRequest(operation=name, include_values=True)
        return list(self.board.ListValues(request).values)

    def close(self) -> None:
        self.channel.close()


def metadata(operation: operations_pb2.Operation) -> ex.RunMetadata:
    out = ex.RunMetadata()
    operation.metadata.Unpack(out)
    return out


class Ids:
    def __init__(self) -> None:
        self.last = 0

    def __call__(self) -> int:
        self.last += 1
        return self.last


def task(ids: Ids, skill: str, params: Message, key: str = "", name: str = "") -> bt.Node:
    call = bt.BehaviorCall(skill_id=skill, return_value_name=key)
    call.parameters.Pack(params)
    return bt.Node(id=ids(), name=name or skill, task=bt.TaskNode(call_behavior=call))


def seq(ids: Ids, *children: bt.Node) -> bt.Node:
    return bt.Node(id=ids(), sequence=bt.SequenceNode(children=children))


def echo(ids: Ids, text: str, key: str) -> bt.Node:
    return task(ids, "echo", basic_pb2.EchoParams(text=text, number=2.5), key=key)


def sleep(ids: Ids, seconds: float, name: str) -> bt.Node:
    return task(ids, "sleep", basic_pb2.SleepParams(seconds=seconds), name=name)


def busy_loop(ids: Ids, times: int) -> bt.Node:
    """Many events fast: a Loop of a Data node (no skill calls)."""
    write = bt.DataNode.CreateOrUpdate(blackboard_key="x", cel_expression="1")
    loop = bt.LoopNode(max_times=times)
    loop.do.CopyFrom(bt.Node(id=ids(), name="write", data=bt.DataNode(create_or_update=write)))
    return bt.Node(id=ids(), name="loop", loop=loop)


def refused(argv: list[str]) -> str:
    """Run an executive that must refuse to start; returns what it printed."""
    result = subprocess.run(
        argv, cwd=REPO, capture_output=True, text=True, timeout=60, env=dict(os.environ)
    )
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert "Traceback" not in output, output
    assert "listening on" not in output, output
    return output


@pytest.fixture
def tiny_fs(tmp_path: Path) -> Iterator[Path]:
    """A 512 KiB tmpfs (root only: the test machine runs as root)."""
    assert os.geteuid() == 0, "this test mounts a tmpfs and must run as root"
    mount = tmp_path / "tiny"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=True)


def test_sigkill_mid_run_then_restart_keeps_the_record(
    skills: ServerProcess, tmp_path: Path
) -> None:
    db = tmp_path / "record.db"
    ids = Ids()
    seen: list[ex.NodeStateEvent] = []
    sleeping = threading.Event()
    with started(executive_argv(db, skills.address)) as first:
        client = Client(first.address)
        finished = client.run(seq(ids, echo(ids, "kept", "said"), echo(ids, "also", "again")))
        assert metadata(finished).state == ex.OPERATION_STATE_SUCCEEDED
        finished_events = client.events(finished.name)
        finished_values = client.values(finished.name)
        assert [v.key for v in finished_values] == ["again", "said"]

        interrupted = client.create(
            seq(
                ids,
                echo(ids, "before", "said"),
                bt.Node(
                    id=ids(),
                    parallel=bt.ParallelNode(
                        children=[sleep(ids, 120, f"sleep {i}") for i in range(3)]
                    ),
                ),
            )
        )
        stream = client.ops.WatchOperation(ex.WatchOperationRequest(name=interrupted))

        def watch() -> None:
            running: set[str] = set()
            try:
                for event in stream:
                    seen.append(event)
                    if (
                        event.node_name.startswith("sleep")
                        and event.new_state == S.NODE_STATE_RUNNING
                    ):
                        running.add(event.node_name)
                        if len(running) == 3:
                            sleeping.set()
            except grpc.RpcError:
                pass  # the executive was killed under the stream

        watcher = threading.Thread(target=watch)
        watcher.start()
        client.ops.StartOperation(ex.StartOperationRequest(name=interrupted))
        assert sleeping.wait(30), [e.node_name for e in seen]
        first.process.kill()  # SIGKILL: no cleanup of any kind
        first.process.wait(10)
        watcher.join(30)
        client.close()
    assert not watcher.is_alive()
    received = list(seen)

    with started(executive_argv(db, skills.address)) as second:
        client = Client(second.address)
        try:
            # The finished operation is exactly as it was: record, events, blackboard.
            assert client.get(finished.name) == finished
            assert client.events(finished.name) == finished_events
            assert client.values(finished.name) == finished_values

            # The interrupted one kept its blackboard as of its last checkpoint.
            assert [v.key for v in client.values(interrupted)] == ["said"]

            # The interrupted one failed "executive restarted".
            after = client.get(interrupted)
            assert after.done and metadata(after).state == ex.OPERATION_STATE_FAILED
            assert "executive restarted" in after.error.message
            failure = ex.NodeFailure()
            after.error.details[0].Unpack(failure)
            assert failure.failure_reason == RESTARTED

            # Its events: contiguous, every one a watcher saw is there, then the end.
            stored = client.events(interrupted)
            assert [e.sequence for e in stored] == list(range(1, len(stored) + 1))
            assert stored[: len(received)] == received
            assert metadata(after).last_sequence == stored[-1].sequence
            last = stored[-1]
            assert (last.operation_state, last.failure_reason, last.failure_message) == (
                ex.OPERATION_STATE_FAILED,
                RESTARTED,
                "executive restarted",
            )
            # A watcher resuming from its last event gets the rest, and the stream ends.
            resumed = client.events(interrupted, after=received[-1].sequence)
            assert resumed == stored[len(received) :]
            assert resumed and resumed[-1] == last

            assert [op.name for op in client.listed()] == [finished.name, interrupted]

            # A past operation can be read, waited on and deleted, but not run again.
            with pytest.raises(grpc.RpcError) as refused:
                client.ops.StartOperation(ex.StartOperationRequest(name=interrupted, rerun=True))
            assert refused.value.code() == grpc.StatusCode.FAILED_PRECONDITION
            assert "before the executive restarted" in refused.value.details()
            assert client.ops.WaitOperation(ex.WaitOperationRequest(name=interrupted)).done
            client.ops.DeleteOperation(ex.DeleteOperationRequest(name=interrupted))
            with pytest.raises(grpc.RpcError) as gone:
                client.get(interrupted)
            assert gone.value.code() == grpc.StatusCode.NOT_FOUND
        finally:
            client.close()


def test_a_second_executive_on_the_same_file_refuses_to_start(
    skills: ServerProcess, tmp_path: Path
) -> None:
    db = tmp_path / "record.db"
    ids = Ids()
    with started(executive_argv(db, skills.address)) as first:
        output = refused(executive_argv(db, skills.address))
        assert f"{db} is in use by another executive (pid {first.process.pid}" in output
        client = Client(first.address)
        done = client.run(echo(ids, "still fine", "said"))  # the first one is untouched
        client.close()
        assert metadata(done).state == ex.OPERATION_STATE_SUCCEEDED
    with started(executive_argv(db, skills.address)) as second:  # free once the first is gone
        client = Client(second.address)
        assert client.get(done.name) == done
        client.close()


def _garbage(db: Path) -> None:
    db.write_bytes(b"meeting notes, definitely not a database\n" * 100)


def _foreign(db: Path) -> None:
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE invoices (n INTEGER)")
    conn.commit()
    conn.close()


def _newer(db: Path) -> None:
    from btexec.server.store.sqlite import SqliteStore

    SqliteStore(db).close()
    conn = sqlite3.connect(db)
    conn.execute("PRAGMA user_version = 7")
    conn.close()


def _damaged(db: Path) -> None:
    from btexec.server.store.sqlite import SqliteStore

    from .conftest import events, record

    store = SqliteStore(db)
    for index in range(20):
        store.save_operation(record(f"op{index}", ex.OPERATION_STATE_SUCCEEDED))
        store.append_events(events(f"op{index}", 1, 300))
    store.close()
    with open(db, "r+b") as handle:
        handle.seek(4 * 4096)
        handle.write(b"\xff" * 64)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (_garbage, "is not a btexec record (not an SQLite database: it starts with b'meeting "),
        (_foreign, "is an SQLite database but not a btexec record (application_id 0x0, tables: "),
        (_newer, "was written by a newer btexec (record schema 7; this one knows up to 3)"),
        (_damaged, "is damaged"),
    ],
    ids=["garbage", "foreign", "newer", "damaged"],
)
def test_a_file_that_is_not_a_usable_record_is_refused_at_start(
    skills: ServerProcess, tmp_path: Path, make: object, message: str
) -> None:
    db = tmp_path / "record.db"
    make(db)  # type: ignore[operator]
    before = db.read_bytes()
    output = refused(executive_argv(db, skills.address))
    assert f"btexec serve: {db} " in output and message in output, output
    assert db.read_bytes() == before  # never written into


def test_a_read_only_path_is_refused_at_start(
    skills: ServerProcess, tiny_fs: Path, tmp_path: Path
) -> None:
    db = tiny_fs / "record.db"
    with started(executive_argv(db, skills.address)):
        pass  # a good record, closed cleanly
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_fs)], check=True)
    output = refused(executive_argv(db, skills.address))
    assert f"cannot use {db} for the record: Read-only file system" in output, output
    output = refused(executive_argv(tiny_fs / "new" / "record.db", skills.address))
    assert "Read-only file system" in output, output


def test_a_full_disk_fails_the_operation_and_keeps_what_was_committed(
    skills: ServerProcess, tiny_fs: Path
) -> None:
    db = tiny_fs / "record.db"
    ids = Ids()
    with started(executive_argv(db, skills.address)) as first:
        client = Client(first.address)
        kept = client.run(seq(ids, echo(ids, "kept", "said")))
        kept_events = client.events(kept.name)
        kept_values = client.values(kept.name)
        # About 4 MB of events at once, then a skill call that is still running when the
        # write fails: the executive fails the operation and says why. It says FAILED only
        # if that end could be recorded; if the disk refuses it too, it says it cannot.
        failed = client.create(seq(ids, busy_loop(ids, 20_000), sleep(ids, 120, "sleep")))
        client.ops.StartOperation(ex.StartOperationRequest(name=failed))
        request = ex.WaitOperationRequest(name=failed)
        request.timeout.FromSeconds(30)
        try:
            answer = client.ops.WaitOperation(request, timeout=40)
            assert metadata(answer).state == ex.OPERATION_STATE_FAILED
            told = answer.error.message
        except grpc.RpcError as error:
            assert error.code() == grpc.StatusCode.DATA_LOSS, error
            told = error.details()
        assert "the executive could not record the operation" in told
        assert "database or disk is full" in told
        client.close()
        assert first.stop() == 0
    subprocess.run(["mount", "-o", "remount,size=64m", str(tiny_fs)], check=True)
    with started(executive_argv(db, skills.address)) as second:
        client = Client(second.address)
        try:
            assert client.get(kept.name) == kept
            assert client.events(kept.name) == kept_events
            assert client.values(kept.name) == kept_values
            after = client.get(failed)
            assert metadata(after).state == ex.OPERATION_STATE_FAILED
            stored = client.events(failed)
            assert [e.sequence for e in stored] == list(range(1, len(stored) + 1))
            assert stored[-1].operation_state == ex.OPERATION_STATE_FAILED
            assert metadata(after).last_sequence == stored[-1].sequence
        finally:
            client.close()


def test_retention_keeps_the_newest_operations(skills: ServerProcess, tmp_path: Path) -> None:
    db = tmp_path / "record.db"
    ids = Ids()
    with started(executive_argv(db, skills.address, "--keep-operations", "2")) as executive:
        client = Client(executive.address)
        names = [client.run(echo(ids, f"run {i}", "said")).name for i in range(4)]
        deadline = time.monotonic() + 10  # pruning runs on the writer thread after each run
        while [op.name for op in client.listed()] != names[2:]:
            assert time.monotonic() < deadline, [op.name for op in client.listed()]
            time.sleep(0.02)
        client.close()
    with started(executive_argv(db, skills.address)) as executive:  # and so after a restart
        client = Client(executive.address)
        listed = client.listed()
        with pytest.raises(grpc.RpcError) as gone:
            client.get(names[0])
        client.close()
    assert [op.name for op in listed] == names[2:]
    assert gone.value.code() == grpc.StatusCode.NOT_FOUND


def test_an_operation_created_before_a_restart_can_be_started_after_it(
    skills: ServerProcess, tmp_path: Path
) -> None:
    db = tmp_path / "record.db"
    ids = Ids()
    with started(executive_argv(db, skills.address)) as first:
        client = Client(first.address)
        waiting = client.create(seq(ids, echo(ids, "after the restart", "said")))
        client.close()
    with started(executive_argv(db, skills.address)) as second:
        client = Client(second.address)
        try:
            client.ops.StartOperation(ex.StartOperationRequest(name=waiting))
            done = client.ops.WaitOperation(ex.WaitOperationRequest(name=waiting), timeout=30)
            assert metadata(done).state == ex.OPERATION_STATE_SUCCEEDED
            assert [v.key for v in client.values(waiting)] == ["said"]
        finally:
            client.close()
