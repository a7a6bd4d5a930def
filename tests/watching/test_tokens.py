"""An executive that checks tokens: every role that may watch (viewer and up) follows its
operations with the client and the CLI, and sees WatchOperation's events, in order, whether
the batch stream is open to its role or the client falls back (btexec.client.watching)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator

import grpc
import pytest
from btexec.client import OperationState, connect
from btexec.client.progress import event_line
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.support.processes import (
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)
from tests.watching.conftest import btexec, per_event

TOKENS = {role: f"{role}-token-{'x' * 24}" for role in ("viewer", "operator", "admin")}


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    path = tmp_path_factory.mktemp("tokens") / "tokens"
    path.write_text(
        "".join(
            f"{role} {role}-one {hashlib.sha256(token.encode()).hexdigest()}\n"
            for role, token in TOKENS.items()
        )
    )
    with (
        started(skill_server_argv("basic.py")) as skills,
        started(executive_argv(skills.address, extra=["--no-world", "--tokens", str(path)])) as ex,
    ):
        yield ex


@pytest.mark.parametrize("role", ["operator", "admin"])
def test_each_role_follows_its_runs_and_a_viewer_reads_them(
    guarded: ServerProcess, role: str
) -> None:
    with connect(guarded.address, token=TOKENS[role]) as solution:
        operation = solution.executive.run(
            [solution.skills.echo(text="t"), solution.skills.noop()], timeout=60
        )
        assert operation.state is OperationState.SUCCEEDED
        expected = per_event(guarded.address, operation.name, TOKENS["admin"])
        assert operation.events == expected
        tree_id = operation.tree.tree_id
    with connect(guarded.address, token=TOKENS["viewer"]) as viewer:
        assert viewer.executive.get_operation(operation.name).history() == expected
    done = btexec(guarded.address, "events", operation.name, "--follow", token=TOKENS["viewer"])
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split()[0] for line in lines] == [str(e.sequence) for e in expected]
    assert lines[-1] == event_line(expected[-1], tree_id)  # the operation's end


def test_a_viewer_opens_the_batch_stream_and_a_bad_token_is_refused_cleanly(
    guarded: ServerProcess,
) -> None:
    """WatchOperationBatches is the viewer's as WatchOperation is (the role table names
    both), and a refusal of the stream is a clean UNAUTHENTICATED, not an UNKNOWN from the
    audit iterating a refusal that was no stream."""
    with connect(guarded.address, token=TOKENS["operator"]) as solution:
        operation = solution.executive.run(solution.skills.noop(), timeout=60)
    expected = per_event(guarded.address, operation.name, TOKENS["admin"])
    with grpc.insecure_channel(guarded.address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = executive_pb2.WatchOperationRequest(name=operation.name)
        viewer = (("authorization", f"Bearer {TOKENS['viewer']}"),)
        batches = list(stub.WatchOperationBatches(request, metadata=viewer, timeout=30))
        assert [e for batch in batches for e in batch.events] == expected
        forged = (("authorization", "Bearer not-a-token-of-this-executive"),)
        with pytest.raises(grpc.RpcError) as refused:
            list(stub.WatchOperationBatches(request, metadata=forged, timeout=30))
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
