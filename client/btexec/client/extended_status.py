"""Extended status in the client: ``node.on_failure`` and ``BT.ExtendedStatusMatch``.

``task.on_failure.emit_extended_status_to("task_error")`` makes the node write its
ExtendedStatus (component, code, title, messages, context) to the key when it fails;
``.emit_extended_status("cell.pick", 7, title=..., to_blackboard_key=...)`` wraps the
propagated status in one of the node's own. ``BT.ExtendedStatusMatch("task_error",
component="grasp", code=2101)`` then matches it (empty component / code 0: any). The
statuses the executive makes are tabled in behavior_tree.proto and docs/recovery.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

from btexec.client.blackboard_value import BlackboardValue, check_key
from btexec.client.conditions import Condition
from btexec.client.ids import Build
from btexec.v1 import behavior_tree_pb2 as bt_pb2

if TYPE_CHECKING:
    from btexec.client.nodes import Node

N = TypeVar("N", bound="Node")

_INT64 = 2**63


def _code(code: int, where: str) -> int:
    if isinstance(code, bool) or not isinstance(code, int) or not -_INT64 <= code < _INT64:
        raise ValueError(f"{where}: a status code is an int64, not {code!r}")
    return code


def _key(key: str | BlackboardValue, where: str) -> str:
    if isinstance(key, BlackboardValue):
        return key.blackboard_key
    if not isinstance(key, str):
        raise TypeError(f"{where}: a blackboard key is a str, not {type(key).__name__}")
    return check_key(key, where)


class OnFailure:
    """What a node does when it fails (Decorators.on_failure); each setter returns the
    node, so ``BT.Task(...).on_failure.emit_extended_status_to("e")`` is still the Task."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.to_blackboard_key: str | None = None
        self.extended_status: bt_pb2.ExtendedStatus | None = None

    def emit_extended_status_to(self, to_blackboard_key: str) -> Node:
        """On failure write the propagated status (a btexec.v1.ExtendedStatus) to the key."""
        self.to_blackboard_key = _key(to_blackboard_key, f"{self._node.label} on_failure")
        self.extended_status = None
        return self._node

    def emit_extended_status(
        self,
        component: str,
        code: int,
        *,
        title: str = "",
        user_message: str = "",
        debug_message: str = "",
        to_blackboard_key: str,
    ) -> Node:
        """On failure write this status, with the propagated one as its context; the
        node's ancestors then carry it."""
        where = f"{self._node.label} on_failure"
        if not isinstance(component, str) or not component:
            raise ValueError(f"{where}: the status needs a component (e.g. 'cell.pick')")
        self.to_blackboard_key = _key(to_blackboard_key, where)
        self.extended_status = bt_pb2.ExtendedStatus(
            component=component,
            code=_code(code, where),
            title=title,
            user_message=user_message,
            debug_message=debug_message,
        )
        return self._node

    @property
    def status(self) -> BlackboardValue:
        """A reference to the emitted status (``node.on_failure.status.code == 2101``)."""
        if self.to_blackboard_key is None:
            raise ValueError(f"{self._node.label} emits no status; call emit_extended_status_to")
        return BlackboardValue(self.to_blackboard_key, bt_pb2.ExtendedStatus)

    def build(self) -> bt_pb2.FailureSettings | None:
        if self.to_blackboard_key is None:
            return None
        settings = bt_pb2.FailureSettings()
        emit = settings.emit_extended_status
        emit.to_blackboard_key = self.to_blackboard_key
        if self.extended_status is not None:
            emit.extended_status.CopyFrom(self.extended_status)
        return settings


class ExtendedStatusMatch(Condition):
    """True iff the ExtendedStatus at the key has this component and code; an empty
    component or code 0 matches any, and the component may be a glob ("skill.*")."""

    def __init__(
        self, blackboard_key: str | BlackboardValue, component: str = "", code: int = 0
    ) -> None:
        self.blackboard_key = _key(blackboard_key, "BT.ExtendedStatusMatch")
        if not isinstance(component, str):
            raise TypeError(f"BT.ExtendedStatusMatch: component is a str, not {component!r}")
        self.component = component
        self.code = _code(code, "BT.ExtendedStatusMatch")

    def build(self, build: Build) -> bt_pb2.Condition:
        return bt_pb2.Condition(
            status_match=bt_pb2.ExtendedStatusMatch(
                blackboard_key=self.blackboard_key, component=self.component, code=self.code
            )
        )

    def __repr__(self) -> str:
        return (
            f"ExtendedStatusMatch({self.blackboard_key!r}, component={self.component!r}, "
            f"code={self.code})"
        )
