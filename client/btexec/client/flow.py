"""Control-flow nodes: Sequence, Parallel, Selector, Fallback, Retry, Loop, Branch.

Each may be built empty and filled with its setters (which return the node).
The semantics are the executive's (DESIGN §3); each class says them in short.
"""

from __future__ import annotations

import enum
import math
import uuid
from collections.abc import Callable, Iterable
from datetime import timedelta
from typing import Any, Self, TypeVar

from btexec.client.blackboard_value import BlackboardValue, CelExpression, check_key
from btexec.client.choices import choice
from btexec.client.conditions import Condition, ConditionLike, as_condition
from btexec.client.ids import Build
from btexec.client.nodes import Node, as_node, optional_node
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import duration_pb2, wrappers_pb2
from google.protobuf.message import Message

_COUNTER_TYPE = wrappers_pb2.Int64Value.DESCRIPTOR
E = TypeVar("E")


def _node_list(items: tuple[object, ...] | object, where: str) -> list[Node]:
    """Nodes from varargs, one list, or a single node."""
    if isinstance(items, tuple) and len(items) == 1 and isinstance(items[0], list | tuple):
        items = items[0]
    if items is None:
        return []
    if not isinstance(items, list | tuple):
        items = (items,)
    return [as_node(item, f"{where} child {index}") for index, item in enumerate(items)]


def _entries(
    given: tuple[object, ...],
    entry: type[E],
    where: str,
    pair: Callable[[Any, Any], E] | None = None,
) -> list[E]:
    """A Selector's branches or a Fallback's tries, given one by one or as one list: each
    must be an `entry` (with `pair`, a (condition, node) tuple is made into one by it),
    else one TypeError naming `where` and its index."""
    items = tuple(given[0]) if len(given) == 1 and isinstance(given[0], list) else given
    checked: list[E] = []
    for index, item in enumerate(items):
        if pair is not None and isinstance(item, tuple) and len(item) == 2:
            item = pair(*item)
        if not isinstance(item, entry):
            raise TypeError(
                f"{where} {index}: expected {entry.__qualname__}(condition, node), "
                f"not {type(item).__name__}"
            )
        checked.append(item)
    return checked


def _count(value: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise ValueError(f"{what} must be an int from 0 (no limit) to {2**32 - 1}, not {value!r}")
    return value


class _Composite(Node):
    _field: str

    def __init__(
        self,
        children: Iterable[object] | None = None,
        name: str | None = None,
        *,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.children: list[Node] = _node_list(children, self.label) if children else []

    def set_children(self, *children: object) -> Self:
        """Replace the children (varargs or one list)."""
        self.children = _node_list(children, self.label)
        return self

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        kind = getattr(message, self._field)
        kind.SetInParent()
        for child in self.children:
            kind.children.append(child.build(build))


class Sequence(_Composite):
    """Runs the children in order; fails at the first failing child (the rest never
    run); succeeds when all succeed (an empty Sequence succeeds)."""

    _field = "sequence"


class Parallel(_Composite):
    """Runs the children concurrently; succeeds when all succeed. On a child failure,
    CANCEL_SIBLINGS (default) cancels the running siblings and fails; WAIT_FOR_ALL
    lets them finish, then fails."""

    _field = "parallel"

    class FailurePolicy(enum.IntEnum):
        CANCEL_SIBLINGS = bt_pb2.ParallelNode.FAILURE_POLICY_CANCEL_SIBLINGS
        WAIT_FOR_ALL = bt_pb2.ParallelNode.FAILURE_POLICY_WAIT_FOR_ALL

    def __init__(
        self,
        children: Iterable[object] | None = None,
        name: str | None = None,
        *,
        failure_policy: FailurePolicy | str = FailurePolicy.CANCEL_SIBLINGS,
        node_id: int | None = None,
    ) -> None:
        super().__init__(children, name, node_id=node_id)
        failure_policy = choice(
            Parallel.FailurePolicy, failure_policy, f"{self.label}: failure_policy"
        )
        self.failure_policy = Parallel.FailurePolicy(failure_policy)

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        super()._fill(message, build)
        policy = bt_pb2.ParallelNode.FailurePolicy.ValueType(self.failure_policy)
        message.parallel.failure_policy = policy


class Selector(Node):
    """Evaluates the branch conditions in order and runs the first branch whose
    condition holds, taking its outcome (no fall-through); none holds: fails."""

    class Branch:
        """One branch of a Selector: a condition and the node it selects."""

        def __init__(self, condition: ConditionLike, node: object) -> None:
            self.condition = as_condition(condition, "Selector.Branch")
            self.node = as_node(node, "Selector.Branch")

        def __repr__(self) -> str:
            return f"Selector.Branch({self.condition!r}, {self.node!r})"

    def __init__(
        self,
        branches: Iterable[Selector.Branch | tuple[ConditionLike, object]] | None = None,
        name: str | None = None,
        *,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.branches: list[Selector.Branch] = []
        if branches:
            self.set_branches(*branches)

    def set_branches(self, *branches: Selector.Branch | tuple[ConditionLike, object]) -> Self:
        """Replace the branches (Selector.Branch objects or (condition, node) pairs)."""
        self.branches = _entries(branches, Selector.Branch, f"{self.label} branch", Selector.Branch)
        return self

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        message.selector.SetInParent()
        for branch in self.branches:
            message.selector.branches.append(
                bt_pb2.SelectorNode.Branch(
                    condition=branch.condition.build(build), node=branch.node.build(build)
                )
            )


class Fallback(Node):
    """Tries in order; a try fails when its condition is false or its node fails, and
    then the next runs. Succeeds at the first success; fails when all fail."""

    class Try:
        """One try of a Fallback: an optional condition (None is true) and a node."""

        def __init__(self, condition: ConditionLike | None, node: object) -> None:
            self.condition = None if condition is None else as_condition(condition, "Fallback.Try")
            self.node = as_node(node, "Fallback.Try")

        def __repr__(self) -> str:
            return f"Fallback.Try({self.condition!r}, {self.node!r})"

    def __init__(
        self,
        children: Iterable[object] | None = None,
        name: str | None = None,
        *,
        tries: Iterable[Fallback.Try] | None = None,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        if children and tries:
            raise ValueError(f"{self.label}: give children or tries, not both")
        self.tries: list[Fallback.Try] = []
        if children:
            self.set_children(children)
        if tries:
            self.set_tries(*tries)

    def set_children(self, *children: object) -> Self:
        """Replace the tries by unconditioned tries of these nodes."""
        self.tries = [Fallback.Try(None, node) for node in _node_list(children, self.label)]
        return self

    def set_tries(self, *tries: Fallback.Try) -> Self:
        """Replace the tries (Fallback.Try objects)."""
        self.tries = _entries(tries, Fallback.Try, f"{self.label} try")
        return self

    @property
    def children(self) -> list[Node]:
        return [attempt.node for attempt in self.tries]

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        message.fallback.SetInParent()
        for attempt in self.tries:
            entry = message.fallback.tries.add()
            if attempt.condition is not None:
                entry.condition.CopyFrom(attempt.condition.build(build))
            entry.node.CopyFrom(attempt.node.build(build))


_MAX_DURATION_SECONDS = 315_576_000_000  # google.protobuf.Duration's range


def _seconds(value: float | timedelta, what: str) -> float:
    if isinstance(value, timedelta):
        value = value.total_seconds()
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not 0 <= value <= _MAX_DURATION_SECONDS
    ):
        raise ValueError(
            f"{what} must be seconds (or a timedelta) from 0 to {_MAX_DURATION_SECONDS}, "
            f"not {value!r}"
        )
    return float(value)


def _duration(seconds: float) -> duration_pb2.Duration:
    message = duration_pb2.Duration()
    message.FromNanoseconds(round(seconds * 1e9))
    return message


class Retry(Node):
    """Child succeeds: succeeds. Child fails: if tries are left (max_tries 0 is no
    limit) runs the recovery, if any (its failure fails the Retry), waits its backoff,
    then runs the child again; otherwise fails. The 0-based try counter is on the
    blackboard while the node runs, as ``retry_counter``.

    Without ``backoff`` an unlimited Retry waits 0.1 s after the first failed try,
    doubling up to 10 s (the executive's default); a limited one tries again at once.
    """

    class Backoff:
        """The waits between tries: ``initial_delay`` after the first failed try, each
        next one ``multiplier`` times longer (1: constant), never more than ``max_delay``
        (None: no maximum). Seconds or timedelta; ``Retry.Backoff()`` means no waits."""

        def __init__(
            self,
            initial_delay: float | timedelta = 0.0,
            multiplier: float = 1.0,
            max_delay: float | timedelta | None = None,
        ) -> None:
            self.initial_delay = _seconds(initial_delay, "Retry.Backoff initial_delay")
            if (
                isinstance(multiplier, bool)
                or not isinstance(multiplier, int | float)
                or not math.isfinite(multiplier)
                or multiplier < 1
            ):
                raise ValueError(
                    f"Retry.Backoff multiplier must be a finite number of at least 1, "
                    f"not {multiplier!r}"
                )
            self.multiplier = float(multiplier)
            self.max_delay = (
                None if max_delay is None else _seconds(max_delay, "Retry.Backoff max_delay")
            )
            if self.max_delay is not None and self.max_delay < self.initial_delay:
                raise ValueError(
                    f"Retry.Backoff max_delay ({self.max_delay} s) is shorter than "
                    f"initial_delay ({self.initial_delay} s)"
                )

        def proto(self) -> bt_pb2.Backoff:
            message = bt_pb2.Backoff(multiplier=self.multiplier)
            message.initial_delay.CopyFrom(_duration(self.initial_delay))
            if self.max_delay is not None:
                message.max_delay.CopyFrom(_duration(self.max_delay))
            return message

        def __repr__(self) -> str:
            return (
                f"Retry.Backoff(initial_delay={self.initial_delay}, "
                f"multiplier={self.multiplier}, max_delay={self.max_delay})"
            )

    def __init__(
        self,
        max_tries: int = 0,
        child: object = None,
        recovery: object = None,
        name: str | None = None,
        retry_counter_key: str | None = None,
        *,
        backoff: Retry.Backoff | None = None,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.max_tries = _count(max_tries, f"{self.label} max_tries")
        self.child = optional_node(child, f"{self.label} child")
        self.recovery = optional_node(recovery, f"{self.label} recovery")
        self.retry_counter_key = check_key(
            retry_counter_key or f"retry_counter_{uuid.uuid4().hex}", "retry_counter_key"
        )
        self.backoff: Retry.Backoff | None = None
        self.set_backoff(backoff)

    def set_child(self, child: object) -> Self:
        self.child = as_node(child, f"{self.label} child")
        return self

    def set_recovery(self, recovery: object) -> Self:
        self.recovery = optional_node(recovery, f"{self.label} recovery")
        return self

    def set_backoff(self, backoff: Retry.Backoff | None) -> Self:
        """The waits between tries (None: the executive's default, see the class)."""
        if backoff is not None and not isinstance(backoff, Retry.Backoff):
            raise TypeError(
                f"{self.label} backoff: expected Retry.Backoff(initial_delay=..., "
                f"multiplier=..., max_delay=...), not {type(backoff).__name__}"
            )
        self.backoff = backoff
        return self

    @property
    def retry_counter(self) -> BlackboardValue:
        """The 0-based try counter (an int on the blackboard while the Retry runs)."""
        return BlackboardValue(self.retry_counter_key, _COUNTER_TYPE)

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        child = self._required(self.child, "child", "set_child")
        retry = message.retry
        retry.child.CopyFrom(child.build(build))
        retry.max_tries = self.max_tries
        retry.retry_counter_key = self.retry_counter_key
        if self.recovery is not None:
            retry.recovery.CopyFrom(self.recovery.build(build))
        if self.backoff is not None:
            retry.backoff.CopyFrom(self.backoff.proto())


class Loop(Node):
    """Before every iteration (the first too) evaluates ``while``: false ends the loop
    with success. ``do`` failing fails the loop; after max_times successful iterations
    (0 is no limit) it succeeds. The 0-based iteration counter is on the blackboard
    while the node runs, as ``loop_counter``.

    For-each: ``for_each_generator_cel_expression`` (CEL that evaluates to a list, at
    every start of the Loop) or ``for_each_protos`` (messages) runs ``do`` once per item,
    the item under ``for_each_value_key`` (unpacked: ``item.pose.x`` works) and the counter
    at its index; not with max_times or while (the executive refuses them together)."""

    def __init__(
        self,
        max_times: int = 0,
        do_child: object = None,
        while_condition: ConditionLike | None = None,
        name: str | None = None,
        loop_counter_key: str | None = None,
        *,
        node_id: int | None = None,
        for_each_generator_cel_expression: str | CelExpression | None = None,
        for_each_protos: Iterable[Message] | None = None,
        for_each_value_key: str | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.max_times = _count(max_times, f"{self.label} max_times")
        self.for_each = _for_each(
            self.label,
            for_each_generator_cel_expression,
            for_each_protos,
            for_each_value_key,
            max_times,
            while_condition,
        )
        self.do_child = optional_node(do_child, f"{self.label} do_child")
        self.while_condition: Condition | None = None
        if while_condition is not None:
            self.set_while_condition(while_condition)
        self.loop_counter_key = check_key(
            loop_counter_key or f"loop_counter_{uuid.uuid4().hex}", "loop_counter_key"
        )

    def set_do_child(self, do_child: object) -> Self:
        self.do_child = as_node(do_child, f"{self.label} do_child")
        return self

    def set_while_condition(self, condition: ConditionLike | None) -> Self:
        self.while_condition = (
            None if condition is None else as_condition(condition, f"{self.label} while")
        )
        return self

    @property
    def loop_counter(self) -> BlackboardValue:
        """The 0-based iteration counter (an int on the blackboard while the Loop runs)."""
        return BlackboardValue(self.loop_counter_key, _COUNTER_TYPE)

    @property
    def for_each_value(self) -> BlackboardValue:
        """The current item of a for-each Loop (its type is what the list holds)."""
        if self.for_each is None:
            raise ValueError(f"{self.label} is no for-each Loop")
        return BlackboardValue(self.for_each.value_blackboard_key)

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        do_child = self._required(self.do_child, "do_child", "set_do_child")
        loop = message.loop
        loop.do.CopyFrom(do_child.build(build))
        if self.while_condition is not None:
            getattr(loop, "while").CopyFrom(self.while_condition.build(build))
        loop.max_times = self.max_times
        loop.loop_counter_key = self.loop_counter_key
        if self.for_each is not None:
            loop.for_each.CopyFrom(self.for_each)


def _for_each(
    label: str,
    generator: str | CelExpression | None,
    protos: Iterable[Message] | None,
    value_key: str | None,
    max_times: int,
    while_condition: object,
) -> bt_pb2.ForEach | None:
    """The ForEach of a Loop, refused here as the executive would refuse it."""
    if generator is None and protos is None:
        if value_key is not None:
            raise ValueError(
                f"{label}: for_each_value_key needs for_each_generator_cel_expression or "
                "for_each_protos"
            )
        return None
    if generator is not None and protos is not None:
        raise ValueError(
            f"{label}: give for_each_generator_cel_expression or for_each_protos, not both"
        )
    if max_times:
        raise ValueError(f"{label}: max_times cannot be combined with for_each (as in Flowstate)")
    if while_condition is not None:
        raise ValueError(f"{label}: while_condition cannot be combined with for_each")
    if value_key is None:
        raise ValueError(f"{label}: a for-each Loop needs for_each_value_key")
    spec = bt_pb2.ForEach(value_blackboard_key=check_key(value_key, "for_each_value_key"))
    if generator is not None:
        text = str(generator)
        if not text.strip():
            raise ValueError(f"{label}: for_each_generator_cel_expression is empty")
        spec.generator_cel_expression = text
    else:
        assert protos is not None
        for index, item in enumerate(protos):
            if not isinstance(item, Message):
                raise TypeError(
                    f"{label}: for_each_protos[{index}] is {type(item).__name__}, not a message"
                )
            spec.protos.items.add().Pack(item)
    return spec


class Branch(Node):
    """Runs ``then`` if the condition holds, else ``else``; a missing ``else`` for a
    false condition succeeds."""

    def __init__(
        self,
        if_condition: ConditionLike | None = None,
        then_child: object = None,
        else_child: object = None,
        name: str | None = None,
        *,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.if_condition: Condition | None = None
        if if_condition is not None:
            self.set_if_condition(if_condition)
        self.then_child = optional_node(then_child, f"{self.label} then_child")
        self.else_child = optional_node(else_child, f"{self.label} else_child")

    def set_if_condition(self, condition: ConditionLike) -> Self:
        self.if_condition = as_condition(condition, f"{self.label} if")
        return self

    def set_then_child(self, child: object) -> Self:
        self.then_child = as_node(child, f"{self.label} then_child")
        return self

    def set_else_child(self, child: object) -> Self:
        self.else_child = optional_node(child, f"{self.label} else_child")
        return self

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        if self.if_condition is None:
            raise ValueError(
                f"{self.label} has no if_condition; give it with set_if_condition(...)"
            )
        then_child = self._required(self.then_child, "then_child", "set_then_child")
        branch = message.branch
        getattr(branch, "if").CopyFrom(self.if_condition.build(build))
        branch.then.CopyFrom(then_child.build(build))
        if self.else_child is not None:
            getattr(branch, "else").CopyFrom(self.else_child.build(build))
