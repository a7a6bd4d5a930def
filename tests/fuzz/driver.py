"""Runs fuzz cases against a live executive and collects every broken promise.

One `Driver` per run shares one channel; `run(case)` creates the operation, watches it,
starts it, plays the case's plan (cancel, suspend, resume when held, rerun, delete) and checks
the stream and the final operation with `invariants`. Every problem is a string that starts
with the case's label (seed and index), so a failure can be replayed.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any, TypeVar

import grpc
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.fuzz import invariants as inv
from tests.fuzz.trees import Case

C = grpc.StatusCode
NEVER = frozenset({C.UNKNOWN, C.INTERNAL})
BOARD = frozenset({C.INVALID_ARGUMENT, C.NOT_FOUND, C.FAILED_PRECONDITION, C.RESOURCE_EXHAUSTED})
"""What a blackboard call on a live operation may answer besides OK (bad CEL, a missing key,
an operation that ended meanwhile, a budget)."""
RPC_TIMEOUT = 20.0
STREAM_TIMEOUT = 30.0
T = TypeVar("T")


@dataclass
class Stats:
    """What a run did, for the printed summary."""

    codes: Counter[str] = field(default_factory=Counter)
    outcomes: Counter[str] = field(default_factory=Counter)
    events: int = 0
    longest: int = 0
    longest_case: str = ""
    costly: int = 0
    moves: Counter[str] = field(default_factory=Counter)  # node transitions seen
    reasons: Counter[str] = field(default_factory=Counter)  # failure reasons of failed runs


class Driver:
    def __init__(self, channel: grpc.aio.Channel) -> None:
        self.use(channel)
        self.stats = Stats()
        self.problems: list[str] = []
        self.gone: set[str] = set()  # skills whose server was stopped on purpose
        # name -> case, end state, last sequence (with writes after the end), end sequence
        self.told: dict[str, tuple[Case, int, int, int]] = {}
        self.deleted: dict[str, Case] = {}

    def use(self, channel: grpc.aio.Channel) -> None:
        """Talk to the executive over this channel (a restarted one gets a new channel)."""
        self.ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        self.board = blackboard_pb2_grpc.BlackboardServiceStub(channel)

    async def _call(
        self,
        case: Case,
        what: str,
        request: Callable[[], Awaitable[T]],
        allowed: frozenset[grpc.StatusCode],
    ) -> tuple[T | None, grpc.aio.AioRpcError | None]:
        """One RPC: its answer or its error; an error not in `allowed` is a problem."""
        try:
            answer = await request()
        except grpc.aio.AioRpcError as error:
            self.stats.codes[f"{what} {error.code().name}"] += 1
            if error.code() in NEVER or error.code() not in allowed:
                self.problem(case, f"{what}: {error.code().name} {error.details()!r}"[:600])
            return None, error
        self.stats.codes[f"{what} OK"] += 1
        return answer, None

    def problem(self, case: Case, text: str) -> None:
        self.problems.append(f"{case.label}: {text}")

    async def run(self, case: Case) -> None:
        request = ex.CreateOperationRequest()
        if case.tree is not None:
            request.behavior_tree.CopyFrom(case.tree)
        created, error = await self._call(
            case,
            "CreateOperation",
            lambda: self.ops.CreateOperation(request, timeout=RPC_TIMEOUT),
            frozenset({C.INVALID_ARGUMENT, C.RESOURCE_EXHAUSTED}),
        )
        if created is None:
            assert error is not None
            self._refused(case, error)
            return
        if case.expect == "invalid":
            self.problem(case, "CreateOperation accepted a tree with a flaw")
        name = created.name
        outcome = await self._execution(case, name, 1, 0, previous=inv.OP_ACCEPTED)
        if outcome is None:
            return
        final_state, last_sequence = outcome
        self.stats.outcomes[inv.op_name(final_state)] += 1
        if case.plan.wait_rpc:
            waited, _ = await self._call(
                case,
                "WaitOperation",
                lambda: self.ops.WaitOperation(ex.WaitOperationRequest(name=name), timeout=10),
                frozenset(),
            )
            if waited is not None and inv.metadata(waited).state != final_state:
                state = inv.op_name(inv.metadata(waited).state)
                self.problem(case, f"WaitOperation says {state}, the stream said otherwise")
        if case.plan.rerun:
            await self._execution(case, name, 2, last_sequence, previous=final_state)
        if case.plan.delete:
            deleted, _ = await self._call(
                case,
                "DeleteOperation",
                lambda: self.ops.DeleteOperation(ex.DeleteOperationRequest(name=name), timeout=10),
                frozenset(),
            )
            if deleted is not None:
                self.told.pop(name, None)
                self.deleted[name] = case
                gone, _ = await self._call(
                    case,
                    "GetOperation(deleted)",
                    lambda: self.ops.GetOperation(ex.GetOperationRequest(name=name), timeout=10),
                    frozenset({C.NOT_FOUND}),
                )
                if gone is not None:
                    self.problem(case, "GetOperation still finds it after DeleteOperation")

    def _refused(self, case: Case, error: grpc.aio.AioRpcError) -> None:
        code, details = error.code(), error.details() or ""
        if code == C.INVALID_ARGUMENT:
            self.stats.outcomes["refused"] += 1
            if case.expect == "ok":
                if "cost" in details.lower():
                    self.stats.costly += 1  # a CEL cost estimate may refuse a valid tree
                elif case.skills() & self.gone:
                    self.stats.outcomes["refused: skill server stopped"] += 1
                else:
                    self.problem(case, f"a valid tree was refused: {details[:400]!r}")
            if len(details) > 1000:
                self.problem(case, f"the error quotes {len(details)} characters of input")
        else:
            self.stats.outcomes[code.name] += 1

    async def _execution(
        self, case: Case, name: str, execution: int, after: int, previous: int
    ) -> tuple[int, int] | None:
        """Start (or rerun, after an end state `previous`) and follow one execution to its end;
        check it. Returns the final state and last sequence, or None if it could not be followed.
        """
        rerun = previous != inv.OP_ACCEPTED
        plan = case.plan
        held: list[asyncio.Task[Any]] = []
        cancelled: list[bool] = []  # a CancelOperation answered OK
        probes: list[tuple[int, operations_pb2.Operation]] = []  # (sequence seen, answer)
        events: list[ex.NodeStateEvent] = []

        async def control(verb: str, delay: float) -> None:
            await asyncio.sleep(delay)
            stub = getattr(self.ops, f"{verb}Operation")
            request = getattr(ex, f"{verb}OperationRequest")(name=name)
            answer, _ = await self._call(
                case,
                f"{verb}Operation",
                lambda: stub(request, timeout=RPC_TIMEOUT),
                frozenset({C.FAILED_PRECONDITION}),
            )
            if verb == "Cancel" and answer is not None:
                cancelled.append(True)

        async def follow() -> None:
            async for event in stream:
                events.append(event)
                if event.operation_state == inv.OP_SUSPENDED:
                    verb = "Cancel" if plan.cancel_when_suspended else "Resume"
                    held.append(asyncio.create_task(control(verb, plan.resume_delay)))
                if not rerun and len(events) == plan.cancel_at_event:
                    held.append(asyncio.create_task(control("Cancel", 0.0)))
                if not rerun and len(events) == plan.suspend_at_event:
                    held.append(asyncio.create_task(control("Suspend", 0.0)))
                if not rerun and len(events) == plan.probe_at_event:
                    held.append(asyncio.create_task(probe(event.sequence)))

        async def probe(seen: int) -> None:
            """Reads while it runs: what GetOperation says is checked against the end."""
            answer, _ = await self._call(
                case,
                "GetOperation(running)",
                lambda: self.ops.GetOperation(ex.GetOperationRequest(name=name), timeout=10),
                frozenset(),
            )
            if answer is not None:
                probes.append((seen, answer))
            for text in plan.evaluate:
                request = bb.EvaluateRequest(operation=name, cel_expression=text)
                await self._call(
                    case, "Evaluate", partial(self.board.Evaluate, request, timeout=10), BOARD
                )
            listing = bb.ListValuesRequest(operation=name, include_values=True)
            await self._call(
                case, "ListValues", lambda: self.board.ListValues(listing, timeout=10), BOARD
            )
            if plan.update is not None:
                key, value = plan.update
                update = bb.UpdateValueRequest(operation=name, key=key, value=value)
                await self._call(
                    case, "UpdateValue", lambda: self.board.UpdateValue(update, timeout=10), BOARD
                )

        start = ex.StartOperationRequest(name=name, rerun=rerun)
        started, _ = await self._call(
            case,
            "StartOperation",
            lambda: self.ops.StartOperation(start, timeout=RPC_TIMEOUT),
            frozenset(),
        )
        if started is None:
            return None
        if plan.start_twice:
            again = ex.StartOperationRequest(name=name)
            twice, _ = await self._call(
                case,
                "StartOperation(again)",
                partial(self.ops.StartOperation, again, timeout=RPC_TIMEOUT),
                frozenset({C.FAILED_PRECONDITION}),
            )
            if twice is not None:
                self.problem(case, "a second StartOperation without rerun answered OK")
        # Opened after the start: after_sequence 0 is the whole current execution.
        stream = self.ops.WatchOperation(
            ex.WatchOperationRequest(name=name), timeout=STREAM_TIMEOUT + 5
        )
        watcher = asyncio.create_task(follow())
        if not rerun and plan.cancel_after is not None:
            held.append(asyncio.create_task(control("Cancel", plan.cancel_after)))
        if not rerun and plan.suspend_after is not None:
            held.append(asyncio.create_task(control("Suspend", plan.suspend_after)))
        try:
            await asyncio.wait_for(watcher, STREAM_TIMEOUT)
        except TimeoutError:
            self.problem(
                case, f"execution {execution}: the stream did not end in {STREAM_TIMEOUT} s"
            )
            await self._call(
                case,
                "CancelOperation(cleanup)",
                lambda: self.ops.CancelOperation(ex.CancelOperationRequest(name=name)),
                frozenset({C.FAILED_PRECONDITION}),
            )
            return None
        except grpc.aio.AioRpcError as error:
            self.problem(case, f"WatchOperation: {error.code().name} {error.details()!r}"[:600])
            return None
        finally:
            await asyncio.gather(*held, return_exceptions=True)
        self.stats.events += len(events)
        if len(events) > self.stats.longest:
            self.stats.longest, self.stats.longest_case = len(events), case.label
        for event in events:
            if not event.operation_state and not event.HasField("blackboard"):
                old, new = inv.node_name(event.old_state), inv.node_name(event.new_state)
                self.stats.moves[f"{old}->{new}"] += 1
        tail = await self._writes_after_end(case, name, events)
        operation, _ = await self._call(
            case,
            "GetOperation",
            lambda: self.ops.GetOperation(ex.GetOperationRequest(name=name), timeout=RPC_TIMEOUT),
            frozenset(),
        )
        if operation is None:
            return None
        final_state, terminal, end = self._check(
            case, execution, after, previous, events, operation, bool(cancelled), tail
        )
        final = (final_state, terminal)
        self.told[name] = (case, final_state, end, terminal)
        for seen, answer in probes:
            self._check_probe(case, seen, answer, final)
        if plan.rewatch_after is not None and not rerun:
            await self._rewatch(case, name, events, plan.rewatch_after)
        return final_state, end  # a rerun's events follow the writes after this end

    async def _writes_after_end(
        self, case: Case, name: str, events: list[ex.NodeStateEvent]
    ) -> list[ex.NodeStateEvent]:
        """Events after the execution's end: only a client's blackboard writes (a probe's
        UpdateValue that landed after the end), numbered on from it."""
        if not events:
            return []
        request = ex.WatchOperationRequest(name=name, after_sequence=events[-1].sequence)
        tail = [e async for e in self.ops.WatchOperation(request, timeout=30)]
        for position, event in enumerate(tail, start=1):
            if not event.HasField("blackboard") or event.node_name:
                self.problem(case, f"after the end, event {event.sequence} is not a client write")
            if event.sequence != events[-1].sequence + position:
                self.problem(case, f"after the end, event {event.sequence} leaves a gap")
        return tail

    async def check_record(self, when: str, sample: int = 100) -> None:
        """What every client was told is what the executive answers now (after a restart:
        what its record holds): ListOperations pages, a replay of some streams, deletions."""
        listed: dict[str, tuple[int, int]] = {}
        token = ""
        while True:
            request = ex.ListOperationsRequest(page_size=200, page_token=token)
            page = await self.ops.ListOperations(request, timeout=60)
            for operation in page.operations:
                meta = inv.metadata(operation)
                listed[operation.name] = (meta.state, meta.last_sequence)
            token = page.next_page_token
            if not token:
                break
        for name, (case, state, last, _) in self.told.items():
            if listed.get(name) != (state, last):
                seen = listed.get(name)
                shown = f"{inv.op_name(seen[0])} at {seen[1]}" if seen else "missing"
                self.problem(
                    case,
                    f"{when}: ListOperations shows {shown}, a client was told "
                    f"{inv.op_name(state)} at {last}",
                )
        for name, case in self.deleted.items():
            if name in listed:
                self.problem(case, f"{when}: a deleted operation is listed")
        for name, (case, state, _, terminal) in list(self.told.items())[:sample]:
            watch = ex.WatchOperationRequest(name=name)
            events = [e async for e in self.ops.WatchOperation(watch, timeout=30)]
            ends = [e for e in events if e.operation_state]  # then perhaps a client's writes
            end = (ends[-1].operation_state, ends[-1].sequence) if ends else (0, 0)
            if end != (state, terminal):
                self.problem(
                    case, f"{when}: the replayed stream ends {end}, told {state} at {terminal}"
                )

    def _check_probe(
        self, case: Case, seen: int, answer: operations_pb2.Operation, final: tuple[int, int]
    ) -> None:
        """A mid-run GetOperation told the client a state: it must hold what the stream had
        already shown, and a terminal state told must be the one the run ended in."""
        meta = inv.metadata(answer)
        if meta.last_sequence < seen:
            self.problem(
                case, f"GetOperation mid-run: last_sequence {meta.last_sequence} < seen {seen}"
            )
        if answer.done != (meta.state in inv.OP_ENDS):
            self.problem(case, f"GetOperation mid-run: done {answer.done} in {meta.state}")
        if meta.state in inv.OP_ENDS and (meta.state, meta.last_sequence) != final:
            self.problem(
                case,
                f"GetOperation mid-run said {inv.op_name(meta.state)} at {meta.last_sequence}, "
                f"the run ended {inv.op_name(final[0])} at {final[1]}",
            )

    async def _rewatch(
        self, case: Case, name: str, events: list[ex.NodeStateEvent], skip: int
    ) -> None:
        """A client reconnecting with after_sequence gets exactly the rest of the stream, and
        after the end only what clients wrote to the finished execution's blackboard since."""
        if skip > len(events) or not events:
            return
        after = events[skip - 1].sequence if skip else 0
        request = ex.WatchOperationRequest(name=name, after_sequence=after)
        again: list[ex.NodeStateEvent] = []

        async def read() -> None:
            async for event in self.ops.WatchOperation(request, timeout=STREAM_TIMEOUT):
                again.append(event)

        _, error = await self._call(case, "WatchOperation(again)", read, frozenset({C.NOT_FOUND}))
        rest = len(events) - skip
        later = again[rest:]  # client writes after the end (UpdateValue, DeleteValue)
        client_writes = all(e.HasField("blackboard") and not e.node_id for e in later)
        if error is None and (again[:rest] != events[skip:] or not client_writes):
            self.problem(
                case,
                f"WatchOperation after_sequence {after}: {len(again)} events, "
                f"the first stream had {len(events) - skip} after it",
            )

    def _check(
        self,
        case: Case,
        execution: int,
        after: int,
        previous: int,
        events: list[ex.NodeStateEvent],
        operation: operations_pb2.Operation,
        cancelled: bool,
        tail: list[ex.NodeStateEvent],
    ) -> tuple[int, int, int]:
        """(final state, its sequence, the last sequence with the writes after the end)."""
        meta = inv.metadata(operation)
        known = set(inv.tree_nodes(meta.behavior_tree))
        problems, nodes, final = inv.check_events(
            events, operation.name, execution, after + 1, previous, known
        )
        last = events[-1].sequence if events else after
        end = tail[-1].sequence if tail else last
        problems += inv.check_final(operation, final, end, execution, nodes)
        if cancelled and final == inv.OP_SUCCEEDED:
            problems.append("CancelOperation answered OK, yet the operation SUCCEEDED")
        if final == inv.OP_FAILED and operation.error.details:
            failure = ex.NodeFailure()
            operation.error.details[0].Unpack(failure)
            self.stats.reasons[bt.FailureReason.Name(failure.failure_reason)[15:]] += 1
        for text in problems[:8]:
            self.problem(case, f"execution {execution}: {text}")
        return final, last, end


class HealthWatch:
    """Checks health every ~100 ms from its own thread; remembers the worst answer."""

    def __init__(self, address: str, interval: float = 0.1) -> None:
        self.address = address
        self.interval = interval
        self.checks = 0
        self.worst = 0.0
        self.failures: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="health-watch", daemon=True)

    def __enter__(self) -> HealthWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(30)

    def _run(self) -> None:
        with grpc.insecure_channel(self.address) as channel:
            stub = health_pb2_grpc.HealthStub(channel)
            while not self._stop.is_set():
                begin = time.monotonic()
                try:
                    answer = stub.Check(health_pb2.HealthCheckRequest(), timeout=10)
                    if answer.status != health_pb2.HealthCheckResponse.SERVING:
                        self.failures.append(f"health answered {answer.status}")
                except grpc.RpcError as error:
                    self.failures.append(f"health check failed: {error}")
                took = time.monotonic() - begin
                self.checks += 1
                self.worst = max(self.worst, took)
                self._stop.wait(max(0.0, self.interval - took))
