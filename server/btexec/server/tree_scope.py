"""A blackboard scope per registered-tree call (docs/trees.md).

Every call of a registered tree (a TreeCall node) runs its nodes against its own scope, so
two calls of one `pick` tree, even in a Parallel, never read or overwrite each other's keys
(Flowstate: "PBT instances get their own scope"). A scope is a key prefix on the one
operation blackboard: the key `params` of the call whose scope is `root-4-pick` is kept as
`root-4-pick/params`. So the record, GetBlackboardValue, events and budgets need nothing new:
a client reads a call's value under its scoped name; CEL inside the call sees plain names
(the `/` keeps them out of CEL's reach outside it).

Two small adapters do it:

- ScopedBlackboard: a Blackboard that reads and writes the parent's entries under the
  prefix. It overrides every public method (tests/trees/test_scope.py holds it to that, so
  a method added to Blackboard later cannot silently bypass the prefix).
- ScopedContext: the caller's ExecutionContext with the blackboard swapped; everything else
  (events, suspension, skill counting, the debugger) is the caller's own, read and written
  through.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, cast

from btexec.server.blackboard import Blackboard, Frozen, Prepared, Writer
from google.protobuf import any_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext
    from btexec.server.events import EventLog

SEPARATOR = "/"


def scoped_key(scope: str, key: str) -> str:
    """The key as the operation's blackboard keeps it."""
    return f"{scope}{SEPARATOR}{key}"


class ScopedBlackboard(Blackboard):
    """The keys of one scope of `parent` (always the operation's own blackboard)."""

    def __init__(self, parent: Blackboard, scope: str) -> None:  # no super(): holds nothing
        if isinstance(parent, ScopedBlackboard):  # a call inside a call: still one prefix
            parent = parent.parent
        self.parent: Blackboard = parent
        self.scope = scope
        self._prefix = scope + SEPARATOR

    # What the operation's blackboard keeps for all scopes: read and set on the parent.
    @property
    def version(self) -> int:
        return self.parent.version

    @version.setter
    def version(self, value: int) -> None:
        self.parent.version = value

    @property
    def bytes(self) -> int:
        return self.parent.bytes

    @bytes.setter
    def bytes(self, value: int) -> None:
        self.parent.bytes = value

    @property
    def max_bytes(self) -> int:
        return self.parent.max_bytes

    @max_bytes.setter
    def max_bytes(self, value: int) -> None:
        self.parent.max_bytes = value

    @property
    def on_full(self) -> Callable[[str], None] | None:
        return self.parent.on_full

    @on_full.setter
    def on_full(self, value: Callable[[str], None] | None) -> None:
        self.parent.on_full = value

    @property
    def log(self) -> EventLog | None:
        return self.parent.log

    @log.setter
    def log(self, value: EventLog | None) -> None:
        self.parent.log = value

    # -- writes ----------------------------------------------------------------

    def set_message(self, key: str, message: Message, node: Writer | None = None) -> None:
        self.parent.set_message(self._prefix + key, message, node)

    def set_any(
        self,
        key: str,
        value: any_pb2.Any,
        node: Writer | None = None,
        message: Message | None = None,
    ) -> None:
        self.parent.set_any(self._prefix + key, value, node, message)

    def set_prepared(self, write: Prepared, node: Writer | None = None) -> None:
        """Its entry is sized for the unscoped key: written as the plain value it holds."""
        self.parent.set_any(self._prefix + write.key, write.value, node)

    def set_counter(self, key: str, value: int, node: Writer | None = None) -> None:
        self.parent.set_counter(self._prefix + key, value, node)

    def set_cel(self, key: str, value: Any, node: Writer | None = None) -> None:
        self.parent.set_cel(self._prefix + key, value, node)

    def remove(self, key: str, node: Writer | None = None) -> bool:
        return self.parent.remove(self._prefix + key, node)

    def clear(self) -> None:
        """Remove the scope's keys (each removal an event): a new call starts empty."""
        for key in [key for key in self.parent if key.startswith(self._prefix)]:
            self.parent.remove(key)

    def check_room(self, key: str, value: any_pb2.Any) -> None:
        self.parent.check_room(self._prefix + key, value)

    # -- reads -----------------------------------------------------------------

    def __getitem__(self, key: str) -> Any:
        return self.parent[self._prefix + key]

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and (self._prefix + key) in self.parent

    def __iter__(self) -> Iterator[str]:
        start = len(self._prefix)
        return iter([key[start:] for key in self.parent if key.startswith(self._prefix)])

    def __len__(self) -> int:
        return sum(1 for key in self.parent if key.startswith(self._prefix))

    def frozen(self, keys: frozenset[str], prefix: str = "") -> Frozen:
        return self.parent.frozen(keys, self._prefix + prefix)

    def type_url(self, key: str) -> str:
        return self.parent.type_url(self._prefix + key)

    def get_any(self, key: str) -> any_pb2.Any:
        return self.parent.get_any(self._prefix + key)

    def get_int(self, key: str, default: int) -> int:
        return self.parent.get_int(self._prefix + key, default)

    def snapshot(self) -> dict[str, any_pb2.Any]:
        return {key: self.get_any(key) for key in self}

    # -- waiting ---------------------------------------------------------------

    def close(self, reason: str) -> None:
        """The operation's blackboard closes itself (and so every scope) when it ends."""

    async def wait_for(self, key: str) -> None:
        await self.parent.wait_for(self._prefix + key)


class ScopedContext:
    """The caller's context with the call's blackboard: every other attribute is the
    caller's, read and written through (a `ctx.in_flight += 1` counts for the operation)."""

    __slots__ = ("_caller", "blackboard")

    def __init__(self, caller: ExecutionContext, blackboard: ScopedBlackboard) -> None:
        object.__setattr__(self, "_caller", caller)
        object.__setattr__(self, "blackboard", blackboard)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._caller, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "blackboard":
            object.__setattr__(self, name, value)
        else:
            setattr(self._caller, name, value)


def scoped_context(caller: ExecutionContext, scope: str) -> ExecutionContext:
    """A context for the nodes of one call: its blackboard is `scope` of the operation's."""
    caller_context = caller
    if isinstance(caller, ScopedContext):  # a call inside a call: wrap the operation's
        caller_context = cast("ExecutionContext", object.__getattribute__(caller, "_caller"))
    board = ScopedBlackboard(caller_context.blackboard, scope)
    return cast("ExecutionContext", ScopedContext(caller_context, board))
