"""Debugging commands (docs/debugging.md): `btexec break`, `step`, `resume`, `disable`, and the
interactive `btexec run FILE --step`.

A NODE is a node id (in the operation's root tree), TREE_ID:NODE_ID, or a node name that is
unique in the operation. `step` and `resume` wait until the operation stops again (at a
breakpoint or the next step) or ends, and print where it stopped.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator

import grpc
from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    Client,
    CommandError,
    add_command,
    connected,
    create_operation,
    metadata,
    operation_name,
    operation_state_name,
    refusal,
)
from btexec.client.progress import event_line
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import OPERATION_ENDS, short_name
from google.protobuf.message import Message

PROMPT = "[Enter] step  [n] next  [c] continue  [q] cancel > "


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    doc = __doc__ or ""
    brk = add_command(sub, "break", "set or delete a breakpoint", doc, _break, operation=True)
    _node_argument(brk)
    brk.add_argument("--after", action="store_true", help="stop once the node is terminal")
    brk.add_argument("--delete", action="store_true", help="delete the breakpoint instead")
    brk.add_argument("--list", action="store_true", help="list the breakpoints (NODE unused)")
    step = add_command(
        sub, "step", "run a suspended operation to the next node", doc, _step, operation=True
    )
    step.add_argument(
        "--next", action="store_true", help="do not stop inside the node it stopped at"
    )
    resume = add_command(
        sub, "resume", "resume a suspended operation", doc, _resume, operation=True
    )
    resume.add_argument(
        "--no-wait", action="store_true", help="return at once, not at the next stop"
    )
    disable = add_command(
        sub, "disable", "skip a node from its next selection", doc, _disable, operation=True
    )
    _node_argument(disable)
    disable.add_argument(
        "--result",
        choices=["succeeded", "failed"],
        help="the state it ends in (default: the one that lets its parent move on)",
    )
    disable.add_argument("--enable", action="store_true", help="run the node again")
    restart = add_command(
        sub, "restart", "run a finished operation again from nodes", doc, _restart, operation=True
    )
    restart.add_argument("nodes", metavar="NODE", nargs="+", help="at most one per Parallel branch")
    restart.add_argument(
        "--clear-blackboard", action="store_true", help="start from an empty blackboard"
    )
    restart.add_argument("--step", action="store_true", help="step-wise from there")


def _node_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "node", metavar="NODE", nargs="?", default="", help="node id, TREE_ID:NODE_ID or name"
    )


def _with_client(args: argparse.Namespace, action: Callable[[Client, str], int]) -> int:
    refused = (
        grpc.StatusCode.INVALID_ARGUMENT,
        grpc.StatusCode.FAILED_PRECONDITION,
        grpc.StatusCode.NOT_FOUND,
    )
    with connected(args.address) as client, refusal(*refused, status=EXIT_USAGE):
        return action(client, operation_name(args.operation))


def _node(client: Client, name: str, text: str) -> tuple[str, int]:
    """(tree_id, node_id) of the NODE argument, checked against the operation's tree."""
    if not text:
        raise CommandError("NODE missing: a node id, TREE_ID:NODE_ID or a node name")
    tree = metadata(client.get_operation(name)).behavior_tree
    if ":" in text:
        tree_id, _, number = text.rpartition(":")
        if number.isdigit():
            return tree_id, int(number)
    if text.isdigit():
        return tree.tree_id, int(text)
    found = [(tree_id, node.id) for tree_id, node in _walk(tree) if node.name == text]
    if len(found) != 1:
        what = "no node" if not found else f"{len(found)} nodes"
        raise CommandError(f"{what} named {text!r} in {name}; give TREE_ID:NODE_ID")
    return found[0]


def _walk(tree: bt.BehaviorTree) -> Iterator[tuple[str, bt.Node]]:
    stack: list[tuple[str, Message]] = [(tree.tree_id, tree.root)]
    while stack:
        tree_id, item = stack.pop()
        if isinstance(item, bt.Node):
            yield tree_id, item
        if isinstance(item, bt.BehaviorTree):
            stack.append((item.tree_id, item.root))
            continue
        for field, value in item.ListFields():
            if field.message_type is not None:
                for inner in value if field.is_repeated else [value]:
                    stack.append((tree_id, inner))


def _break(args: argparse.Namespace) -> int:
    def action(client: Client, name: str) -> int:
        if args.list:
            listed = client.executive.ListBreakpoints(
                ex.ListBreakpointsRequest(name=name), timeout=CALL_TIMEOUT
            )
            for point, decorator in zip(listed.breakpoints, listed.from_decorator, strict=True):
                word = short_name(bt.BreakpointType, point.type)
                origin = "decorator" if decorator else "run time"
                print(f"{point.tree_id}:{point.node_id} {word} ({origin})")
            return EXIT_OK
        tree_id, node_id = _node(client, name, args.node)
        kind = bt.BREAKPOINT_TYPE_AFTER if args.after else bt.BREAKPOINT_TYPE_BEFORE
        point = bt.Breakpoint(tree_id=tree_id, node_id=node_id, type=kind)
        word = "AFTER" if args.after else "BEFORE"
        if args.delete:
            client.executive.DeleteBreakpoint(
                ex.DeleteBreakpointRequest(name=name, breakpoint=point), timeout=CALL_TIMEOUT
            )
            print(f"{name}: deleted the {word} breakpoint on {tree_id}:{node_id}")
        else:
            client.executive.CreateBreakpoint(
                ex.CreateBreakpointRequest(name=name, breakpoint=point), timeout=CALL_TIMEOUT
            )
            print(f"{name}: {word} breakpoint on {tree_id}:{node_id}")
        return EXIT_OK

    return _with_client(args, action)


def _disable(args: argparse.Namespace) -> int:
    def action(client: Client, name: str) -> int:
        tree_id, node_id = _node(client, name, args.node)
        settings = bt.ExecutionSettings(mode=bt.ExecutionSettings.MODE_DISABLED)
        if args.enable:
            settings.mode = bt.ExecutionSettings.MODE_NORMAL
        elif args.result:
            settings.disabled_result_state = (
                bt.ExecutionSettings.DISABLED_RESULT_STATE_FAILED
                if args.result == "failed"
                else bt.ExecutionSettings.DISABLED_RESULT_STATE_SUCCEEDED
            )
        client.executive.SetNodeExecutionSettings(
            ex.SetNodeExecutionSettingsRequest(
                name=name, tree_id=tree_id, node_id=node_id, execution_settings=settings
            ),
            timeout=CALL_TIMEOUT,
        )
        print(f"{name}: {tree_id}:{node_id} {'enabled' if args.enable else 'disabled'}")
        return EXIT_OK

    return _with_client(args, action)


def _restart(args: argparse.Namespace) -> int:
    def action(client: Client, name: str) -> int:
        request = ex.StartOperationRequest(
            name=name,
            keep_blackboard=not args.clear_blackboard,
            execution_mode=ex.EXECUTION_MODE_STEP_WISE if args.step else ex.EXECUTION_MODE_NORMAL,
        )
        for text in args.nodes:
            tree_id, node_id = _node(client, name, text)
            request.recovery_nodes.add(tree_id=tree_id, node_id=node_id)
        started = client.executive.StartOperation(request, timeout=CALL_TIMEOUT)
        print(f"{name}: execution {metadata(started).execution} from {' '.join(args.nodes)}")
        return _until_stop(client.watching.events(name), name, print)

    return _with_client(args, action)


def _step(args: argparse.Namespace) -> int:
    mode = ex.RESUME_MODE_NEXT if args.next else ex.RESUME_MODE_STEP
    return _with_client(args, lambda client, name: _go_on(client, name, mode, wait=True))


def _resume(args: argparse.Namespace) -> int:
    mode = ex.RESUME_MODE_UNSPECIFIED  # keeps a step-wise operation step-wise
    return _with_client(args, lambda client, name: _go_on(client, name, mode, not args.no_wait))


def _go_on(client: Client, name: str, mode: ex.ResumeMode.ValueType, wait: bool) -> int:
    """Resume with the mode; with wait, print the events up to the next stop or the end."""
    resumed = client.executive.ResumeOperation(
        ex.ResumeOperationRequest(name=name, mode=mode),
        timeout=CALL_TIMEOUT,
    )
    if not wait:
        print(f"{name} {operation_state_name(metadata(resumed).state)}")
        return EXIT_OK
    after = metadata(resumed).last_sequence
    return _until_stop(client.watching.events(name, after), name, print)


def _until_stop(stream: Iterator[ex.NodeStateEvent], name: str, show: Callable[[str], None]) -> int:
    for event in stream:
        if not event.HasField("blackboard"):
            show(event_line(event))
        if event.operation_state == ex.OPERATION_STATE_SUSPENDED:
            show(_stopped(name, event))
            return EXIT_OK
        if event.operation_state in OPERATION_ENDS:
            state = operation_state_name(event.operation_state)
            show(f"{name} {state}")
            return EXIT_OK if event.operation_state == ex.OPERATION_STATE_SUCCEEDED else EXIT_FAILED
    return EXIT_OK


def _stopped(name: str, event: ex.NodeStateEvent) -> str:
    if event.node_id:
        node = f"{event.node_name!r} ({event.tree_id}:{event.node_id})"
        return f"{name} SUSPENDED at {node}: {event.failure_message}"
    return f"{name} SUSPENDED"


def run_stepping(client: Client, path: str) -> int:
    """`btexec run FILE --step`: start step-wise, stop before every node and ask what next."""
    name = create_operation(client, path)
    stream, started = client.watching.around_start(
        name,
        lambda: client.executive.StartOperation(
            ex.StartOperationRequest(name=name, execution_mode=ex.EXECUTION_MODE_STEP_WISE),
            timeout=CALL_TIMEOUT,
        ),
    )
    print(
        f"{name}: tree {metadata(started).behavior_tree.name!r} from {path}, step-wise", flush=True
    )
    while True:
        status = _until_stop(stream, name, lambda line: print(line, flush=True))
        state = metadata(client.get_operation(name)).state
        if state != ex.OPERATION_STATE_SUSPENDED:
            return status
        answer = _ask()
        if answer == "q":
            client.executive.CancelOperation(
                ex.CancelOperationRequest(name=name), timeout=CALL_TIMEOUT
            )
            continue
        mode = {"c": ex.RESUME_MODE_CONTINUE, "n": ex.RESUME_MODE_NEXT}.get(
            answer, ex.RESUME_MODE_STEP
        )
        client.executive.ResumeOperation(
            ex.ResumeOperationRequest(name=name, mode=mode), timeout=CALL_TIMEOUT
        )


def _ask() -> str:
    print(PROMPT, end="", flush=True)
    line = sys.stdin.readline()
    if not line:  # end of input: run to the end
        print()
        return "c"
    return line.strip().lower()[:1]
