"""Random behavior trees over every node kind, reproducible from a seed.

`generate(seed, index)` builds case `index` of a run from its own `random.Random`, so one
case can be replayed alone (BTEXEC_FUZZ_CASE) and the cases do not depend on the order the
concurrent driver happens to finish them in. A case is small (at most ~16 nodes, a few
levels) and fast (skills are instant or sleep a few ms), and carries what the driver does
to it while it runs (cancel, suspend, resume, rerun, delete).

`expect` says what CreateOperation must answer: "ok" (the tree is valid), "invalid"
(a flaw was injected on purpose: INVALID_ARGUMENT), or "either" (valid by the proto, but a
limit or a check being added in issue 8 may refuse it: an ill-typed CEL expression, a
Duration at the edge of its range).
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import any_pb2, empty_pb2, struct_pb2, wrappers_pb2
from google.protobuf.message import Message

from tests.fuzz.cel_grammar import (
    BOOL_KEYS,
    COUNTER_KEYS,
    DIO_KEY,
    ECHO_KEY,
    INT_KEYS,
    KEYS,
    POSE_KEY,
    STRING_KEYS,
    CelGrammar,
)

MAX_DEPTH = 4
"""Deepest node level the generator builds (the executive runs with --max-depth 8)."""
MAX_NODES_FLAG = 300
"""The executive's --max-nodes in the fuzz run; the "too many nodes" flaw goes past it."""
MAX_DEPTH_FLAG = 8
"""The executive's --max-depth in the fuzz run; the "too deep" flaw goes past it."""
EXTRA_SKILLS = frozenset(
    {"sync_wait", "show_context", "with_defaults", "returns_none", "wrong_return", "crash"}
)
"""The skills of tests/skills/extra_skills.py: the server the fuzz test stops halfway."""
NAMES = ("", "a", "pick part", "ñandú", "x" * 40, "tab\there", "日本")


@dataclass
class Plan:
    """What the driver does to the operation while (and after) it runs."""

    cancel_after: float | None = None  # seconds after StartOperation
    suspend_after: float | None = None
    resume_delay: float = 0.0  # after each SUSPENDED state the driver sees
    cancel_when_suspended: bool = False
    cancel_at_event: int | None = None  # once the stream has shown this many events
    suspend_at_event: int | None = None
    rerun: bool = False
    delete: bool = False
    wait_rpc: bool = False
    start_twice: bool = False  # a second StartOperation (no rerun) must never start it again
    probe_at_event: int | None = None  # GetOperation and the blackboard calls, mid-run
    evaluate: tuple[str, ...] = ()  # BlackboardService.Evaluate texts for the probe
    update: tuple[str, any_pb2.Any] | None = None  # BlackboardService.UpdateValue (key, value)
    rewatch_after: int | None = None  # watch again after this many events of the first stream


@dataclass
class Case:
    seed: int
    index: int
    tree: bt.BehaviorTree | None  # None: a CreateOperationRequest without a tree
    expect: str
    flaw: str = ""
    plan: Plan = field(default_factory=Plan)

    def skills(self) -> set[str]:
        """Every skill id the tree calls."""
        if self.tree is None or not self.tree.HasField("root"):
            return set()
        return {n.task.call_behavior.skill_id for n, _ in walk(self.tree) if n.HasField("task")}

    @property
    def label(self) -> str:
        """Names the case in every assertion: enough to replay it."""
        flaw = f", flaw: {self.flaw}" if self.flaw else ""
        return (
            f"seed {self.seed} case {self.index} (replay: BTEXEC_FUZZ_SEED={self.seed} "
            f"BTEXEC_FUZZ_CASE={self.index}; expect {self.expect}{flaw})"
        )


def packed(message: Message) -> any_pb2.Any:
    value = any_pb2.Any()
    value.Pack(message)
    return value


class TreeGenerator:
    """One tree's worth of random choices."""

    def __init__(self, rng: random.Random, tag: str) -> None:
        self.rng = rng
        self.cel = CelGrammar(rng)
        self.tag = tag  # makes fail_n_times tags unique per case
        self.budget = rng.randint(3, 16)
        self.either: list[str] = []  # why the tree may be refused although valid
        self.tree_ids: set[str] = set()
        self.tasks = 0
        self.slow = rng.random() < 0.3  # sleeps long enough for a cancel or suspend to land

    # -- trees and nodes ------------------------------------------------------------

    def tree(self, depth: int, counters: frozenset[str]) -> bt.BehaviorTree:
        ids = iter(range(1, 1_000_000))
        tree_id = ""
        if self.rng.random() < 0.4:
            tree_id = f"t{len(self.tree_ids)}-{self.rng.randint(0, 99)}"
            if tree_id in self.tree_ids:
                tree_id = ""
            else:
                self.tree_ids.add(tree_id)
        if depth == 0 and self.rng.random() < 0.75:
            root = self.prelude(ids)
            root.sequence.children.append(self.node(ids, depth + 1, counters))
        else:
            root = self.node(ids, depth, counters)
        return bt.BehaviorTree(name=self.rng.choice(NAMES), tree_id=tree_id, root=root)

    def prelude(self, ids: Iterator[int]) -> bt.Node:
        """A Sequence that first writes the typed keys, so that most conditions can be
        evaluated (without it nearly every run ends at its first condition, unknown key)."""
        r = self.rng
        root = bt.Node(id=next(ids), name="prelude", sequence=bt.SequenceNode())
        values = {
            "i": str(r.randint(-2, 5)),
            "j": str(r.randint(0, 3)),
            "b": r.choice(("true", "false")),
            "s": r.choice(('"ab"', '"pick"', '""')),
            "l": r.choice(("[1, 2, 3]", "[]", "[0]", "[4, 5]")),
        }
        for key, text in values.items():
            if r.random() < 0.9:
                write = bt.DataNode.CreateOrUpdate(blackboard_key=key, cel_expression=text)
                root.sequence.children.add(id=next(ids), data=bt.DataNode(create_or_update=write))
        return root

    def node(self, ids: Iterator[int], depth: int, counters: frozenset[str]) -> bt.Node:
        self.budget -= 1
        r = self.rng
        leaf = depth >= MAX_DEPTH or self.budget <= 0
        kinds: list[tuple[str, float]] = [
            ("task", 25),
            ("data", 12),
            ("fail", 4),
            ("debug", 2.5),
        ]
        if not leaf:
            boost = 4.0 if depth <= 1 else 1.0  # a tree is mostly more than one leaf
            kinds += [
                ("sequence", 12 * boost),
                ("parallel", 8 * boost),
                ("selector", 5 * boost),
                ("fallback", 6 * boost),
                ("retry", 6 * boost),
                ("loop", 6 * boost),
                ("branch", 6 * boost),
                ("sub_tree", 4 * boost),
            ]
        kind = r.choices([k for k, _ in kinds], [w for _, w in kinds])[0]
        node = bt.Node(id=next(ids), name=r.choice(NAMES))
        build: Callable[[bt.Node, Iterator[int], int, frozenset[str]], None] = getattr(
            self, f"_{kind}"
        )
        build(node, ids, depth + 1, counters)
        if r.random() < 0.15:
            node.decorators.condition.CopyFrom(self.condition(ids, depth, counters))
        return node

    def children(
        self, ids: Iterator[int], depth: int, counters: frozenset[str], most: int = 3
    ) -> list[bt.Node]:
        count = 0 if self.rng.random() < 0.08 else self.rng.randint(1, most)
        count = min(count, max(self.budget, 0) + 1)
        return [self.node(ids, depth, counters) for _ in range(count)]

    def _sequence(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.sequence.SetInParent()
        node.sequence.children.extend(self.children(ids, depth, counters))

    def _parallel(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.parallel.SetInParent()
        node.parallel.children.extend(self.children(ids, depth, counters))
        node.parallel.failure_policy = self.rng.choice(bt.ParallelNode.FailurePolicy.values())

    def _selector(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.selector.SetInParent()
        for child in self.children(ids, depth, counters):
            node.selector.branches.add(condition=self.condition(ids, depth, counters), node=child)

    def _fallback(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.fallback.SetInParent()
        for child in self.children(ids, depth, counters):
            attempt = node.fallback.tries.add(node=child)
            if self.rng.random() < 0.4:
                attempt.condition.CopyFrom(self.condition(ids, depth, counters))

    def _counter(self, counters: frozenset[str]) -> str:
        free = [k for k in COUNTER_KEYS if k not in counters]
        return self.rng.choice(free) if free and self.rng.random() < 0.7 else ""

    def _retry(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        r = self.rng
        key = self._counter(counters)
        inner = counters | {key} if key else counters
        retry = node.retry
        retry.retry_counter_key = key
        if r.random() < 0.04:
            # Unlimited, over a child that succeeds on its second call (a Retry of 0 over a
            # child that always fails would never end).
            retry.max_tries = 0
            retry.child.CopyFrom(self._task_node(ids, "fail_n_times", tag_n=1))
            return
        retry.max_tries = r.randint(1, 3)
        if r.random() < 0.3:
            backoff = retry.backoff
            backoff.initial_delay.FromMilliseconds(r.choice((0, 1, 5)))
            backoff.multiplier = r.choice((0.0, 1.0, 1.5, 2.0))
            if r.random() < 0.5:
                backoff.max_delay.FromMilliseconds(r.choice((5, 10)))
        retry.child.CopyFrom(self.node(ids, depth, inner))
        if r.random() < 0.4:
            retry.recovery.CopyFrom(self.node(ids, depth, inner))

    def _loop(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        r = self.rng
        key = self._counter(counters)
        inner = counters | {key} if key else counters
        loop = node.loop
        loop.loop_counter_key = key
        if key and r.random() < 0.25:
            loop.max_times = 0  # bounded by the while condition on its own counter
            getattr(loop, "while").blackboard.cel_expression = f"{key} < {r.randint(0, 3)}"
        else:
            loop.max_times = r.randint(1, 3)
            if r.random() < 0.3:
                getattr(loop, "while").CopyFrom(self.condition(ids, depth, inner))
        loop.do.CopyFrom(self.node(ids, depth, inner))

    def _branch(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        branch = node.branch
        getattr(branch, "if").CopyFrom(self.condition(ids, depth, counters))
        branch.then.CopyFrom(self.node(ids, depth, counters))
        if self.rng.random() < 0.6:
            getattr(branch, "else").CopyFrom(self.node(ids, depth, counters))

    def _sub_tree(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.sub_tree.tree.CopyFrom(self.tree(depth, counters))

    def _fail(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.fail.failure_message = self.rng.choice(("", "no part", "ñ" * 30))

    def _debug(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        node.debug.fail_on_resume = self.rng.random() < 0.3

    def _data(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        r = self.rng
        roll = r.random()
        if roll < 0.15:
            node.data.remove.blackboard_key = r.choice(KEYS)
            return
        write = node.data.create_or_update
        if roll < 0.3:
            key = r.choice(INT_KEYS + BOOL_KEYS + STRING_KEYS)
            write.blackboard_key = key
            write.proto.CopyFrom(
                r.choice(
                    (
                        lambda: packed(wrappers_pb2.Int64Value(value=r.randint(-5, 5))),
                        lambda: packed(wrappers_pb2.BoolValue(value=r.random() < 0.5)),
                        lambda: packed(wrappers_pb2.StringValue(value=r.choice(("", "ab")))),
                        lambda: packed(struct_pb2.Struct()),
                        lambda: packed(empty_pb2.Empty()),
                    )
                )()
            )
            return
        if roll < 0.4:
            # Counters are only ever moved forward (or broken), so every Loop/Retry still ends.
            key = r.choice(COUNTER_KEYS)
            write.blackboard_key = key
            write.cel_expression = r.choice((f"{key} + 1", '"not a number"', "true"))
            return
        typed = {
            "i": self.cel.integer,
            "j": self.cel.integer,
            "b": self.cel.boolean,
            "s": self.cel.string,
            "l": self.cel.list_,
        }
        key = r.choice(list(typed))
        write.blackboard_key = key
        if r.random() < 0.03:
            write.blackboard_key = "b"
            write.cel_expression = self.cel.costly()
        elif r.random() < 0.8:
            write.cel_expression = typed[key]()
        elif r.random() < 0.5:
            write.cel_expression = self.cel.value()
        else:
            write.cel_expression = self.ill_typed()

    def _task(
        self, node: bt.Node, ids: Iterator[int], depth: int, counters: frozenset[str]
    ) -> None:
        skill = self.rng.choices(
            [
                "noop",
                "echo",
                "sleep",
                "fail",
                "fail_n_times",
                "dio_read_input",
                "enable_motion",
                "estimate_pose",
                "sync_wait",
                "show_context",
                "with_defaults",
                "returns_none",
                "wrong_return",
                "crash",
            ],
            [10, 14, 30 if self.slow else 10, 4, 5, 4, 2, 5, 2, 1, 1, 1, 1, 1],
        )[0]
        node.task.CopyFrom(self._task_node(ids, skill).task)

    def _task_node(self, ids: Iterator[int], skill: str, tag_n: int | None = None) -> bt.Node:
        """A Task calling `skill` with random (valid) parameters."""
        r = self.rng
        self.tasks += 1
        call = bt.BehaviorCall(skill_id=skill, return_value_name=r.choice(("", "", "r", "i")))
        params: Message | None = None
        if skill == "echo":
            params = basic_pb2.EchoParams(text=r.choice(("", "hi")), number=r.randint(0, 3))
            call.return_value_name = ECHO_KEY if r.random() < 0.8 else call.return_value_name
            self.assignments(call)
        elif skill == "sleep":
            fast = (0.0, 0.001, 0.005, 0.02, 0.05, -1.0)
            seconds = r.choice((0.02, 0.05, 0.1, 0.2) if self.slow else fast)
            params = basic_pb2.SleepParams(seconds=seconds)
            if r.random() < 0.2:
                call.timeout.FromMilliseconds(r.choice((1, 10, 100, 2000)))
        elif skill == "fail":
            params = basic_pb2.FailParams(message=r.choice(("", "nope")), code=r.randint(0, 20))
        elif skill == "fail_n_times":
            n = tag_n if tag_n is not None else r.randint(0, 2)
            params = basic_pb2.FailNTimesParams(tag=f"{self.tag}/{self.tasks}", n=n)
        elif skill == "dio_read_input":
            params = basic_pb2.DioReadInputParams(
                values=[r.random() < 0.5 for _ in range(r.randint(0, 4))]
            )
            call.return_value_name = DIO_KEY
        elif skill == "enable_motion":
            params = basic_pb2.EnableMotionParams(clear_faults=r.random() < 0.5)
        elif skill == "estimate_pose":
            params = basic_pb2.EstimatePoseParams(object=r.choice(("connector", "part")))
            call.return_value_name = POSE_KEY
        elif skill == "sync_wait":
            params = wrappers_pb2.DoubleValue(value=r.choice((0.0, 0.002, 0.01)))
        elif skill == "with_defaults" and r.random() < 0.5:
            params = wrappers_pb2.StringValue(value="given")
        if params is not None and r.random() < 0.9:
            call.parameters.Pack(params)
        return bt.Node(id=next(ids), name=r.choice(NAMES), task=bt.TaskNode(call_behavior=call))

    def assignments(self, call: bt.BehaviorCall) -> None:
        r = self.rng
        typed = {
            "text": self.cel.string,
            "number": self.cel.integer,
            "flag": self.cel.boolean,
            "values[*]": self.cel.integer,
            "values[0]": self.cel.integer,  # the list may be empty: a run-time error
        }
        for _ in range(r.choice((0, 0, 1, 2))):
            path = r.choice(list(typed))
            if r.random() < 0.85:
                text = typed[path]()
            else:
                text = self.cel.value()
                self.either.append(f"assignment to {path} of another type: {text}")
            call.assignments.add(parameter_path=path, cel_expression=text)

    # -- conditions -------------------------------------------------------------------

    def condition(self, ids: Iterator[int], depth: int, counters: frozenset[str]) -> bt.Condition:
        r = self.rng
        roll = r.random()
        if roll < 0.6 or depth >= MAX_DEPTH:
            roll = r.random()
            text = self.cel.costly() if roll < 0.02 else self.cel.boolean()
            text = self.ill_typed() if roll > 0.9 else text
            return bt.Condition(blackboard=bt.BlackboardExpression(cel_expression=text))
        if roll < 0.72:
            return bt.Condition(
                all_of=bt.LogicalCompound(
                    conditions=[
                        self.condition(ids, depth + 1, counters) for _ in range(r.randint(0, 3))
                    ]
                )
            )
        if roll < 0.84:
            return bt.Condition(
                any_of=bt.LogicalCompound(
                    conditions=[
                        self.condition(ids, depth + 1, counters) for _ in range(r.randint(0, 3))
                    ]
                )
            )
        if roll < 0.93:
            negation = bt.Condition()
            getattr(negation, "not").CopyFrom(self.condition(ids, depth + 1, counters))
            return negation
        return bt.Condition(behavior_tree=self.tree(depth + 1, counters))

    def ill_typed(self) -> str:
        text = self.cel.ill_typed()
        self.either.append(f"ill-typed CEL: {text}")
        return text


def walk(tree: bt.BehaviorTree) -> Iterator[tuple[bt.Node, bt.BehaviorTree]]:
    """Every node of a tree with the (sub)tree it belongs to, subtrees and condition trees too."""
    yield from _walk_node(tree.root, tree)


def _walk_node(node: bt.Node, tree: bt.BehaviorTree) -> Iterator[tuple[bt.Node, bt.BehaviorTree]]:
    yield node, tree
    kind = node.WhichOneof("kind")
    children: list[bt.Node] = []
    conditions: list[bt.Condition] = []
    if node.decorators.HasField("condition"):
        conditions.append(node.decorators.condition)
    if kind == "sequence":
        children = list(node.sequence.children)
    elif kind == "parallel":
        children = list(node.parallel.children)
    elif kind == "selector":
        for branch in node.selector.branches:
            conditions.append(branch.condition)
            children.append(branch.node)
    elif kind == "fallback":
        for attempt in node.fallback.tries:
            if attempt.HasField("condition"):
                conditions.append(attempt.condition)
            children.append(attempt.node)
    elif kind == "retry":
        children = [node.retry.child]
        if node.retry.HasField("recovery"):
            children.append(node.retry.recovery)
    elif kind == "loop":
        children = [node.loop.do]
        if node.loop.HasField("while"):
            conditions.append(getattr(node.loop, "while"))
    elif kind == "branch":
        conditions.append(getattr(node.branch, "if"))
        children.append(node.branch.then)
        if node.branch.HasField("else"):
            children.append(getattr(node.branch, "else"))
    elif kind == "sub_tree":
        yield from walk(node.sub_tree.tree)
    for child in children:
        yield from _walk_node(child, tree)
    for condition in conditions:
        yield from _walk_condition(condition)


def _walk_condition(condition: bt.Condition) -> Iterator[tuple[bt.Node, bt.BehaviorTree]]:
    kind = condition.WhichOneof("kind")
    if kind == "behavior_tree":
        yield from walk(condition.behavior_tree)
    elif kind in ("all_of", "any_of"):
        for part in getattr(condition, kind).conditions:
            yield from _walk_condition(part)
    elif kind == "not":
        yield from _walk_condition(getattr(condition, "not"))


def plan(rng: random.Random) -> Plan:
    grammar = CelGrammar(rng)
    return Plan(
        cancel_after=rng.choice((0.0, 0.002, 0.01, 0.03)) if rng.random() < 0.2 else None,
        suspend_after=rng.choice((0.0, 0.003, 0.02)) if rng.random() < 0.15 else None,
        resume_delay=rng.choice((0.0, 0.0, 0.005, 0.02)),
        cancel_when_suspended=rng.random() < 0.2,
        cancel_at_event=rng.randint(1, 12) if rng.random() < 0.15 else None,
        suspend_at_event=rng.randint(1, 12) if rng.random() < 0.12 else None,
        rerun=rng.random() < 0.1,
        delete=rng.random() < 0.2,
        wait_rpc=rng.random() < 0.2,
        start_twice=rng.random() < 0.05,
        probe_at_event=rng.randint(1, 10) if rng.random() < 0.2 else None,
        evaluate=tuple(
            rng.choices(
                (
                    grammar.value,
                    grammar.boolean,
                    grammar.ill_typed,
                    grammar.broken,
                    grammar.costly,
                    grammar.too_costly,
                ),
                (30, 30, 20, 10, 5, 1),  # a refused costly text still costs ~0.1 s to parse
            )[0]()
            for _ in range(rng.randint(0, 2))
        ),
        update=(
            rng.choice(KEYS),
            rng.choice(
                (
                    packed(wrappers_pb2.Int64Value(value=rng.randint(0, 5))),
                    packed(wrappers_pb2.StringValue(value="from outside")),
                    packed(struct_pb2.ListValue()),
                    any_pb2.Any(type_url="type.googleapis.com/no.such.Type", value=b"\x01"),
                )
            ),
        )
        if rng.random() < 0.3
        else None,
        rewatch_after=rng.randint(0, 12) if rng.random() < 0.1 else None,
    )


def generate(seed: int, index: int) -> Case:
    """Case `index` of the run with `seed`: a tree, what CreateOperation must say, a plan."""
    from tests.fuzz.flaws import inject

    rng = random.Random(f"{seed}:{index}")
    generator = TreeGenerator(rng, tag=f"{seed}/{index}")
    tree = generator.tree(0, frozenset())
    case = Case(seed, index, tree, "either" if generator.either else "ok", plan=plan(rng))
    if generator.either:
        case.flaw = generator.either[0]
    if rng.random() < 0.15:
        flaw, expect = inject(rng, tree)
        case.flaw, case.expect = flaw, expect
        if flaw == "no behavior_tree in the request":
            case.tree = None
    return case
