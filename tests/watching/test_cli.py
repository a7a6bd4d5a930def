"""`btexec run`, `events` (--follow) and the debugging commands follow operations on
WatchOperationBatches, or on WatchOperation from an executive without it, and print the same
events in the same order either way. The real `btexec` executable, through the proxy."""

from __future__ import annotations

import grpc
from btexec.client.cli._common import Client
from btexec.client.progress import event_line
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc

from tests.support.processes import REPO, ServerProcess
from tests.watching.conftest import btexec, per_event
from tests.watching.proxy import BATCHES, RecordingProxy

GREET = REPO / "examples" / "trees" / "greet.json"


def expected_lines(address: str, name: str) -> list[str]:
    """The operation's event lines as the CLI words them, from WatchOperation's events."""
    client = Client.connect(address)
    try:
        tree_id = client.get_operation(name)
        meta = ex.RunMetadata()
        tree_id.metadata.Unpack(meta)
        root = meta.behavior_tree.tree_id
        return [event_line(event, root, client.pool()) for event in per_event(address, name)]
    finally:
        client.close()


def calls(proxy: RecordingProxy) -> list[str]:
    return [method.rsplit("/", 1)[-1] for method in proxy.methods]


def test_run_watches_before_it_starts_and_prints_every_event(
    proxy: RecordingProxy, executive: ServerProcess
) -> None:
    done = btexec(proxy.address, "run", str(GREET))
    assert done.returncode == 0, done.stderr
    title, *events, summary = done.stdout.splitlines()
    name = title.split(":", 1)[0]
    assert summary.startswith(f"{name} SUCCEEDED")
    assert events == expected_lines(executive.address, name)
    order = calls(proxy)
    # The batch stream is in place (its headers came) before the start: the run is seen live.
    assert order.index("CreateOperation") < order.index("WatchOperationBatches")
    assert order.index("WatchOperationBatches") < order.index("StartOperation")
    if BATCHES in proxy.refused:  # the fallback opens after the start, as it always did
        assert order.index("StartOperation") < order.index("WatchOperation")
    else:
        assert "WatchOperation" not in order


def test_events_and_follow_print_the_same_events(
    proxy: RecordingProxy, executive: ServerProcess
) -> None:
    with grpc.insecure_channel(executive.address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        first = btexec(executive.address, "run", str(GREET))
        name = first.stdout.split(":", 1)[0]
        stub.StartOperation(ex.StartOperationRequest(name=name, rerun=True), timeout=30)
    followed = btexec(proxy.address, "events", name, "--follow")  # from while it runs
    assert followed.returncode == 0, followed.stderr
    expected = expected_lines(executive.address, name)
    assert followed.stdout.splitlines() == expected
    third = expected[2].split()[0]  # its sequence (a rerun's do not start at 1)
    so_far = btexec(proxy.address, "events", name, "--after", third)
    assert so_far.stdout.splitlines() == expected[3:]
    watches = [c for c in calls(proxy) if c.startswith("Watch")]
    if BATCHES in proxy.refused:  # each command is a connection of its own: one try each
        assert watches == ["WatchOperationBatches", "WatchOperation"] * 2
    else:
        assert watches == ["WatchOperationBatches"] * 2


def test_stepping_restarting_and_stepping_on_follow_every_stop(
    proxy: RecordingProxy, executive: ServerProcess
) -> None:
    stepped = btexec(proxy.address, "run", str(GREET), "--step", answers="\nc\n")
    assert stepped.returncode == 0, stepped.stderr
    lines = stepped.stdout.splitlines()
    name = lines[0].split(":", 1)[0]
    stops = [line.split(" SUSPENDED at ", 1)[1] for line in lines if " SUSPENDED at " in line]
    assert [stop.split(" (")[0] for stop in stops] == ["'main'", "'say hello'"]
    assert lines[-1] == f"{name} SUCCEEDED"
    restarted = btexec(proxy.address, "restart", name, "3", "--step")
    assert restarted.returncode == 0, restarted.stderr
    assert restarted.stdout.splitlines()[-1].startswith(f"{name} SUSPENDED at ")
    stepped_on = btexec(proxy.address, "step", name)
    assert stepped_on.returncode == 0, stepped_on.stderr
    resumed = btexec(proxy.address, "resume", name)
    assert resumed.returncode == 0, resumed.stderr
    for done in (stepped_on, resumed):
        last = done.stdout.splitlines()[-1]
        assert last == f"{name} SUCCEEDED" or last.startswith(f"{name} SUSPENDED at ")
    watches = {c for c in calls(proxy) if c.startswith("Watch")}
    assert watches == (
        {"WatchOperationBatches", "WatchOperation"}
        if BATCHES in proxy.refused
        else {"WatchOperationBatches"}
    )
