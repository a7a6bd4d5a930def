"""Debugging one operation: breakpoints, step-wise execution and disabled nodes (issue 12).

Every node calls in at two boundaries, only while an operation has something to debug
(`ExecutionContext.debugger` is None otherwise, so a plain run pays one attribute test):

- `selected()`, once the node is SELECTED and before its condition and RUNNING: a BEFORE
  breakpoint or a step stops there; a disabled node is then skipped (`skip()`).
- `finished()`, once the node is terminal and before its parent goes on: an AFTER breakpoint.

A stop suspends the whole operation through the same suspension as SuspendOperation and
Debug nodes (`ExecutionContext.hold`): Parallel siblings let their in-flight skills finish
and select no new node until the resume. The operation's SUSPENDED event names the node and
says why ("breakpoint BEFORE", "breakpoint AFTER", "step").

Breakpoints and settings come from the tree's decorators and from the ExecutiveService at
run time (by tree_id and node_id); run-time ones stay with the operation across reruns.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, TypeAlias

from btexec.server.events import INT64_TYPE_URL
from btexec.server.failures import Failure
from btexec.server.nodes.base import FAILED, SELECTED, SUCCEEDED, RuntimeNode
from btexec.server.nodes.choices import Branch, Selector
from btexec.server.nodes.repeats import CountedLoop, Retry
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import known, short_name
from google.protobuf import wrappers_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.compiler import CompiledTree
    from btexec.server.context import ExecutionContext
    from btexec.server.events import EventRecord

Key = tuple[str, int]
BreakpointKind: TypeAlias = bt.BreakpointType.ValueType
BEFORE = bt.BREAKPOINT_TYPE_BEFORE
AFTER = bt.BREAKPOINT_TYPE_AFTER
DISABLED = bt.ExecutionSettings.MODE_DISABLED
RESULT_SUCCEEDED = bt.ExecutionSettings.DISABLED_RESULT_STATE_SUCCEEDED
RESULT_FAILED = bt.ExecutionSettings.DISABLED_RESULT_STATE_FAILED
SKIPPED = "disabled (execution_settings): skipped"
DONE = "counted as done: before the restart node"
CHOOSERS = {"selector": "Selector", "branch": "Branch"}  # a restart replays their last choice


class DebugError(Exception):
    """Bad debugging input; `kind` is an operations.ErrorKind value (invalid, not_found,
    precondition), mapped by the service layer."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message


def type_name(kind: int) -> str:
    return short_name(bt.BreakpointType, kind)


def check_tree(compiled: CompiledTree) -> str:
    """The first bad debugging decorator of a compiled tree ("" when all are valid): an
    unknown breakpoint type or execution mode arrives as a plain number on the wire."""
    for index in compiled.decorated:
        message, runtime = compiled.messages[index], compiled.runtimes[index]
        decorators = message.decorators
        where = f"node {runtime.node_id} of tree '{runtime.tree_id}': decorators"
        if decorators.breakpoint not in known(bt.BreakpointType):
            return f"{where}.breakpoint: unknown type {decorators.breakpoint} (BEFORE or AFTER)"
        if decorators.HasField("execution_settings"):
            problem = check_settings(decorators.execution_settings)
            if problem:
                return f"{where}.execution_settings.{problem}"
    return ""


def check_settings(settings: bt.ExecutionSettings) -> str:
    if settings.mode not in known(bt.ExecutionSettings.Mode):
        return f"mode: unknown mode {settings.mode} (NORMAL or DISABLED)"
    if settings.disabled_result_state not in known(bt.ExecutionSettings.DisabledResultState):
        return (
            f"disabled_result_state: unknown state {settings.disabled_result_state} "
            "(SUCCEEDED or FAILED)"
        )
    return ""


class Debugger:
    """One operation's breakpoints, execution settings and step mode."""

    def __init__(self, compiled: CompiledTree) -> None:
        self.compiled = compiled
        self.runtime_breakpoints: dict[tuple[str, int, BreakpointKind], None] = {}  # in order
        self.runtime_settings: dict[Key, bt.ExecutionSettings] = {}
        self.step_wise = False
        self.over: Key | None = None  # NEXT: no step stop inside this node's subtree
        self.cause: Key | None = None  # the node of the last stop
        self._decorated: (
            tuple[dict[Key, set[BreakpointKind]], dict[Key, bt.ExecutionSettings]] | None
        ) = None
        self._nodes: dict[Key, RuntimeNode] | None = None
        self._parents: dict[Key, tuple[Key, str]] | None = None
        # A restart from nodes (recovery_nodes): those not reached yet, their strict
        # ancestors, the Retry/Loop counters to start from, the nodes skipped as done.
        self.pending: set[Key] = set()
        self._paths: set[Key] = set()
        self._counters: dict[Key, int] = {}
        # The counters a restart started from, and in which execution: the count of a node
        # without a counter key in that execution is its start plus its runs since.
        self._started: tuple[int, dict[Key, int]] = (0, {})
        self._done: set[Key] = set()
        self._counted_done: set[Key] = set()  # skipped as done, until their AFTER boundary
        self._choices: dict[Key, Key] = {}  # a Selector/Branch on a path -> its child to take

    # -- what is set -----------------------------------------------------------

    def decorated(self) -> tuple[dict[Key, set[BreakpointKind]], dict[Key, bt.ExecutionSettings]]:
        """The decorators' breakpoints and settings, read once from the nodes that carry
        decorators (CompiledTree.decorated)."""
        if self._decorated is None:
            points: dict[Key, set[BreakpointKind]] = {}
            settings: dict[Key, bt.ExecutionSettings] = {}
            compiled = self.compiled
            for index in compiled.decorated:
                message, runtime = compiled.messages[index], compiled.runtimes[index]
                key = (runtime.tree_id, runtime.node_id)
                if message.decorators.breakpoint:
                    points[key] = {message.decorators.breakpoint}
                if message.decorators.HasField("execution_settings"):
                    settings[key] = message.decorators.execution_settings
            self._decorated = (points, settings)
        return self._decorated

    def active(self) -> bool:
        points, settings = self.decorated()
        return bool(
            self.pending
            or self.step_wise
            or self.runtime_breakpoints
            or self.runtime_settings
            or points
            or settings
        )

    def node(self, tree_id: str, node_id: int) -> RuntimeNode:
        """The node an RPC names; INVALID_ARGUMENT naming the ids when there is none."""
        if self._nodes is None:
            self._nodes = {(r.tree_id, r.node_id): r for r in self.compiled.runtimes}
        runtime = self._nodes.get((tree_id, node_id))
        if runtime is None:
            trees = sorted({r.tree_id for r in self.compiled.runtimes})
            raise DebugError(
                "invalid",
                f"no node {node_id} in tree '{tree_id}' of this operation (its trees: "
                f"{', '.join(repr(t) for t in trees[:10])}{' ...' if len(trees) > 10 else ''})",
            )
        return runtime

    def breakpoints(self) -> Iterator[tuple[bt.Breakpoint, bool]]:
        """Every breakpoint and whether it is a decorator's."""
        for tree_id, node_id, kind in self.runtime_breakpoints:
            yield bt.Breakpoint(tree_id=tree_id, node_id=node_id, type=kind), False
        for (tree_id, node_id), kinds in self.decorated()[0].items():
            for kind in kinds:
                yield bt.Breakpoint(tree_id=tree_id, node_id=node_id, type=kind), True

    def add_breakpoint(self, point: bt.Breakpoint) -> bt.Breakpoint:
        if point.type not in (BEFORE, AFTER):
            raise DebugError(
                "invalid", f"breakpoint.type: {point.type} is not BEFORE (1) or AFTER (2)"
            )
        self.node(point.tree_id, point.node_id)
        self.runtime_breakpoints[(point.tree_id, point.node_id, point.type)] = None
        return point

    def delete_breakpoint(self, point: bt.Breakpoint) -> None:
        key = (point.tree_id, point.node_id, int(point.type))
        if key not in self.runtime_breakpoints:
            self.node(point.tree_id, point.node_id)
            raise DebugError(
                "not_found",
                f"no run-time {type_name(point.type)} breakpoint on node {point.node_id} of "
                f"tree '{point.tree_id}' (a decorator's cannot be deleted at run time)",
            )
        del self.runtime_breakpoints[key]

    def set_settings(self, tree_id: str, node_id: int, settings: bt.ExecutionSettings) -> None:
        runtime = self.node(tree_id, node_id)
        problem = check_settings(settings)
        if problem:
            raise DebugError("invalid", f"execution_settings.{problem}")
        if runtime.state not in _NOT_ACTIVE:
            raise DebugError(
                "precondition",
                f"node {node_id} of tree '{tree_id}' is "
                f"{short_name(bt.NodeState, runtime.state)}"
                "; execution settings change only for a node not selected now",
            )
        copy = bt.ExecutionSettings()
        copy.CopyFrom(settings)
        self.runtime_settings[(tree_id, node_id)] = copy

    def resume(self, mode: int) -> None:
        """ResumeOperation's mode: CONTINUE ends step-wise mode, STEP and NEXT start it."""
        if mode == ex.RESUME_MODE_CONTINUE:
            self.step_wise = False
            self.over = None
        elif mode == ex.RESUME_MODE_STEP:
            self.step_wise = True
            self.over = None
        elif mode == ex.RESUME_MODE_NEXT:
            self.step_wise = True
            self.over = self.cause

    # -- the node boundaries -----------------------------------------------------

    async def selected(self, node: RuntimeNode, ctx: ExecutionContext) -> bool:
        """A SELECTED node: stop for a BEFORE breakpoint or a step; True if it is to be
        skipped (disabled, or before the node a restart starts from)."""
        key = (node.tree_id, node.node_id)
        if self.pending and self._fast_forward(node, key, ctx):
            return True
        if self._has(key, BEFORE):
            await self._stop(node, ctx, "breakpoint BEFORE")
        elif self.step_wise and not self._inside_over(key):
            await self._stop(node, ctx, "step")
        settings = self.runtime_settings.get(key) or self.decorated()[1].get(key)
        return settings is not None and settings.mode == DISABLED

    async def finished(self, node: RuntimeNode, ctx: ExecutionContext) -> None:
        key = (node.tree_id, node.node_id)
        if key in self._counted_done:  # it did not run in this execution: no AFTER stop
            self._counted_done.discard(key)
            return
        if self._has(key, AFTER):
            await self._stop(node, ctx, "breakpoint AFTER")

    def skip(self, node: RuntimeNode, ctx: ExecutionContext) -> Failure | None:
        """A disabled node: SELECTED -> its result state at once, reason DISABLED."""
        key = (node.tree_id, node.node_id)
        if key in self._done:
            return self._skip_done(node, key, ctx)
        settings = self.runtime_settings.get(key) or self.decorated()[1][key]
        result: int = settings.disabled_result_state
        if not result:
            parent = self.parents().get(key)
            result = RESULT_FAILED if parent is not None and parent[1] == "fallback" else 0
        node.failure_reason = bt.FAILURE_REASON_DISABLED
        node.failure_message = SKIPPED
        if result == RESULT_FAILED:
            node.transition(ctx, FAILED, bt.FAILURE_REASON_DISABLED, SKIPPED)
            return node.fail(bt.FAILURE_REASON_DISABLED, SKIPPED)
        node.transition(ctx, SUCCEEDED, bt.FAILURE_REASON_DISABLED, SKIPPED)
        return None

    # -- restart from nodes ------------------------------------------------------

    def plan_restart(self, points: list[Key], history: list[EventRecord]) -> None:
        """Check the nodes a restart starts from and plan it; `history` is the last
        execution's events (for the counters). DebugError names what is wrong."""
        parents = self.parents()
        paths: dict[Key, Key] = {}  # a strict ancestor -> the recovery node under it
        via: dict[Key, tuple[Key, Key]] = {}  # a strict ancestor -> (its child on the way, node)
        for point in points:
            runtime = self.node(*point)
            if points.count(point) > 1:
                raise DebugError("invalid", f"recovery_nodes: {_name(runtime)} is given twice")
            if point in paths:
                raise DebugError(
                    "invalid",
                    f"recovery_nodes: {_name(runtime)} holds {_name(self.node(*paths[point]))}, "
                    "also given",
                )
            below = point  # the child of `ancestor` on the way to point
            up = parents.get(point)
            while up is not None:
                ancestor, kind = up
                if kind in CHOOSERS:
                    self._check_choice(runtime, ancestor, below, kind, history)
                if ancestor in points:
                    raise DebugError(
                        "invalid",
                        f"recovery_nodes: {_name(runtime)} is inside "
                        f"{_name(self.node(*ancestor))}, also given",
                    )
                known = via.get(ancestor)
                if known is not None and known[0] != below and kind != "parallel":
                    raise DebugError(
                        "invalid",
                        f"recovery_nodes: {_name(runtime)} and {_name(self.node(*known[1]))} "
                        f"are both under {kind} {_name(self.node(*ancestor))}: at most one per "
                        "Parallel branch",
                    )
                if known is None:
                    via[ancestor] = (below, point)
                    paths[ancestor] = point
                below = ancestor
                up = parents.get(ancestor)
        self.pending = set(points)
        self._paths = set(paths)
        self._done = set()
        self._counters = self._counters_from(history)
        self._started = (0, {})
        self._choices = {
            ancestor: child
            for ancestor, (child, _) in via.items()
            if parents.get(child, (None, ""))[1] in CHOOSERS
        }

    def clear_restart(self) -> None:
        self.pending = set()
        self._paths = set()
        self._counters = {}
        self._done = set()
        self._choices = {}

    def _check_choice(
        self,
        runtime: RuntimeNode,
        chooser: Key,
        child: Key,
        kind: str,
        history: list[EventRecord],
    ) -> None:
        """A restart node under a Selector or Branch: the last execution's events must show
        it chose the child on the way (its last SELECTED child after its own last SELECTED),
        so replaying that choice (`choice()`) continues the run where it was. Otherwise
        INVALID_ARGUMENT naming what it chose."""
        node = self.node(*chooser)
        options = {(c.tree_id, c.node_id): c for c in _options(node)}
        chosen: Key | None = None
        for event in history:
            if event.new_state != SELECTED or event.operation_state:
                continue
            key = (event.tree_id, event.node_id)
            if key == chooser:
                chosen = None
            elif key in options:
                chosen = key
        if chosen == child:
            return
        what = "chose no branch" if chosen is None else f"chose {_name(options[chosen])}"
        raise DebugError(
            "invalid",
            f"recovery_nodes: {_name(runtime)} is under {CHOOSERS[kind]} {_name(node)}, whose "
            f"last execution {what}, not {_name(self.node(*child))}: a restart replays the "
            f"last choice; restart from a node of that branch, or from the {CHOOSERS[kind]}",
        )

    def choice(self, node: RuntimeNode) -> RuntimeNode | None:
        """The child a Selector or Branch on a restart path takes without evaluating its
        conditions (the one its last execution chose, `_check_choice`); None otherwise.
        Once only: when the node runs again (a Loop's next iteration) it chooses anew."""
        if not self._choices:
            return None
        child = self._choices.pop((node.tree_id, node.node_id), None)
        return None if child is None else self.node(*child)

    def restored_count(self, node: RuntimeNode, execution: int) -> int:
        """The count a Retry or Loop on a restart path starts from (nodes/counter.py), once:
        its next run (an enclosing Loop's next iteration) starts from 0 again."""
        key = (node.tree_id, node.node_id)
        if key not in self._counters or key not in self._paths:
            return 0
        count = self._counters.pop(key)
        if self._started[0] != execution:
            self._started = (execution, {})
        self._started[1][key] = count
        return count

    def _counters_from(self, history: list[EventRecord]) -> dict[Key, int]:
        """For each Retry and Loop (while or for-each) on a restart path: its count as it
        stood when its child last started, so that run is the one run again (a for-each's
        item with it) and none before it. With a counter key, the key's last write before
        that start (the node's own, one from outside, or a restart's); without, the runs of
        the child since the node's last SELECTED, counted on from where a restart started
        it (a node SELECTED first in an execution that was itself a restart)."""
        execution = history[0].execution if history else 0
        started = self._started[1] if self._started[0] == execution else {}
        counters: dict[Key, int] = {}
        for key in self._paths:
            runtime = self.node(*key)
            if isinstance(runtime, Retry):
                child = runtime.child
            elif isinstance(runtime, CountedLoop):
                child = runtime.do
            else:
                continue
            child_key = (child.tree_id, child.node_id)
            counter_key = runtime.counter_key
            entries = runs = 0
            base = 0
            written: int | None = None  # the counter key's value, once written
            at_start: int | None = None  # its value when the child last started
            for event in history:
                if counter_key and event.key == counter_key:
                    written = _count(event)
                    continue
                if event.new_state != SELECTED or event.operation_state:
                    continue
                here = (event.tree_id, event.node_id)
                if here == key:
                    base = started.get(key, 0) if entries == 0 else 0
                    entries += 1
                    runs = 0
                    written = at_start = None
                elif here == child_key:
                    runs += 1
                    at_start = written
            counters[key] = at_start if at_start is not None else base + max(runs - 1, 0)
        return counters

    def _fast_forward(self, node: RuntimeNode, key: Key, ctx: ExecutionContext) -> bool:
        """Whether a node is skipped as done: a child of a restart path that is off it."""
        parent = self.parents().get(key)
        if key in self.pending:
            self.pending.discard(key)
            self._paths = {ancestor for ancestor in self._paths if self._leads_to_pending(ancestor)}
            return False
        if parent is None or parent[0] not in self._paths:
            return False
        if key in self._paths:
            return False
        self._done.add(key)
        return True

    def _leads_to_pending(self, ancestor: Key) -> bool:
        return any(self._below(ancestor, point) for point in self.pending)

    def _below(self, ancestor: Key, key: Key) -> bool:
        """Whether ``key`` is a descendant of ``ancestor`` (not ``ancestor`` itself)."""
        parents = self.parents()
        up = parents.get(key)
        while up is not None:
            if up[0] == ancestor:
                return True
            up = parents.get(up[0])
        return False

    def _skip_done(self, node: RuntimeNode, key: Key, ctx: ExecutionContext) -> Failure | None:
        """Done before the restart node: SUCCEEDED, or FAILED where only a failure moves the
        parent on (a Fallback try; a Retry's child when the restart is in its recovery)."""
        self._done.discard(key)
        self._counted_done.add(key)
        parent = self.parents().get(key)
        fails = False
        if parent is not None:
            runtime = self.node(*parent[0])
            fails = parent[1] == "fallback" or (
                isinstance(runtime, Retry) and runtime.child is node
            )
        node.failure_message = DONE
        if fails:
            node.transition(ctx, FAILED, bt.FAILURE_REASON_UNSPECIFIED, DONE)
            return node.fail(bt.FAILURE_REASON_UNSPECIFIED, DONE)
        node.transition(ctx, SUCCEEDED, bt.FAILURE_REASON_UNSPECIFIED, DONE)
        return None

    def _has(self, key: Key, kind: int) -> bool:
        if (key[0], key[1], kind) in self.runtime_breakpoints:
            return True
        kinds = self.decorated()[0].get(key)
        return kinds is not None and kind in kinds

    def _inside_over(self, key: Key) -> bool:
        return self.over is not None and self._below(self.over, key)

    async def _stop(self, node: RuntimeNode, ctx: ExecutionContext, why: str) -> None:
        self.cause = (node.tree_id, node.node_id)
        ctx.suspend_requested = True  # Parallel siblings stop at their next node boundary
        await ctx.hold((node.tree_id, node.node_id, node.name, why))

    def parents(self) -> dict[Key, tuple[Key, str]]:
        """Each node's parent and the parent's kind, from the tree message (built once)."""
        if self._parents is None:
            parents: dict[Key, tuple[Key, str]] = {}
            tree = self.compiled.tree
            stack: list[tuple[str, bt.Node]] = [(tree.tree_id, tree.root)]
            while stack:
                tree_id, message = stack.pop()
                here = ((tree_id, message.id), message.WhichOneof("kind") or "")
                for child_tree, child in _children(message, tree_id):
                    parents[(child_tree, child.id)] = here
                    stack.append((child_tree, child))
            self._parents = parents
        return self._parents


_NOT_ACTIVE = frozenset(
    {
        bt.NODE_STATE_UNSPECIFIED,
        bt.NODE_STATE_ACCEPTED,
        bt.NODE_STATE_SUCCEEDED,
        bt.NODE_STATE_FAILED,
        bt.NODE_STATE_CANCELED,
    }
)


def _children(message: Message, tree_id: str) -> Iterator[tuple[str, bt.Node]]:
    """The nodes directly under a node, whatever field holds them (children, tries, do,
    a SubTree's or a subtree condition's root with its own tree id): read from the message
    itself, so a new node kind needs no change here."""
    stack: list[Message] = [message]
    while stack:
        current = stack.pop()
        for field, value in current.ListFields():
            if field.message_type is None or field.message_type.GetOptions().map_entry:
                continue
            values = value if field.is_repeated else [value]
            for item in values:
                if isinstance(item, bt.Node):
                    yield tree_id, item
                elif isinstance(item, bt.BehaviorTree):
                    if item.HasField("root"):
                        yield item.tree_id, item.root
                elif isinstance(item, Message):
                    stack.append(item)


def _options(node: RuntimeNode) -> list[RuntimeNode]:
    """The children a Selector or Branch chooses among (not its conditions' trees)."""
    if isinstance(node, Selector):
        return [child for _, child in node.branches]
    if isinstance(node, Branch):
        return [child for child in (node.then_node, node.else_node) if child is not None]
    return []


def _count(event: EventRecord) -> int | None:
    """A counter's value from the write of its key: an int from the node's own counter, an
    Int64Value from another writer (a Data node); None when removed or not an int."""
    if isinstance(event.value, int):
        return event.value
    if isinstance(event.value, bytes) and event.type_url == INT64_TYPE_URL:
        return wrappers_pb2.Int64Value.FromString(event.value).value
    return None


def _name(node: RuntimeNode) -> str:
    return f"node {node.label()} of tree '{node.tree_id}'"
