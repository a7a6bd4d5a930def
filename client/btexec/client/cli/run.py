"""`btexec run FILE`: create an operation from a tree file, start it, and follow it.

On a terminal the tree is drawn live (rich): each node with its state in
colour, running nodes marked with their elapsed time, and a count of finished
nodes. Otherwise every event is one plain line. Ctrl-C cancels the operation
and waits for it to end CANCELED (a second Ctrl-C stops waiting).
"""

from __future__ import annotations

import argparse
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable

import grpc
from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_UNREACHABLE,
    Client,
    CommandError,
    add_command,
    connected,
    create_operation,
    failure_reason_name,
    metadata,
    node_failure,
    operation_state_name,
    rpc_message,
)
from btexec.client.cli._model import build, walk
from btexec.client.cli._view import LiveTree, format_duration
from btexec.client.progress import event_line
from btexec.client.watching import EventStream
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2
from google.protobuf import duration_pb2
from rich.console import Console
from rich.live import Live

# How often the live view redraws (elapsed times move even without events).
REFRESH_SECONDS = 0.1
_END = object()


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(
        sub,
        "run",
        "run a tree file and follow it",
        __doc__ or "",
        handle,
    )
    parser.add_argument("file", metavar="FILE", help="a tree file: .json or .txtpb")
    parser.add_argument(
        "--plain",
        action="store_true",
        help="one line per event even on a terminal (the default when stdout is not one)",
    )
    parser.add_argument(
        "--step",
        action="store_true",
        help="step-wise: stop before every node; Enter steps, n next, c continues (debug.py)",
    )


def handle(args: argparse.Namespace) -> int:
    with connected(args.address) as client:
        if args.step:
            from btexec.client.cli.debug import run_stepping

            return run_stepping(client, args.file)
        return _run(client, args.file, plain=args.plain or not sys.stdout.isatty())


def _run(client: Client, path: str, plain: bool) -> int:
    name = create_operation(client, path)
    events, started = client.watching.around_start(
        name,
        lambda: client.executive.StartOperation(
            ex.StartOperationRequest(name=name), timeout=CALL_TIMEOUT
        ),
    )
    tree = metadata(started).behavior_tree
    follower = _Follower(client, name, tree, plain, events)
    return follower.follow(path)


class _Follower:
    """Reads the event stream on a thread; the main thread draws, and handles Ctrl-C."""

    def __init__(
        self, client: Client, name: str, tree: bt.BehaviorTree, plain: bool, events: EventStream
    ) -> None:
        self.client = client
        self.name = name
        self.tree = tree
        self.plain = plain
        self.live = LiveTree(tree, name)
        self.console = Console(highlight=False)
        self.queue: queue.Queue[object] = queue.Queue()
        self.call = events
        self.cancelled_by_us = False

    def _pump(self) -> None:
        try:
            for event in self.call:
                self.queue.put(event)
        except grpc.RpcError as error:
            if error.code() != grpc.StatusCode.CANCELLED:
                self.queue.put(error)
        self.queue.put(_END)

    def follow(self, path: str) -> int:
        threading.Thread(target=self._pump, name="btexec-watch", daemon=True).start()
        count = sum(1 for _ in walk(build(self.tree)))
        title = f"{self.name}: tree {self.tree.name!r} from {path}, {count} nodes"
        if self.plain:
            print(title, flush=True)
            self._drain(lambda: None)
        else:
            with Live(
                self.live.render(),
                console=self.console,
                auto_refresh=False,
                transient=False,
            ) as live:
                self._drain(lambda: live.update(self.live.render(), refresh=True))
        return self._summary()

    def _drain(self, redraw: Callable[[], None]) -> None:
        """Consumes events until the stream ends; Ctrl-C cancels the operation once.

        SIGINT only counts presses here (a KeyboardInterrupt could land anywhere, even
        between printing an event and the next read); the loop acts on them.
        """
        presses = [0]

        def on_sigint(signum: int, frame: object) -> None:
            presses[0] += 1

        previous = signal.signal(signal.SIGINT, on_sigint)
        handled = 0
        last_draw = 0.0
        try:
            while True:
                if presses[0] > handled:
                    handled = presses[0]
                    self._interrupt()
                try:
                    item = self.queue.get(timeout=REFRESH_SECONDS)
                except queue.Empty:
                    item = None
                if item is _END:
                    break
                if isinstance(item, grpc.RpcError):
                    raise CommandError(
                        f"lost the events of {self.name}: {rpc_message(item, self.client.address)}",
                        EXIT_UNREACHABLE,
                    )
                if isinstance(item, ex.NodeStateEvent):
                    self.live.apply(item)
                    if self.plain:
                        print(event_line(item, self.tree.tree_id, self.client.pool()), flush=True)
                now = time.monotonic()
                if not self.plain and (now - last_draw >= REFRESH_SECONDS or item is None):
                    redraw()
                    last_draw = now
        finally:
            signal.signal(signal.SIGINT, previous)
        if not self.plain:
            redraw()

    def _interrupt(self) -> None:
        if self.cancelled_by_us:
            self.call.cancel()
            raise CommandError(
                f"stopped waiting; {self.name} was asked to cancel", EXIT_INTERRUPTED
            )
        self.cancelled_by_us = True
        print(f"btexec run: Ctrl-C: cancelling {self.name}", file=sys.stderr, flush=True)
        try:
            self.client.executive.CancelOperation(
                ex.CancelOperationRequest(name=self.name), timeout=CALL_TIMEOUT
            )
        except grpc.RpcError as error:
            if error.code() != grpc.StatusCode.FAILED_PRECONDITION:  # it had just ended
                raise

    def _final(self) -> operations_pb2.Operation:
        request = ex.WaitOperationRequest(
            name=self.name, timeout=duration_pb2.Duration(seconds=int(CALL_TIMEOUT))
        )
        result: operations_pb2.Operation = self.client.executive.WaitOperation(
            request, timeout=CALL_TIMEOUT + 5
        )
        return result

    def _summary(self) -> int:
        operation = self._final()
        meta = metadata(operation)
        state = meta.state
        seconds = self.live.elapsed()
        if meta.HasField("start_time") and meta.HasField("end_time"):
            seconds = (meta.end_time.ToNanoseconds() - meta.start_time.ToNanoseconds()) / 1e9
        took = f"in {format_duration(seconds)}, {self.live.progress()}"
        if state == ex.OPERATION_STATE_SUCCEEDED:
            if self.plain:
                print(f"{self.name} SUCCEEDED {took}", flush=True)
            else:
                self.console.print(f"[bold green]{self.name} SUCCEEDED[/] {took}")
            return EXIT_OK
        if state == ex.OPERATION_STATE_CANCELED and self.cancelled_by_us:
            print(f"btexec run: cancelled {self.name} (Ctrl-C); it is CANCELED", file=sys.stderr)
            return EXIT_INTERRUPTED
        failure = node_failure(operation)
        if failure is not None:
            where = f"node #{failure.node_id}"
            if failure.tree_id and failure.tree_id != self.tree.tree_id:
                where = f"node {failure.tree_id}#{failure.node_id}"
            if failure.node_name:
                where += f" {failure.node_name!r}"
            reason = f"{failure_reason_name(failure.failure_reason)}: {failure.failure_message}"
            message = f"{self.name} {operation_state_name(state)} at {where}: {reason}"
        else:
            detail = operation.error.message or "no reason given"
            message = f"{self.name} {operation_state_name(state)}: {detail}"
        print(f"btexec run: {message} ({took})", file=sys.stderr)
        return EXIT_FAILED
