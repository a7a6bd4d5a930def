"""Turns a BehaviorTree message into runtime nodes, validating everything first.

Every problem is reported with the path of the node or field it concerns,
e.g. `root.sequence.children[2].task: unknown skill 'grasp'`. CEL is
compiled here, once per tree, so a syntax error never reaches run time.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, cast

from btexec.server import conditions as cond
from btexec.server import durations
from btexec.server.assignments import ParameterPath, PathError, check_path, parse_path
from btexec.server.cel import (
    CelCompileError,
    CelCostEstimateError,
    CelError,
    Expression,
    compile_expression,
)
from btexec.server.cel_values import cel_type_name
from btexec.server.context import SkillInvoker
from btexec.server.extended_status import StatusMatch, emit_settings
from btexec.server.memory import LARGE_TREE_NODES, release_free_memory
from btexec.server.names import too_long
from btexec.server.nodes.base import RuntimeNode
from btexec.server.nodes.building import TreeError as TreeError  # callers import it from here
from btexec.server.nodes.for_each import ForEachLoop
from btexec.server.nodes.kinds import KINDS
from btexec.server.nodes.leaves import RemoveValue, SetValue
from btexec.server.nodes.task import Task
from btexec.server.nodes.tree_call import TreeCall
from btexec.server.resources.binding import BindingError, TaskEquipment, bind, equipment_of
from btexec.server.tree_walk import count_nodes
from btexec.skills.quoting import quote
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import skill_pb2
from celpy import celtypes
from google.protobuf import any_pb2
from google.protobuf.descriptor import Descriptor
from google.protobuf.message import DecodeError, Message

if TYPE_CHECKING:
    from btexec.server.tree_registry import RegisteredTree

TREE_ID = re.compile(r"[a-zA-Z0-9][a-zA-Z0-9_-]*\Z")


class TreeSource(Protocol):
    """The registered trees a Task may call (btexec.server.tree_registry)."""

    def get(self, tree_id: str) -> RegisteredTree | None: ...


DECODABLE_DEPTH = 47
"""The deepest tree a request can carry, and the largest --max-depth: protobuf decodes at most
100 nested messages, and a level of Sequence, Parallel, Retry, Loop or Branch takes 2 (SubTree,
Selector and Fallback levels take 3, so 31 of them fit; a condition tree's level up to 5)."""


DEFAULT_MAX_NODES = 50_000
"""The largest tree accepted by default. Parsing, copying and serializing a tree are single C
calls on the event loop: bench/large_tree_calls.py measured each of Create, Start and Get at
up to ~40 ms of loop hold for 50,000 nodes on 2 shared cores, and 60-95 ms for 100,000, past
DESIGN's 50 ms. A larger --max-nodes trades that responsiveness for size."""


@dataclass
class Limits:
    max_nodes: int = DEFAULT_MAX_NODES
    max_depth: int = DECODABLE_DEPTH
    # What a client may pile up (each a `btexec serve` flag; README "Limits").
    max_tree_bytes: int = 2 * 1024 * 1024  # a CreateOperation request, serialized
    max_live_operations: int = 1000  # ACCEPTED, RUNNING, SUSPENDED or CANCELING at once
    max_live_nodes: int = 1_000_000  # their nodes together (about 1.2 GB at most)
    max_watchers: int = 1000  # open WatchOperation streams, all operations together
    max_watchers_per_operation: int = 100


@dataclass
class CompiledTree:
    """The runtime root plus every node's message and runtime node, for reporting state
    (two parallel lists: a pair per node cost a tuple, 56 bytes, each)."""

    tree: bt.BehaviorTree
    root: RuntimeNode
    messages: list[bt.Node] = field(default_factory=list)
    runtimes: list[RuntimeNode] = field(default_factory=list)  # runtimes[i] runs messages[i]
    _failed: list[int] = field(default_factory=list)  # nodes rendered with a failure
    # The nodes that carry decorators (indices into messages): the debugger's checks and its
    # breakpoints read these instead of asking every node of a large tree at each start.
    decorated: list[int] = field(default_factory=list)
    fresh: bool = True  # no node has run yet: each is as built, reset has nothing to do

    def nodes(self) -> list[RuntimeNode]:
        return self.runtimes

    def render(self) -> bt.BehaviorTree:
        """The tree with each node's current state, reason and message.

        Most nodes have no failure: their reason and message are written only when they
        have one, or had one at the previous render (`_failed`), not three fields for every
        node (each write is a protobuf call: at 10,000 nodes, ~9 ms of a finished run's
        ~70 ms went to rendering its row, bench/control_flow.py)."""
        failed_before, failed = self._failed, []
        messages = self.messages
        for index, runtime in enumerate(self.runtimes):
            message = messages[index]
            message.state = runtime.state
            if runtime.failure_reason or runtime.failure_message:
                message.failure_reason = runtime.failure_reason
                message.failure_message = runtime.failure_message
                failed.append(index)
        for index in failed_before:
            runtime = self.runtimes[index]
            if not (runtime.failure_reason or runtime.failure_message):
                messages[index].failure_reason = runtime.failure_reason
                messages[index].failure_message = runtime.failure_message
        self._failed = failed
        return self.tree

    def reset(self) -> None:
        """Every node ACCEPTED, without a failure, before an execution starts (a new
        operation's tree is so already: 1-2% of a short run went to resetting it)."""
        if self.fresh:
            self.fresh = False
            return
        for runtime in self.runtimes:
            runtime.reset()


AnyResolver = Callable[[any_pb2.Any], Message]


class _Site:
    """The `Site` (nodes/building.py) of one node being built: the compiler's services bound
    to its place (tree, id, depth), so a kind's builder needs none of them."""

    __slots__ = ("args", "compiler", "depth", "here", "ids")

    def __init__(
        self,
        compiler: _Compiler,
        here: str,
        args: tuple[str, int, str],
        ids: dict[int, str],
        depth: int,
    ) -> None:
        self.compiler = compiler
        self.here = here
        self.args = args
        self.ids = ids
        self.depth = depth

    def child(self, message: bt.Node, path: str) -> RuntimeNode:
        return self.compiler.node(message, path, self.args[0], self.ids, self.depth + 1)

    def condition(self, message: bt.Condition, path: str) -> cond.Condition:
        return self.compiler.condition(message, path, self.args[0], self.args[1], self.depth)

    def counter(self, key: str, path: str) -> contextlib.AbstractContextManager[None]:
        return self.compiler.counter(key, path)

    def subtree(self, tree: bt.BehaviorTree, path: str) -> RuntimeNode:
        tree_id, node_id = self.args[0], self.args[1]
        return self.compiler.tree(tree, path, f"{tree_id}-{node_id}", self.depth + 1)

    def task(self, message: bt.TaskNode) -> RuntimeNode:
        return self.compiler.task(message, self.here, self.args, self.depth)

    def data(self, message: bt.DataNode) -> RuntimeNode:
        return self.compiler.data(message, self.here, self.args)

    def for_each(self, message: bt.LoopNode) -> RuntimeNode:
        return self.compiler.for_each(message, self.here, self.args, self.child)


class _Compiler:
    def __init__(
        self,
        skills: SkillInvoker,
        resolve: AnyResolver,
        limits: Limits,
        trees: TreeSource | None = None,
        within: str = "",
    ) -> None:
        self.skills = skills
        self.trees = trees
        # The registered trees being expanded, outermost first (recursion is refused).
        self.calling: list[str] = [within] if within else []
        self.prefix = ""  # inside a call's copy: its explicit tree ids get this prefix
        self.resolve = resolve
        self.limits = limits
        self.messages: list[bt.Node] = []
        self.decorated: list[int] = []  # indices into messages (CompiledTree.decorated)
        self.runtimes: list[RuntimeNode] = []
        self.tree_ids: dict[str, str] = {}
        self.count = 0
        self.compiled: dict[tuple[str, bool], Expression] = {}
        self.counters: dict[str, str] = {}  # counter keys of the enclosing Loops/Retries
        self.parameters: dict[tuple[type[Message], bytes], Message] = {}

    # -- trees ---------------------------------------------------------------

    def tree(self, tree: bt.BehaviorTree, path: str, default_id: str, depth: int) -> RuntimeNode:
        if not tree.tree_id:
            tree.tree_id = default_id
        elif problem := too_long(tree.tree_id, "tree_id"):
            raise TreeError(path or "behavior_tree", problem)
        elif not TREE_ID.match(tree.tree_id):
            raise TreeError(
                _join(path, "tree_id"), f"'{tree.tree_id}' must match [a-zA-Z0-9][a-zA-Z0-9_-]*"
            )
        elif self.prefix:  # a tree inside a called tree's copy: made unique per call
            tree.tree_id = f"{self.prefix}-{tree.tree_id}"
        if tree.tree_id in self.tree_ids:
            raise TreeError(
                _join(path, "tree_id"),
                f"duplicate tree id '{tree.tree_id}' (also at {self.tree_ids[tree.tree_id]})",
            )
        self.tree_ids[tree.tree_id] = path
        if not tree.HasField("root"):
            raise TreeError(_join(path, "root"), "missing: a tree needs a root node")
        ids: dict[int, str] = {}
        return self.node(tree.root, _join(path, "root"), tree.tree_id, ids, depth)

    # -- nodes ---------------------------------------------------------------

    def node(
        self, node: bt.Node, path: str, tree_id: str, ids: dict[int, str], depth: int
    ) -> RuntimeNode:
        self.count += 1
        if self.count > self.limits.max_nodes:
            raise TreeError(
                path,
                f"tree has more than {self.limits.max_nodes} nodes (the executive's limit, "
                "--max-nodes)",
            )
        if depth > self.limits.max_depth:
            raise TreeError(
                path, f"tree is deeper than {self.limits.max_depth} levels (the executive's limit)"
            )
        if node.id == 0:
            raise TreeError(path, "node id missing (ids are non-zero and unique in their tree)")
        if node.id in ids:
            raise TreeError(
                path, f"duplicate node id {node.id} in tree '{tree_id}' (also at {ids[node.id]})"
            )
        ids[node.id] = path
        kind = node.WhichOneof("kind")
        if kind is None:
            raise TreeError(
                path,
                f"node {node.id} has no kind (set one of task, sequence, "
                "parallel, selector, fallback, retry, loop, branch, data, fail, "
                "sub_tree, debug)",
            )
        site = _Site(self, f"{path}.{kind}", (tree_id, node.id, node.name), ids, depth)
        runtime = KINDS[kind](node, site)
        decorated = node.HasField("decorators")
        if decorated and node.decorators.HasField("condition"):
            runtime.condition = self.condition(
                node.decorators.condition, f"{path}.decorators.condition", tree_id, node.id, depth
            )
        if decorated and node.decorators.HasField("on_failure"):
            emit, field_name, problem = emit_settings(node.decorators.on_failure)
            if problem:
                raise TreeError(f"{path}.decorators.on_failure.{field_name}", problem)
            runtime.on_failure = emit
        if node.failure_reason or node.failure_message:  # output only: a tree sent back
            node.ClearField("failure_reason")  # (CompiledTree.render writes them only
            node.ClearField("failure_message")  # where a node has or had a failure)
        if decorated:
            self.decorated.append(len(self.messages))
        self.messages.append(node)
        self.runtimes.append(runtime)
        return runtime

    def for_each(
        self,
        loop: bt.LoopNode,
        path: str,
        args: tuple[str, int, str],
        child: Callable[[bt.Node, str], RuntimeNode],
    ) -> RuntimeNode:
        """A for-each Loop (nodes/for_each.py): one generator, a value key, no while or
        max_times (Flowstate refuses max_times too: a while over the counter does that)."""
        spec = loop.for_each
        fpath = f"{path}.for_each"
        if loop.max_times:
            raise TreeError(
                f"{path}.max_times",
                "cannot be combined with for_each (use a while condition over the counter)",
            )
        if loop.HasField("while"):
            raise TreeError(f"{path}.while", "cannot be combined with for_each")
        if not loop.HasField("do"):
            raise TreeError(f"{path}.do", "missing: a Loop needs a do child")
        value_key = spec.value_blackboard_key
        if not value_key:
            raise TreeError(f"{fpath}.value_blackboard_key", "missing")
        if value_key == loop.loop_counter_key:
            raise TreeError(f"{fpath}.value_blackboard_key", "is the loop_counter_key too")
        source = spec.WhichOneof("generator")
        if source is None:
            raise TreeError(fpath, "set generator_cel_expression or protos")
        generator = None
        protos: tuple[any_pb2.Any, ...] = ()
        if source == "generator_cel_expression":
            gpath = f"{fpath}.generator_cel_expression"
            generator = self.expression(spec.generator_cel_expression, gpath)
            with contextlib.suppress(CelError):  # reads the blackboard: checked when it runs
                constant = generator.evaluate({})
                if not isinstance(constant, list):
                    raise TreeError(
                        gpath,
                        f"generator {quote(generator.text)} is {cel_type_name(constant)}, "
                        "not a list",
                    )
        else:
            for i, item in enumerate(spec.protos.items):
                try:
                    self.resolve(item)
                except (KeyError, ValueError, DecodeError) as error:
                    raise TreeError(f"{fpath}.protos.items[{i}]", _unquote(error)) from None
            protos = tuple(spec.protos.items)
        with self.counter(loop.loop_counter_key, f"{path}.loop_counter_key"):
            do = child(loop.do, f"{path}.do")
        return ForEachLoop(*args, do, generator, protos, value_key, loop.loop_counter_key)

    @contextlib.contextmanager
    def counter(self, key: str, path: str) -> Iterator[None]:
        """A Loop/Retry counter key may not be one an enclosing Loop/Retry already uses:
        the inner node would overwrite, then remove, the outer one's counter."""
        if key and key in self.counters:
            raise TreeError(
                path,
                f"counter key '{key}' is already the counter of the "
                f"enclosing node at {self.counters[key]}",
            )
        if key:
            self.counters[key] = path.rsplit(".", 2)[0]
        try:
            yield
        finally:
            if key:
                del self.counters[key]

    def task(
        self, task: bt.TaskNode, path: str, args: tuple[str, int, str], depth: int
    ) -> RuntimeNode:
        if not task.HasField("call_behavior"):
            raise TreeError(f"{path}.call_behavior", "missing: a Task needs call_behavior")
        call = task.call_behavior
        cpath = f"{path}.call_behavior"
        if not call.skill_id:
            raise TreeError(f"{cpath}.skill_id", "missing")
        if problem := too_long(call.skill_id, "skill_id"):
            raise TreeError(cpath, problem)
        task.ClearField("called_tree")  # output only: filled below for a registered tree
        info = self.skills.get(call.skill_id)
        registered = self.trees.get(call.skill_id) if self.trees is not None else None
        if registered is not None and info is not None:
            raise TreeError(
                f"{cpath}.skill_id",
                f"'{call.skill_id}' is both a registered tree and a skill of the server at "
                f"{getattr(info, 'address', '?')}; delete the tree or rename one of them",
            )
        if registered is not None:
            return self.tree_call(task, path, args, registered, depth)
        if info is None:
            raise TreeError(
                path,
                f"unknown skill '{call.skill_id}' (not offered by any registered skill server"
                + (", and no tree of that id is registered)" if self.trees is not None else ")"),
            )
        parameters, assignments = self.call_parameters(call, cpath, info.parameter_class, "skill")
        timeout: float | None = None
        if call.HasField("timeout"):  # range, signs, positive, at most 30 days
            try:
                timeout = durations.timeout(call.timeout, f"{cpath}.timeout", positive=True)
            except durations.DurationError as error:
                raise TreeError(error.field, error.message) from None
        equipment = self.equipment(info, call, cpath, args)
        return Task(
            *args,
            call.skill_id,
            parameters,
            tuple(assignments),
            call.return_value_name,
            timeout,
            equipment,
        )

    def tree_call(
        self,
        task: bt.TaskNode,
        path: str,
        args: tuple[str, int, str],
        registered: RegisteredTree,
        depth: int,
    ) -> RuntimeNode:
        """A Task calling a registered tree: its own copy of the tree goes into the operation
        (TaskNode.called_tree) and is compiled here like a SubTree, its tree ids made unique
        per call; the call's scope is the copy's tree id (docs/trees.md)."""
        call = task.call_behavior
        cpath = f"{path}.call_behavior"
        called_id = registered.tree_id
        if called_id in self.calling:
            chain = " -> ".join([*self.calling[self.calling.index(called_id) :], called_id])
            raise TreeError(
                path,
                f"tree '{called_id}' calls itself: {chain} (recursion between registered trees "
                "is refused)",
            )
        if call.HasField("timeout"):
            raise TreeError(
                f"{cpath}.timeout",
                f"'{called_id}' is a registered tree: a call of one takes no timeout (give its "
                "Tasks theirs)",
            )
        if call.resources:
            raise TreeError(
                f"{cpath}.resources",
                f"'{called_id}' is a registered tree: its own Tasks bind their resources",
            )
        parameters, assignments = self.call_parameters(
            call, cpath, registered.parameter_class, "tree"
        )
        tree_id, node_id, _ = args
        scope = f"{tree_id}-{node_id}-{called_id}"
        called = task.called_tree
        called.CopyFrom(registered.tree)
        called.tree_id = ""  # the compiler gives it `scope`
        result = None
        if registered.return_class is not None:
            expression = self.expression(
                registered.return_value_expression,
                f"{path}.called_tree.signature.return_value_expression",
            )
            result = (expression, cast(Descriptor, registered.return_class.DESCRIPTOR))
        outer = (self.prefix, self.counters)
        self.prefix, self.counters = scope, {}  # its counters live in its own scope
        self.calling.append(called_id)
        try:
            root = self.tree(called, f"{path}.called_tree", scope, depth + 1)
        finally:
            self.calling.pop()
            self.prefix, self.counters = outer
        return TreeCall(
            *args,
            called_id,
            parameters,
            assignments,
            call.return_value_name,
            root,
            scope,
            result,
        )

    def call_parameters(
        self, call: bt.BehaviorCall, cpath: str, parameter_class: type[Message], noun: str
    ) -> tuple[Message, tuple[tuple[str, ParameterPath, Expression], ...]]:
        """The static parameters and compiled assignments of a call to a skill or a registered
        tree (`noun`): one check, one wording for both."""
        expected = parameter_class.DESCRIPTOR.full_name
        data = b""
        if call.HasField("parameters"):
            got = call.parameters.type_url.rsplit("/", 1)[-1]
            if got != expected:
                raise TreeError(
                    f"{cpath}.parameters",
                    f"{noun} '{call.skill_id}' takes "
                    f"{expected}, got {got or 'an Any without type_url'}",
                )
            data = call.parameters.value
        # Tasks with equal parameters share one message (about 600 bytes each): a Task never
        # changes it, assignments are written into a copy.
        parameters = self.parameters.get((parameter_class, data))
        if parameters is None:
            parameters = parameter_class()
            try:
                parameters.ParseFromString(data)
            except DecodeError as error:
                raise TreeError(f"{cpath}.parameters", f"not a valid {expected}: {error}") from None
            self.parameters[(parameter_class, data)] = parameters
        assignments = []
        for i, assignment in enumerate(call.assignments):
            apath = f"{cpath}.assignments[{i}]"
            try:
                parsed = parse_path(assignment.parameter_path)
                check_path(cast(Descriptor, parameter_class.DESCRIPTOR), parsed)
            except PathError as error:
                raise TreeError(f"{apath}.parameter_path", str(error)) from None
            expression = self.expression(assignment.cel_expression, f"{apath}.cel_expression")
            assignments.append((assignment.parameter_path, parsed, expression))
        return parameters, tuple(assignments)

    def equipment(
        self, info: object, call: bt.BehaviorCall, cpath: str, args: tuple[str, int, str]
    ) -> TaskEquipment | None:
        """The resources the Task reserves: its skill's slots bound to the cell's resources
        (none without equipment, e.g. a bare registry in unit tests)."""
        equipment = equipment_of(self.skills)
        skill = getattr(info, "skill", None)
        if equipment is None:
            if call.resources:
                raise TreeError(f"{cpath}.resources", "this executive has no cell resources")
            return None
        _, node_id, name = args
        node = f"Task '{name}' (id {node_id})" if name else f"Task id {node_id}"
        try:
            return bind(
                skill if isinstance(skill, skill_pb2.Skill) else None, call, equipment, node
            )
        except BindingError as error:
            raise TreeError(f"{cpath}.{error.field}", error.message) from None

    def data(self, data: bt.DataNode, path: str, args: tuple[str, int, str]) -> RuntimeNode:
        operation = data.WhichOneof("operation")
        if operation is None:
            raise TreeError(path, "set create_or_update or remove")
        if operation == "remove":
            if not data.remove.blackboard_key:
                raise TreeError(f"{path}.remove.blackboard_key", "missing")
            return RemoveValue(*args, data.remove.blackboard_key)
        write = data.create_or_update
        wpath = f"{path}.create_or_update"
        if not write.blackboard_key:
            raise TreeError(f"{wpath}.blackboard_key", "missing")
        source = write.WhichOneof("value")
        if source is None:
            raise TreeError(wpath, "set proto or cel_expression")
        if source == "proto":
            try:
                self.resolve(write.proto)
            except (KeyError, ValueError, DecodeError) as error:
                raise TreeError(f"{wpath}.proto", _unquote(error)) from None
            return SetValue(*args, write.blackboard_key, write.proto, None)
        expression = self.expression(write.cel_expression, f"{wpath}.cel_expression")
        return SetValue(*args, write.blackboard_key, None, expression)

    # -- conditions ----------------------------------------------------------

    def condition(
        self, condition: bt.Condition, path: str, tree_id: str, owner: int, depth: int
    ) -> cond.Condition:
        kind = condition.WhichOneof("kind")
        if kind is None:
            raise TreeError(
                path,
                "empty condition (set behavior_tree, blackboard, all_of, any_of, not or "
                "status_match)",
            )
        if kind == "blackboard":
            expression = self.expression(
                condition.blackboard.cel_expression,
                f"{path}.blackboard.cel_expression",
                boolean=True,
            )
            return cond.CelCondition(expression)
        if kind == "status_match":
            match = condition.status_match
            if not match.blackboard_key:
                raise TreeError(f"{path}.status_match.blackboard_key", "missing")
            return StatusMatch(match.blackboard_key, match.component, match.code)
        if kind in ("all_of", "any_of"):
            compound = getattr(condition, kind)
            parts = [
                self.condition(c, f"{path}.{kind}.conditions[{i}]", tree_id, owner, depth)
                for i, c in enumerate(compound.conditions)
            ]
            return cond.AllOf(parts) if kind == "all_of" else cond.AnyOf(parts)
        if kind == "not":
            return cond.Not(
                self.condition(getattr(condition, "not"), f"{path}.not", tree_id, owner, depth)
            )
        sub = condition.behavior_tree
        default_id = f"{tree_id}-{owner}-condition{len(self.tree_ids)}"
        root = self.tree(sub, f"{path}.behavior_tree", default_id, depth + 1)
        return cond.SubTreeCondition(root, sub.tree_id)

    def expression(self, text: str, path: str, boolean: bool = False) -> Expression:
        """Each distinct text is compiled once per tree (programs are immutable)."""
        known = self.compiled.get((text, boolean))
        if known is not None:
            return known
        if not text.strip():
            raise TreeError(path, "empty CEL expression")
        try:
            expression = compile_expression(text)
        except CelCostEstimateError as error:  # names the limit: "... (cel max cost)"
            raise TreeError(path, str(error)) from None
        except CelCompileError as error:
            raise TreeError(path, f"CEL does not compile: {error}") from None
        if boolean:
            self._check_boolean(expression, path)
        self.compiled[(text, boolean)] = expression
        return expression

    @staticmethod
    def _check_boolean(expression: Expression, path: str) -> None:
        """A condition that reads nothing is evaluated now: it must be a bool."""
        try:
            constant = expression.evaluate({})
        except CelError:
            return  # reads the blackboard: checked when it runs
        if not isinstance(constant, (bool, celtypes.BoolType)):
            raise TreeError(
                path, f"condition '{expression.text}' is {cel_type_name(constant)}, not bool"
            )


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _unquote(error: BaseException) -> str:
    text = str(error)
    return text[1:-1] if text.startswith("'") and text.endswith("'") else text


def compile_tree(
    tree: bt.BehaviorTree,
    skills: SkillInvoker,
    resolve: AnyResolver,
    limits: Limits | None = None,
    trees: TreeSource | None = None,
    within: str = "",
) -> CompiledTree:
    """Validate and load a copy of the tree; raises TreeError. Tasks may call the registered
    `trees`; `within` names the registered tree being compiled (its registration), so a
    call back to it is refused as recursion."""
    limits = limits or Limits()
    # Counted before anything is built: a refused tree leaves no runtime nodes behind.
    count = count_nodes(tree, limits.max_nodes)
    if count > limits.max_nodes:
        release_free_memory()  # what counting a huge tree allocated
        raise TreeError(
            "root",
            f"tree has more than {limits.max_nodes} nodes (the executive's limit, --max-nodes)",
        )
    copy = bt.BehaviorTree()
    copy.CopyFrom(tree)
    compiler = _Compiler(skills, resolve, limits, trees, within)
    try:
        root = compiler.tree(copy, "", copy.tree_id or "root", 0)
    finally:
        if count >= LARGE_TREE_NODES:
            release_free_memory()  # the compiler's scratch (paths, ids), or a refused tree
    return CompiledTree(
        copy, root, compiler.messages, compiler.runtimes, decorated=compiler.decorated
    )
