"""Hostile CEL against a real executive: refused or failed with the limit named, loop unblocked.

Issue 8, defect 2: ``k == 1 && L.map(x, L.map(y, L + L)).size() > 0`` over a 200-element
literal (1.6 KB) took 8.2 s to create and then held the event loop for 7 s. Here every hostile
expression must be refused at CreateOperation (INVALID_ARGUMENT naming "cel max cost"), or,
when its cost depends on blackboard values, fail its node at run time with
FAILURE_REASON_EXPRESSION_ERROR naming the limit; the Evaluate RPC answers the same
(INVALID_ARGUMENT / RESOURCE_EXHAUSTED). Meanwhile a health probe and a simple operation keep
running, and the executive's loop-lag maximum (DiagnosticsService) stays within 50 ms.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.support.loop_lag import LOOP_LAG_LIMIT, loop_figures_sync, loop_lag_max_sync
from tests.support.processes import executive_argv, skill_server_argv, started

from .trees import Counter, cel, seq, task, tree

R = bt.FailureReason
LIMIT_NAME = "(cel max cost)"


def literal(n: int) -> str:
    """A list literal of n ones, as in the issue (200 elements: 401 characters)."""
    return "[" + ",".join(["1"] * n) + "]"


def nested(n: int) -> str:
    lst = literal(n)
    return f"k == 1 && {lst}.map(x, {lst}.map(y, {lst} + {lst})).size() > 0"


HOSTILE_AT_CREATE = {
    "nested map over a 200-element literal (the issue's 1.6 KB)": nested(200),
    "nested map over a 300-element literal": nested(300),
    "filter of maps over a 400-element literal": (
        f"{literal(400)}.filter(x, {literal(400)}.map(y, y + x).size() > 0).size() > 0"
    ),
    "string doubling r + r, 40 rounds": f"{literal(40)}.reduce(r, i, 'ab', r + r).size() > 0",
    "string doubling of a blackboard value": f"{literal(40)}.reduce(r, i, s, r + r).size() > 0",
    "a 1000-element literal, quadratic": (
        f"{literal(1000)}.all(x, {literal(1000)}.exists(y, y != x))"
    ),
    "four nested comprehensions": (
        f"{literal(40)}.all(a, {literal(40)}.all(b, {literal(40)}.all(c, "
        f"{literal(40)}.all(d, a == d))))"
    ),
}

# Costly only through blackboard values ('big': 200 ones, 't': 3000 characters).
HOSTILE_AT_RUN_TIME = {
    "nested map over a blackboard list": "big.map(x, big.map(y, big + big)).size() > 0",
    "text concatenation over a blackboard string": (
        "big.map(x, t + t + t + t + t + t + t + t).size() > 0"
    ),
}


class Probe:
    """Health checks back to back (20 ms apart) from a thread; keeps the slowest answer."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.slowest = 0.0
        self.phase = "start"  # what the test was doing (set by it)
        self.slowest_phase = ""
        self.answers = 0
        self.failures: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Probe:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(30)

    def _run(self) -> None:
        with grpc.insecure_channel(self.address) as channel:
            health = health_pb2_grpc.HealthStub(channel)
            while not self._stop.wait(0.02):
                started = time.monotonic()
                try:
                    answer = health.Check(health_pb2.HealthCheckRequest(), timeout=30)
                except grpc.RpcError as error:
                    self.failures.append(f"{error.code()}: {error.details()}")
                    continue
                took = time.monotonic() - started
                if took > self.slowest:
                    self.slowest, self.slowest_phase = took, self.phase
                self.answers += 1
                if answer.status != health_pb2.HealthCheckResponse.SERVING:
                    self.failures.append(f"status {answer.status}")


@pytest.fixture(scope="module")
def executive() -> Iterator[str]:
    with (
        started(skill_server_argv()) as skills,
        started(executive_argv(skills.address, extra=["--no-world"])) as server,
    ):
        yield server.address


def _condition_node(ids: Counter, text: str) -> bt.Node:
    node = task(ids, "noop")
    node.decorators.condition.CopyFrom(cel(text))
    return node


def _data(ids: Counter, key: str, expression: str) -> bt.Node:
    write = bt.DataNode.CreateOrUpdate(blackboard_key=key, cel_expression=expression)
    return bt.Node(id=ids(), data=bt.DataNode(create_or_update=write))


def _refused(ops: executive_pb2_grpc.ExecutiveServiceStub, text: str) -> grpc.RpcError:
    ids = Counter()
    root = seq(ids, task(ids, "noop"), _condition_node(ids, text))
    with pytest.raises(grpc.RpcError) as info:
        ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root)), timeout=60)
    return info.value


def _run(ops: executive_pb2_grpc.ExecutiveServiceStub, root: bt.Node) -> operations_pb2.Operation:
    op = ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root)), timeout=60)
    ops.StartOperation(ex.StartOperationRequest(name=op.name), timeout=10)
    done = ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=60)
    assert done.done
    return done


def test_hostile_cel_is_refused_or_fails_and_the_loop_keeps_answering(executive: str) -> None:
    loop_lag_max_sync(executive, reset=True)  # the window starts now
    with grpc.insecure_channel(executive) as channel, Probe(executive) as probe:
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        board = blackboard_pb2_grpc.BlackboardServiceStub(channel)

        # A simple operation that runs through everything below.
        ids = Counter()
        sleeps = [task(ids, "sleep", basic_pb2.SleepParams(seconds=0.1)) for _ in range(20)]
        background = ops.CreateOperation(
            ex.CreateOperationRequest(behavior_tree=tree(seq(ids, *sleeps))), timeout=10
        )
        ops.StartOperation(ex.StartOperationRequest(name=background.name), timeout=10)

        # 1. Refused when the operation is created, naming the limit and the condition.
        for case, text in HOSTILE_AT_CREATE.items():
            probe.phase = f"create: {case}"
            started = time.monotonic()
            error = _refused(ops, text)
            took = time.monotonic() - started
            assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, (case, error.details())
            details = error.details() or ""
            assert "CEL cost estimate" in details and LIMIT_NAME in details, (case, details)
            assert details.startswith("root.sequence.children[1].decorators.condition"), details
            assert took < 10, (case, took)

        # 2. Costly only through blackboard values: the node fails, the reason names the limit.
        for case, text in HOSTILE_AT_RUN_TIME.items():
            probe.phase = f"run: {case}"
            ids = Counter()
            root = seq(
                ids,
                _data(ids, "big", literal(200)),
                _data(ids, "t", "'" + "a" * 3000 + "'"),
                _condition_node(ids, text),
            )
            done = _run(ops, root)
            assert done.HasField("error"), case
            failure = ex.NodeFailure()
            assert done.error.details[0].Unpack(failure)
            assert failure.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR, case
            assert LIMIT_NAME in failure.failure_message, (case, failure.failure_message)
            last = done.name

        # 3. Evaluate over that blackboard: the same limit, the same answers.
        def evaluate(text: str) -> bb.EvaluateResponse:
            probe.phase = f"evaluate: {text[:40]}"
            request = bb.EvaluateRequest(operation=last, cel_expression=text)
            return board.Evaluate(request, timeout=60)

        for text in (
            nested(200),
            nested(300),
            HOSTILE_AT_CREATE["string doubling r + r, 40 rounds"],
        ):
            with pytest.raises(grpc.RpcError) as info:
                evaluate(text)
            assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert LIMIT_NAME in (info.value.details() or "")
        for text in HOSTILE_AT_RUN_TIME.values():
            with pytest.raises(grpc.RpcError) as info:
                evaluate(text)
            assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            assert LIMIT_NAME in (info.value.details() or "")
        # Costly but within the limit (40,000 steps): answered, off the loop.
        answer = evaluate("big.map(x, big.filter(y, y == x).size()).size()")
        assert answer.value.number_value == 200

        done = ops.WaitOperation(ex.WaitOperationRequest(name=background.name), timeout=60)
        assert done.done and not done.HasField("error"), done.error

    loop = loop_figures_sync(executive)
    print(
        f"\n{loop}; health: {probe.answers} answers, "
        f"slowest {probe.slowest * 1000:.1f} ms ({probe.slowest_phase})"
    )
    assert probe.failures == []
    assert probe.answers > 0
    assert probe.slowest < 0.5
    # DESIGN's 50 ms. Until CEL errors dropped their frames (cel/errors.py, detach), the
    # refusals above left ~50,000 objects (their parse trees) in reference cycles, and the one
    # collection that freed them held the loop 70-280 ms, mostly right after the costly Evaluate.
    assert loop.hold <= LOOP_LAG_LIMIT, loop


def test_max_cel_cost_sets_the_limit_for_create_and_evaluate() -> None:
    ids = Counter()
    text = f"{literal(100)}.map(x, {literal(100)}.map(y, y)).size() > 0"  # about 80,000 units
    with (
        started(skill_server_argv()) as skills,
        started(
            executive_argv(skills.address, extra=["--no-world", "--max-cel-cost", "20000"])
        ) as server,
        grpc.insecure_channel(server.address) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        error = _refused(ops, text)
        assert error.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "exceeds the limit 20000 (cel max cost)" in (error.details() or "")
        done = _run(ops, seq(ids, _data(ids, "big", literal(200)), task(ids, "noop")))
        board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
        with pytest.raises(grpc.RpcError) as info:  # 40,000 steps: fine by default, not here
            board.Evaluate(
                bb.EvaluateRequest(
                    operation=done.name,
                    cel_expression="big.map(x, big.filter(y, y == x).size()).size()",
                ),
                timeout=60,
            )
        assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "exceeds the limit 20000 (cel max cost)" in (info.value.details() or "")
