"""Committed before told (DESIGN §10), under kill -9 at random moments.

A real executive on an SQLite file (or on a real PostgreSQL record, for its cell) and the
example skill server; client threads
create, start, wait on, watch, cancel and read operations at the same time and
write down everything they are told. At a random moment (seeded; the seed is
printed, BTEXEC_CRASH_SEED=N repeats the choices) the executive is killed with
SIGKILL and started again on the same file. After each restart, and right after
each acknowledged Create, Start and terminal answer, the file is read and:

- every state a client was told is the state in the record at that sequence, a
  terminal one exactly the recorded end (state, sequence, failure);
- every acknowledged Create is found, and a started operation is not ACCEPTED;
- each row agrees with its events: contiguous sequences, the row's state and
  last_sequence those of its last event, nothing left running.

The only wall-clock waits are the random kill moments themselves (the point of
the test); everything else waits for an answer or a line from a process.
"""

from __future__ import annotations

import os
import random
import statistics
import threading
import time
from collections import Counter
from collections.abc import Callable

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc
from google.longrunning import operations_pb2

from tests.store.conftest import Backend
from tests.store.crash_record import (
    TERMINAL,
    Record,
    Told,
    consistency_problems,
    read_one,
    read_record,
    read_some,
    state_name,
    told_problems,
)
from tests.support.loop_lag import loop_lag_max_sync
from tests.support.processes import (
    BTEXEC,
    ServerProcess,
    skill_server_argv,
    start_server,
    started,
)

MIN_ROUNDS, MAX_ROUNDS = 30, 40
TIME_BUDGET = 70.0  # seconds: past it, no round beyond MIN_ROUNDS starts (a loaded machine)
KILL_AFTER = (0.05, 0.9)  # seconds of client traffic before the kill, uniformly drawn
WORKERS = 5
CALL_TIMEOUT = 10.0
# Errors a client may get while the executive lives: a cancel or a wait racing the end.
EXPECTED = {grpc.StatusCode.FAILED_PRECONDITION}


def executive_argv(db: Record, skills: str) -> list[str]:
    argv = [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", str(db), "--no-world"]
    if isinstance(db, str):  # the PostgreSQL record: this executive's cell in it
        argv += ["--cell", "cell-a"]
    return [*argv, "--skill-server", skills]


class Trees:
    """Random small trees: quick successes, failures, long sleeps and bursts of events."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.ids = 0

    def _id(self) -> int:
        self.ids += 1
        return self.ids

    def _task(self, skill: str, params: object) -> bt.Node:
        call = bt.BehaviorCall(skill_id=skill)
        call.parameters.Pack(params)  # type: ignore[arg-type]
        return bt.Node(id=self._id(), name=skill, task=bt.TaskNode(call_behavior=call))

    def _seq(self, *children: bt.Node) -> bt.Node:
        return bt.Node(id=self._id(), sequence=bt.SequenceNode(children=children))

    def tree(self, kind: str) -> bt.BehaviorTree:
        self.ids = 0
        echo = basic_pb2.EchoParams(text="x")
        if kind == "quick":
            pause = basic_pb2.SleepParams(seconds=self.rng.uniform(0.0, 0.03))
            root = self._seq(
                self._task("echo", echo), self._task("sleep", pause), self._task("echo", echo)
            )
        elif kind == "fail":
            failing = basic_pb2.FailParams(message="as planned")
            root = self._seq(self._task("echo", echo), self._task("fail", failing))
        elif kind == "steps":  # node boundaries to suspend at
            pause = basic_pb2.SleepParams(seconds=0.02)
            root = self._seq(*[self._task("sleep", pause) for _ in range(6)])
        elif kind == "long":
            root = self._seq(
                self._task("echo", echo), self._task("sleep", basic_pb2.SleepParams(seconds=3))
            )
        else:  # "busy": hundreds of events in a few milliseconds, no skill calls
            write = bt.DataNode.CreateOrUpdate(blackboard_key="x", cel_expression="1")
            loop = bt.LoopNode(max_times=self.rng.randrange(50, 300))
            loop.do.CopyFrom(bt.Node(id=self._id(), data=bt.DataNode(create_or_update=write)))
            root = bt.Node(id=self._id(), loop=loop)
        return bt.BehaviorTree(name=kind, root=root)


def told_from(via: str, answer: operations_pb2.Operation) -> Told:
    metadata = ex.RunMetadata()
    answer.metadata.Unpack(metadata)
    failure = None
    if metadata.state == ex.OPERATION_STATE_FAILED and answer.error.details:
        node_failure = ex.NodeFailure()
        answer.error.details[0].Unpack(node_failure)
        failure = (node_failure.failure_reason, node_failure.failure_message)
    ident = answer.name.removeprefix("operations/")
    return Told(ident, via, metadata.state, metadata.last_sequence, failure)


class Client(threading.Thread):
    """One client: a loop of one behaviour until told to stop (or the executive dies)."""

    def __init__(self, workload: Workload, role: str, rng: random.Random) -> None:
        super().__init__(name=f"client {role}", daemon=True)
        self.workload = workload
        self.role = role
        self.rng = rng
        self.trees = Trees(rng)
        self.ops = executive_pb2_grpc.ExecutiveServiceStub(workload.channel)

    def run(self) -> None:
        behaviours: dict[str, Callable[[], None]] = {
            "runner": self.create_start_wait,
            "watcher": self.create_start_watch,
            "canceller": self.create_start_cancel,
            "reader": self.create_and_read,
            "suspender": self.create_start_suspend_resume,
        }
        behaviour = behaviours[self.role]
        while not self.workload.stopping.is_set():
            try:
                behaviour()
            except grpc.RpcError as error:
                if self.workload.stopping.is_set():
                    return  # killed under the call: nothing was told
                code, details = error.code(), error.details()  # type: ignore[attr-defined]
                if code not in EXPECTED:
                    self.workload.problem(f"{self.role}: unexpected {code}: {details}")
                    return

    def tell(self, via: str, answer: operations_pb2.Operation, check_now: bool = False) -> str:
        told = told_from(via, answer)
        self.workload.tell(told, check_now or told.state in TERMINAL)
        return answer.name

    def create(self, kind: str) -> str:
        request = ex.CreateOperationRequest(behavior_tree=self.trees.tree(kind))
        answer = self.ops.CreateOperation(request, timeout=CALL_TIMEOUT)
        return self.tell("CreateOperation", answer, check_now=True)

    def start_operation(self, name: str) -> None:
        answer = self.ops.StartOperation(ex.StartOperationRequest(name=name), timeout=CALL_TIMEOUT)
        self.tell("StartOperation", answer, check_now=True)

    def wait(self, name: str) -> None:
        request = ex.WaitOperationRequest(name=name)
        request.timeout.FromSeconds(5)
        self.tell("WaitOperation", self.ops.WaitOperation(request, timeout=CALL_TIMEOUT))

    def create_start_wait(self) -> None:
        name = self.create(self.rng.choice(["quick", "quick", "fail", "busy"]))
        self.start_operation(name)
        self.wait(name)

    def create_start_watch(self) -> None:
        name = self.create(self.rng.choice(["quick", "fail", "busy"]))
        self.start_operation(name)
        stream = self.ops.WatchOperation(ex.WatchOperationRequest(name=name), timeout=30)
        ident = name.removeprefix("operations/")
        for event in stream:
            content = (
                event.node_id,
                event.new_state,
                event.operation_state,
                event.failure_reason,
                event.failure_message,
            )
            told = Told(ident, "WatchOperation", 0, event.sequence, event=content)
            self.workload.tell(told, event.operation_state in TERMINAL)
        get = self.ops.GetOperation(ex.GetOperationRequest(name=name), timeout=CALL_TIMEOUT)
        self.tell("GetOperation", get)

    def create_start_cancel(self) -> None:
        name = self.create(self.rng.choice(["long", "quick"]))
        self.start_operation(name)
        request = ex.CancelOperationRequest(name=name)
        self.tell("CancelOperation", self.ops.CancelOperation(request, timeout=CALL_TIMEOUT))
        self.wait(name)

    def create_start_suspend_resume(self) -> None:
        name = self.create("steps")
        self.start_operation(name)
        request = ex.SuspendOperationRequest(name=name)
        self.tell("SuspendOperation", self.ops.SuspendOperation(request, timeout=CALL_TIMEOUT))
        get = self.ops.GetOperation(ex.GetOperationRequest(name=name), timeout=CALL_TIMEOUT)
        self.tell("GetOperation", get)
        resume = ex.ResumeOperationRequest(name=name)
        self.tell("ResumeOperation", self.ops.ResumeOperation(resume, timeout=CALL_TIMEOUT))
        self.wait(name)

    def create_and_read(self) -> None:
        name = self.create(self.rng.choice(["quick", "long"]))
        if self.rng.random() < 0.5:
            self.start_operation(name)
        known = self.workload.known()
        other = f"operations/{self.rng.choice(known)}" if known else name
        answer = self.ops.GetOperation(ex.GetOperationRequest(name=other), timeout=CALL_TIMEOUT)
        self.tell("GetOperation", answer)
        page = self.ops.ListOperations(ex.ListOperationsRequest(page_size=20), timeout=30)
        for listed in page.operations:
            self.tell("ListOperations", listed)


class Workload:
    """The clients of one round, what they were told and what a live check found."""

    def __init__(self, address: str, db: Record, rng: random.Random, told: list[Told]) -> None:
        self.db = db
        self.told = told
        self.problems: list[str] = []
        self.stopping = threading.Event()
        self.channel = grpc.insecure_channel(address)
        roles = ["runner", "watcher", "canceller", "reader", "suspender"][:WORKERS]
        self.clients = [Client(self, role, random.Random(rng.random())) for role in roles]

    def known(self) -> list[str]:
        return sorted({told.operation for told in self.told[-200:]})

    def tell(self, told: Told, check_now: bool) -> None:
        self.told.append(told)
        if check_now:  # already committed, so already in the file
            for problem in told_problems(told, read_one(self.db, told.operation)):
                self.problem(f"{told.operation} right after the answer: {problem}")

    def problem(self, text: str) -> None:
        self.problems.append(text)

    def start(self) -> None:
        for client in self.clients:
            client.start()

    def stop(self) -> None:
        for client in self.clients:
            client.join(30)
            assert not client.is_alive(), f"{client.name} did not stop"
        self.channel.close()


def record_problems(db: Record, told: list[Told], everything: bool = False) -> list[str]:
    """What was told, checked against the record at rest, and the rows of those operations
    against their events; with `everything`, every operation in the file."""
    wanted = {entry.operation for entry in told}
    record = read_record(db) if everything else read_some(db, wanted)
    problems = []
    for ident, stored in record.items():
        problems += [f"row and events: {p}" for p in consistency_problems(ident, stored)]
    for entry in told:
        for problem in told_problems(entry, record.get(entry.operation)):
            problems.append(f"{entry.operation}: {problem}")
    return problems


def crash(
    executive: ServerProcess, db: Record, rng: random.Random, told: list[Told], lags: list[float]
) -> list[str]:
    """Client traffic, then SIGKILL at a random moment; what the live checks found. The
    loop lag under that traffic is noted (printed, not asserted: the machine is shared)."""
    workload = Workload(executive.address, db, rng, told)
    loop_lag_max_sync(executive.address, reset=True)
    workload.start()
    time.sleep(rng.uniform(*KILL_AFTER))  # the random moment of the crash
    lags.append(loop_lag_max_sync(executive.address))
    workload.stopping.set()
    executive.process.kill()  # SIGKILL: no cleanup of any kind
    executive.process.wait(10)
    workload.stop()
    return workload.problems


@pytest.mark.timeout(240)
def test_kill_9_at_random_moments_loses_nothing_any_client_was_told(durable: Backend) -> None:
    seed = int(os.environ.get("BTEXEC_CRASH_SEED") or random.SystemRandom().randrange(2**32))
    print(f"\ncrash consistency: seed {seed} (BTEXEC_CRASH_SEED={seed} repeats the choices)")
    rng = random.Random(seed)
    db: Record = durable.url or durable.path  # the SQLite file, or the PostgreSQL database
    told: list[Told] = []
    found: dict[str, int] = {}  # each discrepancy once, with the round that found it
    began = time.monotonic()
    checks = 0.0  # seconds spent reading and checking the record at rest
    mark = 0  # told[mark:] is what the round now ending was told
    lags: list[float] = []  # each round's largest event-loop lag, seconds
    rounds = 0
    with started(skill_server_argv()) as skills:
        while True:
            executive = start_server(executive_argv(db, skills.address))
            try:
                over = time.monotonic() - began > TIME_BUDGET
                last = rounds == MAX_ROUNDS or (rounds >= MIN_ROUNDS and over)
                # After the restart's recovery: what the round before was told (each round's
                # operations are checked once they are at rest), and at the end everything.
                checking = time.monotonic()
                for problem in record_problems(db, told if last else told[mark:], last):
                    found.setdefault(problem, rounds)
                checks += time.monotonic() - checking
                mark = len(told)
                if last:
                    break
                for problem in crash(executive, db, rng, told, lags):
                    found.setdefault(problem, rounds)
                rounds += 1
            finally:
                executive.stop()
    elapsed = time.monotonic() - began
    kinds = Counter(entry.via for entry in told)
    terminal = sum(1 for entry in told if entry.state in TERMINAL)
    rounds_hit = len(set(found.values()))
    print(
        f"crash consistency: {rounds} kill -9 rounds in {elapsed:.1f} s ({checks:.1f} s checking), "
        f"{len({entry.operation for entry in told})} operations, {len(told)} things told "
        f"({terminal} terminal; {dict(kinds)}); {len(found)} discrepancies in {rounds_hit} rounds"
    )
    print(
        f"  loop lag max {max(lags) * 1000:.1f} ms "
        f"(median of rounds {statistics.median(lags) * 1000:.1f} ms)"
    )
    print(f"  states told: {dict(Counter(state_name(e.state) for e in told if e.state))}")
    live = {p: r for p, r in found.items() if "right after the answer" in p}
    at_rest = {p: r for p, r in found.items() if p not in live}
    disagreeing = {p: r for p, r in at_rest.items() if p.startswith("row and events: ")}
    contradicted = {p: r for p, r in at_rest.items() if p not in disagreeing}
    print(
        f"  {len(live)} right after an answer; {len(at_rest)} in the record after a restart, "
        f"in {len(set(at_rest.values()))} rounds ({len(disagreeing)} rows disagreeing with "
        "their events)"
    )
    shown = [*disagreeing.items()][:10] + [*contradicted.items()][:10] + [*live.items()][:10]
    for problem, round_ in shown:
        print(f"  round {round_}: {problem}")
    assert not found, f"{len(found)} discrepancies in {rounds_hit} of {rounds} rounds (seed {seed})"
    assert rounds >= MIN_ROUNDS
    assert kinds["CreateOperation"] >= rounds and terminal >= rounds, "too little traffic to judge"
