"""The node base, decorators, and the leaf nodes: Task, Data, Fail, Debug.

Nodes are plain Python objects that may be built empty and filled later; the
btexec.v1 proto is made by ``proto()`` (ids are given then, see ids.py). A
skill instance placed where a node is expected is wrapped in a Task.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from datetime import timedelta
from typing import Self

from btexec.client.blackboard_value import (
    BlackboardValue,
    CelExpression,
    check_key,
    descriptor_of,
)
from btexec.client.choices import choice
from btexec.client.conditions import ConditionLike, as_condition
from btexec.client.debugging import (
    BreakpointType,
    DisabledResultState,
    NodeDebug,
    breakpoint_type,
    execution_settings,
)
from btexec.client.depth import check_depth, decodable
from btexec.client.errors import InvalidRequest
from btexec.client.extended_status import OnFailure
from btexec.client.ids import Build, assign_node_ids, check_node_id
from btexec.client.skills import SkillCall
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import any_pb2, duration_pb2
from google.protobuf.message import Message

LONGEST_TIMEOUT_SECONDS = 30 * 24 * 3600
"""The longest Task timeout an executive accepts (30 days)."""


class Decorators:
    """Properties that modify any node's control flow: for now a condition.

    A false condition fails the node at SELECTED with FAILED_CONDITION; it never runs.
    """

    def __init__(self, condition: ConditionLike | None = None) -> None:
        self.condition = None if condition is None else as_condition(condition, "BT.Decorators")

    def build(self, build: Build) -> bt_pb2.Decorators:
        message = bt_pb2.Decorators()
        if self.condition is not None:
            message.condition.CopyFrom(self.condition.build(build))
        return message

    def proto(self) -> bt_pb2.Decorators:
        return self.build(Build())

    def __repr__(self) -> str:
        return f"Decorators({self.condition!r})"


class Node(ABC):
    """The base of every node: a name, an optional fixed id and optional decorators."""

    def __init__(self, name: str | None = None, *, node_id: int | None = None) -> None:
        if name is not None and not isinstance(name, str):
            raise TypeError(f"a node name is a str, not {type(name).__name__}")
        self.name = name
        self.node_id = check_node_id(node_id)
        self.decorators: Decorators | None = None
        self.on_failure = OnFailure(self)  # on_failure.emit_extended_status_to(key)
        self.debug = NodeDebug()  # breakpoint and execution settings (debugging.py)

    def set_decorators(self, decorators: Decorators | ConditionLike | None) -> Self:
        """Set (or with None clear) the decorators; a bare condition is accepted too."""
        if decorators is None or isinstance(decorators, Decorators):
            self.decorators = decorators
        else:
            self.decorators = Decorators(as_condition(decorators, f"{self.label}.set_decorators"))
        return self

    def set_breakpoint(self, breakpoint: BreakpointType | str | None) -> Self:
        """Stop the operation BEFORE (once SELECTED) or AFTER (once terminal) this node;
        None clears it. Kept in the tree's decorators (docs/debugging.md)."""
        self.debug.breakpoint = breakpoint_type(breakpoint, f"{self.label}.set_breakpoint")
        return self

    def disable_execution(self, result_state: DisabledResultState | str | None = None) -> Self:
        """Skip this node (its skill and children never run); it ends in result_state, or
        unset in the state that lets its parent move on."""
        where = f"{self.label}.disable_execution"
        self.debug.settings = execution_settings(True, result_state, where)
        return self

    def enable_execution(self) -> Self:
        self.debug.settings = None
        return self

    @property
    def label(self) -> str:
        """How errors name this node."""
        kind = type(self).__name__
        return f"{kind} {self.name!r}" if self.name else kind

    def proto(self) -> bt_pb2.Node:
        """The node as a btexec.v1.Node, its subtree numbered as one id space."""
        with decodable(self.label):
            message = self.build(Build())
        assign_node_ids(message, self.label)
        return message

    def build(self, build: Build) -> bt_pb2.Node:
        """The proto within a larger build (ids are given by the enclosing tree)."""
        build.enter(self, self.label)
        build.node_depth += 1
        try:
            check_depth(build.node_depth, self.label)
            message = bt_pb2.Node(id=self.node_id or 0, name=self.name or "")
            if self.decorators is not None:
                message.decorators.CopyFrom(self.decorators.build(build))
            if (on_failure := self.on_failure.build()) is not None:
                message.decorators.on_failure.CopyFrom(on_failure)
            self.debug.fill(message.decorators)
            self._fill(message, build)
        finally:
            build.node_depth -= 1
            build.leave()
        return message

    @abstractmethod
    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        """Set this kind's field of the node message."""

    def _required(self, child: Node | None, what: str, setter: str) -> Node:
        if child is None:
            raise ValueError(f"{self.label} has no {what}; give it with {setter}(...)")
        return child

    def __repr__(self) -> str:
        return f"<{self.label}>"


def as_node(value: object, where: str) -> Node:
    """A node as given; a skill instance or a BehaviorCall proto wrapped in a Task."""
    if isinstance(value, Node):
        return value
    if isinstance(value, SkillCall | bt_pb2.BehaviorCall):
        return Task(value)
    hint = " (use BT.Sequence([...]) for a list)" if isinstance(value, list | tuple) else ""
    raise TypeError(
        f"{where}: expected a node or a skill instance, not {type(value).__name__}{hint}"
    )


def optional_node(value: object, where: str) -> Node | None:
    return None if value is None else as_node(value, where)


def duration(seconds: float | timedelta, where: str) -> duration_pb2.Duration:
    if isinstance(seconds, timedelta):
        seconds = seconds.total_seconds()
    if isinstance(seconds, bool) or not isinstance(seconds, int | float) or seconds <= 0:
        raise ValueError(f"{where}: a timeout is a positive number of seconds, not {seconds!r}")
    if seconds > LONGEST_TIMEOUT_SECONDS:  # what every executive refuses, not sent
        raise InvalidRequest.before_sending(
            f"{where}: {seconds} s exceeds the longest timeout, 30 days"
        )
    message = duration_pb2.Duration()
    message.FromNanoseconds(round(seconds * 1e9))
    return message


class Task(Node):
    """Calls a skill; its result goes to the blackboard under the instance's key.

    ``timeout`` (seconds) cancels the call when it runs longer.
    """

    def __init__(
        self,
        action: SkillCall | bt_pb2.BehaviorCall,
        name: str | None = None,
        *,
        node_id: int | None = None,
        timeout: float | timedelta | None = None,
    ) -> None:
        if not isinstance(action, SkillCall | bt_pb2.BehaviorCall):
            raise TypeError(
                f"BT.Task takes a skill instance (e.g. skills.echo(...)), not "
                f"{type(action).__name__}"
            )
        super().__init__(name if name is not None else action.skill_id, node_id=node_id)
        self.action = action
        self.timeout = None if timeout is None else duration(timeout, self.label)

    @property
    def result(self) -> BlackboardValue | None:
        """The skill's return value on the blackboard."""
        if isinstance(self.action, SkillCall):
            return self.action.result
        key = self.action.return_value_name
        return BlackboardValue(key) if key else None

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        call = message.task.call_behavior
        if isinstance(self.action, SkillCall):
            call.CopyFrom(self.action.proto())
        else:
            call.CopyFrom(self.action)
        if self.timeout is not None:
            call.timeout.CopyFrom(self.timeout)


class Data(Node):
    """Writes one blackboard value (from a proto or a CEL expression) or removes one."""

    class OperationType(enum.IntEnum):
        CREATE_OR_UPDATE = 1
        REMOVE = 2

    def __init__(
        self,
        *,
        blackboard_key: str = "",
        operation: OperationType | str = OperationType.CREATE_OR_UPDATE,
        cel_expression: str | BlackboardValue | CelExpression | None = None,
        proto: Message | None = None,
        name: str | None = None,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        operation = choice(Data.OperationType, operation, "BT.Data: operation")
        self.operation = Data.OperationType(operation)
        self.blackboard_key = check_key(blackboard_key, "BT.Data blackboard_key")
        given = [
            what
            for what, value in (("cel_expression", cel_expression), ("proto", proto))
            if value is not None
        ]
        if self.operation is Data.OperationType.REMOVE and given:
            raise ValueError(f"BT.Data: a REMOVE takes no {given[0]}")
        if self.operation is Data.OperationType.CREATE_OR_UPDATE and len(given) != 1:
            raise ValueError(
                "BT.Data: a CREATE_OR_UPDATE needs exactly one of cel_expression and proto"
            )
        if proto is not None and not isinstance(proto, Message):
            raise TypeError(
                f"BT.Data: proto must be a protobuf message, not {type(proto).__name__}"
            )
        self.cel_expression = None if cel_expression is None else str(CelExpression(cel_expression))
        self.value = proto

    @property
    def result(self) -> BlackboardValue:
        """The written value on the blackboard."""
        value_type = None
        if self.value is not None and not isinstance(self.value, any_pb2.Any):
            value_type = descriptor_of(self.value)
        return BlackboardValue(self.blackboard_key, value_type)

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        if self.operation is Data.OperationType.REMOVE:
            message.data.remove.blackboard_key = self.blackboard_key
            return
        write = message.data.create_or_update
        write.blackboard_key = self.blackboard_key
        if self.cel_expression is not None:
            write.cel_expression = self.cel_expression
        elif isinstance(self.value, any_pb2.Any):
            write.proto.CopyFrom(self.value)
        elif self.value is not None:
            write.proto.Pack(self.value)


class Fail(Node):
    """Always fails, with its message as the failure message."""

    def __init__(
        self, failure_message: str = "", name: str | None = None, *, node_id: int | None = None
    ) -> None:
        super().__init__(name, node_id=node_id)
        if not isinstance(failure_message, str):
            raise TypeError(
                f"BT.Fail: failure_message is a str, not {type(failure_message).__name__}"
            )
        self.failure_message = failure_message

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        message.fail.failure_message = self.failure_message


class Debug(Node):
    """Suspends the operation when selected; on resume succeeds (or fails if asked)."""

    def __init__(
        self, fail_on_resume: bool = False, name: str | None = None, *, node_id: int | None = None
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.fail_on_resume = bool(fail_on_resume)

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        message.debug.fail_on_resume = self.fail_on_resume
