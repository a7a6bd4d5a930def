"""The store interface the executive writes its record through.

Methods are synchronous and called from one writer (a thread, or the writer
process: store/writer.py; never from the event loop), so an implementation may
block on disk. The executive tells a
client nothing (an event, a state, an answer) before the write that holds it
has returned (DESIGN §10). A state change reaches the store through `commit`:
the operation's row in the same transaction as the batch holding its state
event, so a crash can never leave a row and its events disagreeing.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

from btexec.server.events import EventRecord
from btexec.v1 import behavior_tree_pb2, executive_pb2
from google.protobuf import any_pb2


@dataclass
class OperationRecord:
    """One operation as kept: the tree as created plus its run bookkeeping."""

    operation_id: str
    tree: behavior_tree_pb2.BehaviorTree
    state: executive_pb2.OperationState.ValueType = executive_pb2.OPERATION_STATE_ACCEPTED
    create_time: float = 0.0
    start_time: float | None = None
    end_time: float | None = None
    execution: int = 0
    last_sequence: int = 0
    failure: executive_pb2.NodeFailure | None = None
    blackboard_keys: list[str] = field(default_factory=list)
    creator: str = ""  # the principal that created it; "" when tokens are off


class AuditRecord(NamedTuple):
    """One call that is not a read, as the audit keeps it (security/audit.py)."""

    seq: int  # given by the store (0 before it is kept)
    time: float  # Unix seconds, when the call ended
    principal: str
    role: str
    rpc: str
    operation: str
    code: int  # a grpc status code number, 0 = OK
    message: str


class BlackboardSave(NamedTuple):
    """A blackboard to keep (Store.save_blackboard's arguments), as a group carries it."""

    operation_id: str
    execution: int
    values: Mapping[str, any_pb2.Any]


class TreeRecord(NamedTuple):
    """One registered tree (TreeRegistry, docs/trees.md) as the record keeps it."""

    tree_id: str  # the id Tasks call it by (its tree.tree_id)
    tree: behavior_tree_pb2.BehaviorTree  # as registered, signature included
    register_time: float  # Unix seconds of its last registration


class Store(Protocol):
    """Every method the executive calls on its record, and nothing it must probe for: the
    memory, SQLite and PostgreSQL stores all implement the whole of it.

    What each method does is said here, once; an implementation repeats only its signature
    (mypy holds each to this one) and says what is its own. tests/store/test_store_contract.py
    holds all three to the same behaviour."""

    @property
    def group_commit(self) -> bool:
        """True when event batches of several operations may share one transaction
        (`append_events` of their concatenation); the writer then groups what is queued
        together (store/writer.py). False keeps one transaction per batch."""

    def recover_interrupted(self) -> list[str]:
        """At start, before anything runs: end what a previous executive left running
        (FAILED, FAILURE_REASON_EXECUTIVE_RESTARTED, an event after its last committed one);
        returns their ids."""

    def prune(
        self,
        keep_operations: int = 0,
        keep_seconds: float = 0.0,
        protect: Collection[str] = (),
        limit: int = 0,
    ) -> list[str]:
        """Delete finished operations beyond the newest `keep_operations` or ended more than
        `keep_seconds` ago (0 = no limit), oldest first, never one in `protect`, at most
        `limit` (0: all) at a time; returns their ids (--keep-operations, --keep-for)."""

    def announce(self, address: str) -> None:
        """Once listening: where this executive is reached. A fleet's shared record (the
        PostgreSQL store) lists it for the fleet view; a record of one executive ignores it."""

    def save_operation(self, record: OperationRecord) -> None:
        """Insert or replace the operation's row."""

    def append_events(self, events: Sequence[EventRecord]) -> None:
        """Commit a batch of events (one transaction); raise if they are not durable."""

    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """Commit a batch of events and the operation's row in one transaction (all or
        nothing): the row's state change is among these events. Raise if not durable."""

    def commit_group(
        self,
        commits: Sequence[tuple[Sequence[EventRecord], OperationRecord | None]],
        created: Sequence[OperationRecord] = (),
        blackboards: Sequence[BlackboardSave] = (),
    ) -> None:
        """Commit several batches, each with the row of a state among its events or None,
        in order; at most one row per operation. Each batch and its row are all or nothing
        together, as with `commit`; a `group_commit` store writes the whole group in one
        transaction. With them go `created` rows (`save_operation`'s, written before any
        batch: none of their operations has an event yet) and `blackboards`
        (`save_blackboard`'s, after the batches, in order). Raise if not durable: the writer
        then writes them one by one, and a batch the record already holds is left out (so a
        retry never repeats one)."""

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        """Replace the kept blackboard of the operation with these values."""

    def get_operation(self, operation_id: str) -> OperationRecord | None: ...

    def list_operations(
        self,
        states: Iterable[int] = (),
        limit: int = 100,
        after_id: str = "",
        creator: str | None = None,
    ) -> list[OperationRecord]:
        """Operations ordered by (create_time, id), after the given id (and only `creator`'s
        when it is not None)."""

    def append_audit(self, entries: Sequence[AuditRecord]) -> None:
        """Keep these audit entries (their seq is given here), dropping beyond the bound."""

    def audit_entries(
        self, principal: str = "", since: float = 0.0, limit: int = 100, after_seq: int = 0
    ) -> list[AuditRecord]:
        """Audit entries by seq, after `after_seq`, of `principal` ('' = all), from `since`."""

    def prune_audit(self, keep_seconds: float) -> None:
        """Drop audit entries older than `keep_seconds` (--keep-for)."""

    def events(self, operation_id: str, after_sequence: int = 0) -> list[EventRecord]:
        """Events of "operations/{operation_id}" with a larger sequence, in order."""

    def blackboard(self, operation_id: str) -> dict[str, any_pb2.Any]: ...

    def delete_operation(self, operation_id: str) -> None: ...

    # Registered trees (TreeRegistry): a small table of their own, read once at start and
    # written by RegisterTree/DeleteTree; the executive answers those only after the write.

    def save_tree(self, record: TreeRecord) -> None:
        """Insert or replace the registered tree `record.tree_id` (one transaction)."""

    def delete_tree(self, tree_id: str) -> None:
        """Remove the registered tree `tree_id`; nothing happens if it is not kept."""

    def trees(self) -> list[TreeRecord]:
        """Every registered tree, ordered by tree_id."""

    def close(self) -> None: ...
