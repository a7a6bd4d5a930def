"""Many executives, one PostgreSQL record: each cell its own, one executive per cell.

Real executives and skill servers on free ports, a real PostgreSQL server
(tests/support/postgres.py). What issue 15 asks to be shown: two executives with different
cells on one database and a third refused for a duplicate cell; a kill -9 of one executive
leaves the other's operations untouched, and its restart marks only its own interrupted.
"""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import grpc
import pytest
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2

from tests.fleet.fleet import cell_argv, rows, wait_until_unlocked
from tests.store.test_restart import Client, Ids, echo, metadata, refused, seq, sleep
from tests.support.processes import BTEXEC, REPO, ServerProcess, started

S = bt.NodeState
RUNNING = ex.OPERATION_STATE_RUNNING
FAILED = ex.OPERATION_STATE_FAILED
SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
CANCELED = ex.OPERATION_STATE_CANCELED


def fleet_ops(url: str, *extra: str) -> list[dict[str, str]]:
    """`btexec ops --db URL` (no executive asked), its tab-separated rows as dicts."""
    result = subprocess.run(
        [BTEXEC, "ops", "--db", url, *extra], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    header, *lines = result.stdout.splitlines()
    names = [name.lower() for name in header.split("\t")]
    return [dict(zip(names, line.split("\t"), strict=True)) for line in lines]


def test_two_cells_share_one_record_and_a_duplicate_cell_is_refused(
    postgres_url: str, skills: ServerProcess
) -> None:
    ids = Ids()
    with (
        started(cell_argv(postgres_url, "cell-a", skills.address)) as a,
        started(cell_argv(postgres_url, "cell-b", skills.address)) as b,
    ):
        first, second = Client(a.address), Client(b.address)
        try:
            done_a = first.run(echo(ids, "from a", "said"))
            done_b = second.run(echo(ids, "from b", "said"))
            assert metadata(done_a).state == metadata(done_b).state == SUCCEEDED

            # A third executive for cell-a is refused, naming who holds it; both go on.
            output = refused(cell_argv(postgres_url, "cell-a", skills.address))
            assert (
                "cell cell-a of the record postgresql://127.0.0.1:" in output
                and f"is in use by another executive (pid {a.process.pid} on " in output
                and "stop it or pass another --cell" in output
            ), output
            again = first.run(echo(ids, "still fine", "said"))
            assert metadata(again).state == SUCCEEDED

            # Each executive answers for its own cell only.
            assert [op.name for op in first.listed()] == [done_a.name, again.name]
            assert [op.name for op in second.listed()] == [done_b.name]
            with pytest.raises(grpc.RpcError) as other:
                second.get(done_a.name)
            assert other.value.code() == grpc.StatusCode.NOT_FOUND

            # Every row carries its cell; ids are the fleet's.
            cells = {
                str(i): str(c)
                for i, c in rows(postgres_url, "SELECT id, cell FROM btexec.operations")
            }

            def ident(op: operations_pb2.Operation) -> str:
                return str(op.name).removeprefix("operations/")

            assert cells == {
                ident(done_a): "cell-a",
                ident(again): "cell-a",
                ident(done_b): "cell-b",
            }
            for table in ("event_batches", "blackboards"):
                tagged = rows(
                    postgres_url, f"SELECT DISTINCT operation_id, cell FROM btexec.{table}"
                )
                assert {(str(i), str(c)) for i, c in tagged} == {
                    (i, c) for i, c in cells.items()
                }, table

            # The fleet query lists both cells, without asking either executive.
            listed = fleet_ops(postgres_url)
            assert [(r["cell"], r["operation"], r["state"]) for r in listed] == [
                ("cell-a", done_a.name, "SUCCEEDED"),
                ("cell-b", done_b.name, "SUCCEEDED"),
                ("cell-a", again.name, "SUCCEEDED"),
            ]
            assert [r["operation"] for r in fleet_ops(postgres_url, "--cell", "cell-b")] == [
                done_b.name
            ]
        finally:
            first.close()
            second.close()
    # With both stopped, the fleet's record still answers.
    assert len(fleet_ops(postgres_url)) == 3
    assert fleet_ops(postgres_url, "--cell", "nobody-here") == []


def _start_sleeping(
    client: Client, ids: Ids, seen: list[ex.NodeStateEvent]
) -> tuple[str, threading.Thread]:
    """An operation whose three sleeps (120 s) are all running when this returns."""
    name = client.create(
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
    stream = client.ops.WatchOperation(ex.WatchOperationRequest(name=name))
    sleeping = threading.Event()

    def watch() -> None:
        running: set[str] = set()
        try:
            for event in stream:
                seen.append(event)
                if event.node_name.startswith("sleep") and event.new_state == S.NODE_STATE_RUNNING:
                    running.add(event.node_name)
                    if len(running) == 3:
                        sleeping.set()
        except grpc.RpcError:
            pass  # its executive was killed under the stream, or the stream was cancelled

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    client.ops.StartOperation(ex.StartOperationRequest(name=name))
    assert sleeping.wait(30), [e.node_name for e in seen]
    return name, watcher


def test_kill_9_of_one_executive_leaves_the_other_cells_operations_untouched(
    postgres_url: str, skills: ServerProcess
) -> None:
    ids = Ids()
    with started(cell_argv(postgres_url, "cell-b", skills.address)) as b:
        other = Client(b.address)
        try:
            seen_b: list[ex.NodeStateEvent] = []
            running_b, watcher_b = _start_sleeping(other, ids, seen_b)
            finished_b = other.run(echo(ids, "done in b", "said"))

            seen_a: list[ex.NodeStateEvent] = []
            with started(cell_argv(postgres_url, "cell-a", skills.address)) as a:
                client = Client(a.address)
                finished_a = client.run(echo(ids, "done in a", "said"))
                running_a, watcher_a = _start_sleeping(client, ids, seen_a)
                a.process.kill()  # SIGKILL: no cleanup of any kind
                a.process.wait(10)
                watcher_a.join(30)
                client.close()
            wait_until_unlocked(postgres_url, "cell-a")

            # cell-b's executive and its operations are as they were.
            assert metadata(other.get(running_b)).state == RUNNING
            assert metadata(other.get(finished_b.name)).state == SUCCEEDED

            def state_of(name: str) -> object:
                return rows(
                    postgres_url,
                    "SELECT state FROM btexec.operations WHERE id = %s",
                    name.removeprefix("operations/"),
                )[0][0]

            assert state_of(running_a) == RUNNING  # nobody has recovered cell-a yet

            with started(cell_argv(postgres_url, "cell-a", skills.address)) as restarted:
                client = Client(restarted.address)
                try:
                    after = client.get(running_a)
                    assert metadata(after).state == FAILED
                    assert "executive restarted" in after.error.message
                    stored = client.events(running_a)
                    assert stored[: len(seen_a)] == seen_a  # every event a watcher saw is kept
                    assert [e.sequence for e in stored] == list(range(1, len(stored) + 1))
                    assert client.get(finished_a.name) == finished_a
                finally:
                    client.close()

                # Only cell-a's were marked: cell-b's running operation still runs, in the
                # record and in its executive, and ends as its executive decides.
                assert state_of(running_b) == RUNNING
                assert metadata(other.get(running_b)).state == RUNNING
                other.ops.CancelOperation(ex.CancelOperationRequest(name=running_b))
                request = ex.WaitOperationRequest(name=running_b)
                request.timeout.FromSeconds(30)
                ended = other.ops.WaitOperation(request, timeout=40)
                assert ended.done and metadata(ended).state == CANCELED
                assert state_of(running_b) == CANCELED
                watcher_b.join(30)
                assert not any(
                    e.failure_reason == bt.FAILURE_REASON_EXECUTIVE_RESTARTED
                    for e in other.events(running_b)
                )
        finally:
            other.close()


def _ops_refused(*argv: str) -> tuple[int, str]:
    result = subprocess.run(
        [BTEXEC, "ops", *argv], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert result.stdout == "" and "Traceback" not in result.stderr, result
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    return result.returncode, result.stderr


def test_fleet_queries_refuse_bad_input_with_one_clear_line(postgres_url: str) -> None:
    code, message = _ops_refused("--db", "postgresql://fleet:s3cret@127.0.0.1:1/factory")
    assert code == 3 and "cannot reach the record postgresql://127.0.0.1:1/factory" in message
    assert "s3cret" not in message
    code, message = _ops_refused("--db", postgres_url)  # a database no executive has used
    assert code == 2 and "holds no btexec record (no table btexec.meta)" in message, message
    code, message = _ops_refused("--db", "var/btexec.db")
    assert code == 2 and "a fleet's record is a PostgreSQL URL" in message, message
    code, message = _ops_refused("--cell", "cell-a")
    assert code == 2 and "--cell names a cell of a fleet's record" in message, message
    code, message = _ops_refused("--db", postgres_url, "--mine")
    assert code == 2 and "--mine needs an executive" in message, message
    code, message = _ops_refused("--db", postgres_url, "--cell", "Not A Cell")
    assert code == 2 and "a cell name is 1-63 lowercase" in message, message


def test_serve_refuses_a_bad_fleet_record_with_one_clear_line(
    postgres_url: str, skills: ServerProcess, tmp_path: Path
) -> None:
    """Each refusal at start: exit 2, one line naming the flag and what to do, no traceback."""
    base = [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--no-world"]
    output = refused([*base, "--db", postgres_url])
    assert "is a PostgreSQL record shared by many cells: give the cell" in output, output
    output = refused([*base, "--db", str(tmp_path / "record.db"), "--cell", "cell-a"])
    assert "--cell cell-a: a cell is named only in a PostgreSQL record" in output, output
    output = refused(cell_argv(postgres_url, "Cell A", skills.address))
    assert "--cell 'Cell A': a cell name is 1-63 lowercase" in output, output
    output = refused(
        cell_argv("postgresql://fleet:s3cret@127.0.0.1:1/factory", "a", skills.address)
    )
    assert "cannot reach the record postgresql://127.0.0.1:1/factory" in output, output
    assert "s3cret" not in output
    output = refused([*cell_argv(postgres_url, "cell-a", skills.address), "--db-outage-limit", "0"])
    assert "--db-outage-limit" in output and "is not a duration > 0" in output, output

    # A record written by a newer btexec: refused, and left as it was.
    with started(cell_argv(postgres_url, "cell-a", skills.address)):
        pass
    rows(
        postgres_url, "UPDATE btexec.meta SET value = '99' WHERE key = 'schema_version' RETURNING 1"
    )
    output = refused(cell_argv(postgres_url, "cell-b", skills.address))
    assert "was written by a newer btexec (record schema 99; this one knows up to" in output
    assert rows(postgres_url, "SELECT count(*) FROM btexec.cells WHERE name = 'cell-b'") == [(0,)]
