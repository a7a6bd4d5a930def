"""Trees that flood an executive, and how to measure what they cost it from outside.

Used by tests/integration/test_floods.py (the bounds) and bench/floods.py (the figures):
the event rate from the operation's last_sequence, RSS from /proc/PID/status, the
record's size from the SQLite files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import grpc
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc
from google.protobuf import wrappers_pb2

MB = 1024 * 1024


def rss_bytes(pid: int) -> int:
    """Resident memory of a process (VmRSS in /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def files_bytes(db: Path) -> int:
    """The SQLite record with its WAL and shared-memory files."""
    return sum(p.stat().st_size for p in db.parent.glob(db.name + "*") if p.is_file())


def retry_over_fail(backoff: bt.Backoff | None = None) -> bt.BehaviorTree:
    """Retry(max_tries=0) around a Fail: fails every try, forever."""
    retry = bt.RetryNode(
        child=bt.Node(id=2, name="always", fail=bt.FailNode(failure_message="no")),
        retry_counter_key="tries",
    )
    if backoff is not None:
        retry.backoff.CopyFrom(backoff)
    return bt.BehaviorTree(name="retry-flood", root=bt.Node(id=1, retry=retry))


def retry_over_echo(backoff: bt.Backoff | None = None) -> bt.BehaviorTree:
    """Retry(max_tries=0) around a Task: fails every try while its skill server is down."""
    call = bt.BehaviorCall(skill_id="echo", return_value_name="echoed")
    call.parameters.Pack(basic_pb2.EchoParams(text="hello"))
    retry = bt.RetryNode(
        child=bt.Node(id=2, name="call", task=bt.TaskNode(call_behavior=call)),
        retry_counter_key="tries",
    )
    if backoff is not None:
        retry.backoff.CopyFrom(backoff)
    return bt.BehaviorTree(name="retry-dead-server", root=bt.Node(id=1, retry=retry))


def endless_loop() -> bt.BehaviorTree:
    """A Loop without an end around an instant node (a Data node writing a constant)."""
    write = bt.DataNode.CreateOrUpdate(blackboard_key="x")
    write.proto.Pack(wrappers_pb2.Int64Value(value=1))
    data = bt.DataNode(create_or_update=write)
    loop = bt.LoopNode(do=bt.Node(id=2, name="tick", data=data), loop_counter_key="i")
    return bt.BehaviorTree(name="loop-flood", root=bt.Node(id=1, loop=loop))


def start(ops: executive_pb2_grpc.ExecutiveServiceStub, tree: bt.BehaviorTree) -> str:
    created = ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree), timeout=30)
    ops.StartOperation(ex.StartOperationRequest(name=created.name), timeout=30)
    return str(created.name)


def metadata(ops: executive_pb2_grpc.ExecutiveServiceStub, name: str) -> ex.RunMetadata:
    answer = ops.GetOperation(ex.GetOperationRequest(name=name), timeout=30)
    meta = ex.RunMetadata()
    answer.metadata.Unpack(meta)
    return meta


@dataclass
class Cost:
    """What an operation cost the executive over a stretch of time."""

    seconds: float
    events: int
    rss_growth: int
    record_growth: int
    state: int

    @property
    def events_per_second(self) -> float:
        return self.events / self.seconds

    def describe(self) -> str:
        return (
            f"{self.events} events in {self.seconds:.1f} s = {self.events_per_second:,.0f}/s, "
            f"RSS +{self.rss_growth / MB:.1f} MB, record +{self.record_growth / MB:.1f} MB, "
            f"ends {ex.OperationState.Name(self.state)}"  # type: ignore[arg-type]
        )


def measure(
    channel: grpc.Channel,
    pid: int,
    tree: bt.BehaviorTree,
    seconds: float,
    db: Path | None = None,
) -> tuple[str, Cost]:
    """Start the tree and watch it for `seconds` (or until it ends); the operation stays."""
    ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
    rss0 = rss_bytes(pid)
    record0 = files_bytes(db) if db is not None else 0
    began = time.monotonic()
    name = start(ops, tree)
    deadline = began + seconds
    meta = metadata(ops, name)
    while time.monotonic() < deadline and meta.state in (
        ex.OPERATION_STATE_RUNNING,
        ex.OPERATION_STATE_SUSPENDED,
    ):
        time.sleep(0.1)  # sampling a rate over wall-clock time, not waiting for an event
        meta = metadata(ops, name)
    elapsed = time.monotonic() - began
    cost = Cost(
        seconds=elapsed,
        events=meta.last_sequence,
        rss_growth=rss_bytes(pid) - rss0,
        record_growth=(files_bytes(db) - record0) if db is not None else 0,
        state=meta.state,
    )
    return name, cost
