"""The Store methods whose logic the SQLite and the PostgreSQL records share, written once.

Both keep the same tables and rows (sql_rows.py) and follow the same rules (DESIGN §10):
restart recovery, the check that batches are contiguous, blackboards, deletion and
retention, the audit, registered trees, and every read. What differs is how each reaches its
database, and the few statements they spell differently (sql_dialect.py); a backend gives:

- `_write(what, work, ...)`: `work(conn)` in one transaction (or one autocommit statement)
  on the writer connection, StoreError naming `what` and the record when it fails;
- `_read(what, query, parameters)`: rows as dicts, on a connection for reads;
- `_execute_many(conn, query, rows)`: one statement for many rows;
- `_trim_audit(conn, keep)`: drop the scope's audit entries beyond the newest `keep`;
- `_holds_batch` and `_pruned` where it has more to do (a lost connection; page reuse).

Its hot path (append_events, commit, save_operation) stays with each backend: that is where
their transactions, caches and statement counts really differ (sqlite.py, postgres.py).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from btexec.server.events import EventRecord
from btexec.server.replay import replay
from btexec.server.store import schema
from btexec.server.store.base import AuditRecord, BlackboardSave, OperationRecord, TreeRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.event_batches import decode_events, encode_events
from btexec.server.store.sql_dialect import Dialect, Where
from btexec.server.store.sql_rows import (
    ACTIVE,
    AUDIT_KEEP,
    AUDIT_TRIM_EVERY,
    BATCH_COLUMNS,
    NO_FAILURE_REASON,
    OPERATION_COLUMNS,
    RESTARTED,
    RESTARTED_MESSAGE,
    TERMINAL,
    UNSPECIFIED_NODE_STATE,
    BatchRow,
    events_from_rows,
    failure_columns,
    filter_operations,
    tree_from_row,
)
from btexec.server.store.stored_record import record_from_row
from btexec.v1 import behavior_tree_pb2, executive_pb2
from google.protobuf import any_pb2

log = logging.getLogger(__name__)
R = TypeVar("R")
AUDIT_COLUMNS = ("time", "principal", "role", "rpc", "operation", "code", "message")
"""An audit row as inserted (AuditRecord's fields after seq, which the table gives)."""


class Cursor(Protocol):
    """What the shared code reads of a statement's result (sqlite3's and psycopg's)."""

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...


class Connection(Protocol):
    """What the shared code uses of a connection: sqlite-utils' Database and psycopg's
    Connection both have it."""

    def execute(self, query: str, parameters: Sequence[Any], /) -> Cursor: ...


C = TypeVar("C", bound=Connection)


class SqlStore(Generic[C]):
    """The shared half of an SQL record; a backend subclasses it with its connection type
    `C` (see the module docstring for what it must give)."""

    dialect: ClassVar[Dialect]
    path: str  # the record as errors name it (a file, or a URL without its password)

    def __init__(self, scope: Mapping[str, Any]) -> None:
        self._scope = dict(scope)  # column -> value every row of this store has
        self._write_lock = threading.RLock()  # every write, and the caches below
        self._restartable: set[str] = set()  # pruned or deleted here: may be recorded anew
        self._trees: dict[str, behavior_tree_pb2.BehaviorTree] = {}  # the last one written
        self._last_sequence: dict[str, int] = {}  # the last event recorded, per operation
        self._audit_appended = 0  # entries appended since the last trim

    # -- what a backend gives -----------------------------------------------------------

    def _write(
        self,
        what: str,
        work: Callable[[C], R],
        *,
        operation: str = "",
        size: int = 0,
        transaction: bool = True,
    ) -> R:
        """`work` on the writer connection in one transaction (without `transaction`: in
        autocommit, for one statement); `operation` is whose write it is, `size` about how
        many bytes it writes."""
        raise NotImplementedError

    def _read(self, what: str, query: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
        raise NotImplementedError

    def _execute_many(self, conn: C, query: str, rows: Sequence[Sequence[Any]]) -> None:
        raise NotImplementedError

    def _trim_audit(self, conn: C, keep: int) -> None:
        raise NotImplementedError

    def _audit_bound(self) -> tuple[int, int]:
        """(entries kept, appends between two trims): read at each append, so a backend's
        module may say its own."""
        return AUDIT_KEEP, AUDIT_TRIM_EVERY

    def _holds_batch(self, conn: C, ident: str, first: int, last: int) -> bool:
        """Whether a batch the record already has up to is exactly this one, written by a
        commit whose answer was lost with its connection: never, unless a backend says."""
        return False

    def _pruned(self, doomed: Sequence[str]) -> None:
        """After pruning (write lock held): anything the backend does then."""

    @property
    def _located(self) -> str:
        """Where a row of this store is, for errors: 'in PATH'."""
        return f"in {self.path}"

    # -- statements ---------------------------------------------------------------------

    def _where(self) -> Where:
        """A WHERE clause on this store's rows only."""
        return Where(self.dialect, self._scope)

    def _sql(self, query: str) -> str:
        return self.dialect.sql(query)

    def _fetch(self, conn: C, query: str, parameters: Sequence[Any]) -> list[Any]:
        return conn.execute(self._sql(query), parameters).fetchall()

    def _insert(self, table: str, columns: Sequence[str], binary: Collection[str] = ()) -> str:
        """INSERT of `columns` and the scope's into `table` (values: `_scoped`)."""
        names = [*columns, *self._scope]
        marks = ", ".join("%b" if name in binary else "%s" for name in names)
        return self._sql(f"INSERT INTO btexec.{table} ({', '.join(names)}) VALUES ({marks})")

    def _scoped(self, values: Sequence[Any]) -> tuple[Any, ...]:
        """`values` and the scope's, for an `_insert` statement."""
        return (*values, *self._scope.values())

    # -- event batches ------------------------------------------------------------------

    def _new_batches(self, conn: C, rows: list[BatchRow]) -> list[BatchRow]:
        """The batch rows to insert, refusing overlaps and gaps; a batch the record holds
        already (`_holds_batch`) is left out."""
        pending: dict[str, int] = {}
        written: set[tuple[str, int]] = set()
        self._learn_sequences(conn, {row[0] for row in rows} - self._last_sequence.keys())
        for ident, first, last, *_ in rows:
            known = pending[ident] if ident in pending else self._known_sequence(conn, ident)
            if first <= known:
                if self._holds_batch(conn, ident, first, last):
                    written.add((ident, first))
                    pending[ident] = max(known, last)
                    continue
                raise StoreError(
                    f"events {first}..{last} of operations/{ident}: the record already "
                    f"has them up to {known}"
                )
            if first != known + 1 and not (known == 0 and ident in self._restartable):
                # An earlier batch failed: recording later ones would leave a gap, and
                # the executive would show watchers events the record does not have.
                raise StoreError(
                    f"events {first}..{last} of operations/{ident}: the record lacks "
                    f"events {known + 1}..{first - 1} (an earlier write failed)"
                )
            pending[ident] = last
        return [row for row in rows if (row[0], row[1]) not in written]

    def _inserted(self, rows: list[BatchRow]) -> None:
        """After the commit of `rows`: the caches."""
        for row in rows:
            self._last_sequence[row[0]] = max(self._last_sequence.get(row[0], 0), row[2])
        self._restartable.difference_update(row[0] for row in rows)

    def _learn_sequences(self, conn: C, idents: Collection[str]) -> None:
        """The last recorded event of each of these operations, into the cache, in one
        query: a group holds the first batch of many new operations, and a query each
        cost the writer a statement each (see SqliteStore._insert_batches)."""
        if len(idents) <= 1:
            return  # _known_sequence asks for one on its own
        found = dict.fromkeys(idents, 0)
        marks = ", ".join(["%s"] * len(found))
        for ident, last in self._fetch(
            conn,
            "SELECT operation_id, max(last_sequence) FROM btexec.event_batches "
            f"WHERE operation_id IN ({marks}) GROUP BY operation_id",
            list(found),
        ):
            found[str(ident)] = int(last or 0)
        self._last_sequence.update(found)

    def _known_sequence(self, conn: C, ident: str) -> int:
        known = self._last_sequence.get(ident)
        if known is None:
            rows = self._fetch(
                conn,
                "SELECT max(last_sequence) FROM btexec.event_batches WHERE operation_id = %s",
                [ident],
            )
            known = self._last_sequence[ident] = int(rows[0][0] or 0) if rows else 0
        return known

    def _last_event(self, conn: C, ident: str) -> EventRecord | None:
        rows = self._fetch(
            conn,
            "SELECT count, format, data FROM btexec.event_batches WHERE operation_id = %s "
            "ORDER BY first_sequence DESC LIMIT 1",
            [ident],
        )
        if not rows or rows[0][1] != schema.EVENTS_FORMAT:
            return None
        count, _, data = rows[0]
        return decode_events(f"operations/{ident}", bytes(data), int(count))[-1]

    # -- blackboards and deletion -------------------------------------------------------

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        work, size = self._blackboards_write([BlackboardSave(operation_id, execution, values)])
        with self._write_lock:
            self._write(f"the blackboard of operation {operation_id}", work, size=size)

    def _blackboards_write(
        self, saves: Sequence[BlackboardSave]
    ) -> tuple[Callable[[C], None], int]:
        """The statements that replace these operations' kept blackboards (the last save
        of each wins), for the caller's transaction (save_blackboard's own, or a group's):
        one DELETE and one INSERT however many there are; and about how many bytes."""
        last = {save.operation_id: save for save in saves}
        rows = [
            self._scoped((ident, key, save.execution, value.type_url, value.value))
            for ident, save in last.items()
            for key, value in save.values.items()
        ]
        columns = ("operation_id", "key", "execution", "type_url", "value")
        insert = self._insert("blackboards", columns, binary={"value"})
        where = self._where().among("operation_id", last)

        def work(conn: C) -> None:
            conn.execute(
                self._sql(f"DELETE FROM btexec.blackboards{where.clause}"), where.parameters
            )
            if rows:
                self._execute_many(conn, insert, rows)

        size = sum(value.ByteSize() for save in last.values() for value in save.values.values())
        return work, size

    def delete_operation(self, operation_id: str) -> None:
        with self._write_lock:
            self._write(
                f"the deletion of operation {operation_id}",
                lambda conn: self._delete(conn, [operation_id]),
            )
            self._forget([operation_id])

    def _delete(self, conn: C, idents: Sequence[str]) -> None:
        for table, key in (("event_batches", "operation_id"), ("blackboards", "operation_id")):
            where = self._where().among(key, idents)
            conn.execute(self._sql(f"DELETE FROM btexec.{table}{where.clause}"), where.parameters)
        where = self._where().among("id", idents)
        conn.execute(self._sql(f"DELETE FROM btexec.operations{where.clause}"), where.parameters)

    def _forget(self, idents: Iterable[str]) -> None:
        """The caches of deleted operations (write lock held)."""
        for ident in idents:
            self._restartable.add(ident)
            self._trees.pop(ident, None)
            self._last_sequence.pop(ident, None)

    # -- restart --------------------------------------------------------------------------

    def recover_interrupted(self) -> list[str]:
        """Fail what was running when the executive died (this store's rows only); returns
        their ids.

        Each gets one operation event (FAILED, FAILURE_REASON_EXECUTIVE_RESTARTED) right
        after its last committed one, so its sequence stays contiguous and a watcher
        resuming after the restart gets the rest and then the end, and its blackboard
        rebuilt from its write events (`_rebuild_blackboard`). One whose terminal event was
        committed but not its final row takes the state that event says instead. Then every
        finished row whose last_sequence is not its events' (a record written before rows
        went with their events) is brought in line the same way (`_reconcile`).
        """
        where = self._where().among("state", ACTIVE)
        query = (
            f"SELECT id, execution FROM btexec.operations{where.clause} ORDER BY create_time, id"
        )
        with self._write_lock:
            rows = self._write(
                "the recovery of interrupted operations",
                lambda conn: self._fetch(conn, query, where.parameters),
            )
            interrupted = [(str(ident), int(execution)) for ident, execution in rows]
            for ident, execution in interrupted:
                restarted = executive_pb2.NodeFailure(
                    failure_reason=RESTARTED,
                    failure_message=RESTARTED_MESSAGE,
                )
                self._end(ident, execution, executive_pb2.OPERATION_STATE_FAILED, restarted)
                self._rebuild_blackboard(ident, execution)
            self._reconcile()
            return [ident for ident, _ in interrupted]

    def _rebuild_blackboard(self, ident: str, execution: int) -> None:
        """An interrupted execution's final blackboard, replayed from its write events:
        exactly what its committed events say (what clients can have been told), where
        the blackboard saved at an execution's end never came. It reads the
        operation's events once, at the restart only."""
        events = (event for event in self.events(ident) if event.execution == execution)
        self.save_blackboard(ident, execution, replay(events).values)

    def _reconcile(self) -> None:
        """Finished rows that claim another last event than the record's: the row is
        taken from a terminal last event, or its end is appended as a terminal event."""
        where = self._where().among("state", TERMINAL)
        query = (
            "SELECT id, execution, state, failure, last_sequence, (SELECT b.last_sequence "
            "FROM btexec.event_batches b WHERE b.operation_id = o.id ORDER BY "
            f"b.first_sequence DESC LIMIT 1) FROM btexec.operations o{where.clause}"
        )
        rows = self._write(
            "the check of finished operations",
            lambda conn: self._fetch(conn, query, where.parameters),
        )
        for ident, execution, state, failure, claimed, stored in rows:
            if claimed == (stored or 0):
                continue
            log.warning(
                "operation %s: its row ends at event %s, the record's events at %s; made to agree",
                ident,
                claimed,
                stored or 0,
            )
            parsed = executive_pb2.NodeFailure.FromString(bytes(failure)) if failure else None
            self._end(str(ident), int(execution), int(state), parsed, row_failure_wins=True)

    def _end(
        self,
        ident: str,
        execution: int,
        state: int,
        failure: executive_pb2.NodeFailure | None,
        row_failure_wins: bool = False,
    ) -> None:
        """Row and events agree on the operation's end: a committed terminal last event
        wins, otherwise one saying `state` (and `failure`) is appended; one transaction.
        With `row_failure_wins`, a last event that says the same state keeps the row's
        failure (it names the node, the event only the reason)."""
        row = self._where().add("id = %s", ident)
        update = self._sql(
            "UPDATE btexec.operations SET state = %s, end_time = %s, last_sequence = %s, "
            f"failure_reason = %s, failure_message = %s, failure = %b{row.clause}"
        )

        def work(conn: C) -> EventRecord:
            end_failure = failure
            last = self._last_event(conn, ident)
            if last is not None and last.operation_state in TERMINAL:
                event = last
                same = row_failure_wins and last.operation_state == state
                end_failure = failure if same else None
                if not same and event.operation_state == executive_pb2.OPERATION_STATE_FAILED:
                    end_failure = executive_pb2.NodeFailure(
                        failure_reason=event.failure_reason,
                        failure_message=event.failure_message,
                    )
            else:
                self._last_sequence.pop(ident, None)  # read again: a retry may find it there
                event = EventRecord(
                    f"operations/{ident}",
                    self._known_sequence(conn, ident) + 1,
                    execution,
                    "",
                    0,
                    "",
                    UNSPECIFIED_NODE_STATE,
                    UNSPECIFIED_NODE_STATE,
                    failure.failure_reason if failure is not None else NO_FAILURE_REASON,
                    failure.failure_message if failure is not None else "",
                    time.time_ns(),
                    executive_pb2.OperationState.ValueType(state),
                )
                data = encode_events([event])
                batch = (ident, event.sequence, event.sequence, 1, schema.EVENTS_FORMAT, data)
                insert = self._insert("event_batches", BATCH_COLUMNS, binary={"data"})
                conn.execute(insert, self._scoped(batch))
            columns = failure_columns(end_failure)
            values = [event.operation_state, event.time_ns / 1e9, event.sequence]
            conn.execute(update, [*values, *columns.values(), *row.parameters])
            return event

        with self._write_lock:
            self._last_sequence.pop(ident, None)
            event = self._write(f"the recovery of operation {ident}", work)
            self._last_sequence[ident] = event.sequence

    # -- retention ----------------------------------------------------------------------

    def prune(
        self,
        keep_operations: int = 0,
        keep_seconds: float = 0.0,
        protect: Collection[str] = (),
        limit: int = 0,
    ) -> list[str]:
        """The retention limits of Store.prune (base.py), in SQL over this store's rows.

        Never touches an operation that is not this store's (a fleet's shared PostgreSQL
        record). Deletes at most `limit` (0: all) in one transaction: with a batch row per
        event batch an operation is a handful of rows, so a call of 100 takes milliseconds,
        and the executive calls again (after whatever it queued meanwhile) while a call
        returns a full `limit`.
        """
        if keep_operations <= 0 and keep_seconds <= 0:
            return []
        reasons: list[str] = []  # any of them dooms a finished operation
        parameters: list[Any] = []
        if keep_operations > 0:
            newest = self._where()
            reasons.append(
                f"id NOT IN (SELECT id FROM btexec.operations{newest.clause} "
                "ORDER BY create_time DESC, id DESC LIMIT %s)"
            )
            parameters += [*newest.parameters, keep_operations]
        if keep_seconds > 0:
            reasons.append("end_time < %s")
            parameters.append(time.time() - keep_seconds)
        where = self._where().among("state", TERMINAL)
        where.add(f"({' OR '.join(reasons)})", *parameters).not_among("id", protect)
        query = f"SELECT id FROM btexec.operations{where.clause} ORDER BY create_time, id LIMIT %s"
        last = limit if limit > 0 else self.dialect.unlimited

        def work(conn: C) -> list[str]:
            doomed = [str(row[0]) for row in self._fetch(conn, query, [*where.parameters, last])]
            if doomed:
                self._delete(conn, doomed)
            return doomed

        with self._write_lock:
            doomed = self._write("the pruning of finished operations", work)
            self._forget(doomed)
            if doomed:
                self._pruned(doomed)
            return doomed

    # -- audit --------------------------------------------------------------------------

    def append_audit(self, entries: Sequence[AuditRecord]) -> None:
        """The entries in one transaction (their seq is the table's); every
        AUDIT_TRIM_EVERY entries, this store's beyond its newest AUDIT_KEEP go."""
        if not entries:
            return
        rows = [self._scoped(entry[1:]) for entry in entries]
        insert = self._insert("audit", AUDIT_COLUMNS)
        keep, every = self._audit_bound()
        with self._write_lock:
            self._audit_appended += len(entries)
            trim = self._audit_appended >= every

            def work(conn: C) -> None:
                self._execute_many(conn, insert, rows)
                if trim:
                    self._trim_audit(conn, keep)

            self._write("audit entries", work, size=sum(len(str(entry[1:])) for entry in entries))
            if trim:
                self._audit_appended = 0

    def prune_audit(self, keep_seconds: float) -> None:
        if keep_seconds <= 0:
            return
        where = self._where().add("time < %s", time.time() - keep_seconds)
        self._write(
            "the pruning of audit entries",
            lambda conn: conn.execute(
                self._sql(f"DELETE FROM btexec.audit{where.clause}"), where.parameters
            ),
        )

    # -- registered trees (TreeRegistry) --------------------------------------------------

    def save_tree(self, record: TreeRecord) -> None:
        data = record.tree.SerializeToString(deterministic=True)
        key = ", ".join([*self._scope, "id"])
        upsert = self._insert("trees", ("id", "tree", "register_time"), binary={"tree"}) + (
            f" ON CONFLICT ({key}) DO UPDATE SET tree = EXCLUDED.tree, "
            "register_time = EXCLUDED.register_time"
        )
        values = self._scoped((record.tree_id, data, record.register_time))
        self._write(
            f"registered tree {record.tree_id}",
            lambda conn: conn.execute(upsert, values),
            size=len(data),
        )

    def delete_tree(self, tree_id: str) -> None:
        where = self._where().add("id = %s", tree_id)
        self._write(
            f"the deletion of registered tree {tree_id}",
            lambda conn: conn.execute(
                self._sql(f"DELETE FROM btexec.trees{where.clause}"), where.parameters
            ),
        )

    def trees(self) -> list[TreeRecord]:
        rows = self._select(
            "the registered trees",
            "SELECT id, tree, register_time FROM btexec.trees",
            self._where(),
            "ORDER BY id",
        )
        return [
            TreeRecord(
                row["id"],
                tree_from_row(row["tree"], f"registered tree {row['id']} {self._located}"),
                row["register_time"],
            )
            for row in rows
        ]

    # -- reads (any thread) ---------------------------------------------------------------

    def _select(
        self, what: str, select: str, where: Where, tail: str = "", *tail_parameters: Any
    ) -> list[dict[str, Any]]:
        """The rows `select` (SELECT ... FROM btexec.TABLE) gives where `where` holds, then
        `tail` (ORDER BY, LIMIT) with its parameters."""
        query = self._sql(f"{select}{where.clause} {tail}")
        return self._read(what, query, [*where.parameters, *tail_parameters])

    def get_operation(self, operation_id: str) -> OperationRecord | None:
        rows = self._select(
            f"operation {operation_id}",
            f"SELECT {OPERATION_COLUMNS} FROM btexec.operations",
            self._where().add("id = %s", operation_id),
        )
        return record_from_row(self.path, rows[0]) if rows else None

    def list_operations(
        self,
        states: Iterable[int] = (),
        limit: int = 100,
        after_id: str = "",
        creator: str | None = None,
    ) -> list[OperationRecord]:
        where = filter_operations(self._where(), states, creator)
        if after_id:
            after = self._where().add("id = %s", after_id)
            where.add(
                "(create_time, id) > (SELECT create_time, id FROM btexec.operations"
                f"{after.clause})",
                *after.parameters,
            )
        rows = self._select(
            "the list of operations",
            f"SELECT {OPERATION_COLUMNS} FROM btexec.operations",
            where,
            "ORDER BY create_time, id LIMIT %s",
            limit,
        )
        return [record_from_row(self.path, row) for row in rows]

    def audit_entries(
        self, principal: str = "", since: float = 0.0, limit: int = 100, after_seq: int = 0
    ) -> list[AuditRecord]:
        where = self._where().add("seq > %s", after_seq)
        if principal:
            where.add("principal = %s", principal)
        if since:
            where.add("time >= %s", since)
        rows = self._select(
            "the audit entries",
            f"SELECT seq, {', '.join(AUDIT_COLUMNS)} FROM btexec.audit",
            where,
            "ORDER BY seq LIMIT %s",
            limit,
        )
        return [AuditRecord(**row) for row in rows]

    def events(self, operation_id: str, after_sequence: int = 0) -> list[EventRecord]:
        where = self._where().add("operation_id = %s", operation_id)
        rows = self._select(
            f"the events of operation {operation_id}",
            "SELECT first_sequence, count, format, data FROM btexec.event_batches",
            where.add("last_sequence > %s", after_sequence),
            "ORDER BY first_sequence",
        )
        return events_from_rows(f"operations/{operation_id}", rows, after_sequence)

    def blackboard(self, operation_id: str) -> dict[str, any_pb2.Any]:
        rows = self._select(
            f"the blackboard of operation {operation_id}",
            "SELECT key, type_url, value FROM btexec.blackboards",
            self._where().add("operation_id = %s", operation_id),
            "ORDER BY key",
        )
        return {
            row["key"]: any_pb2.Any(type_url=row["type_url"], value=bytes(row["value"]))
            for row in rows
        }


class RowWrite:
    """One operation row about to be written, and the store's tree cache after its commit:
    the executive passes the same tree object until a run ends, so a row whose tree is the
    one last written (`unchanged`) need not carry it again."""

    def __init__(
        self,
        store: SqlStore[Any],
        record: OperationRecord,
        earlier: Mapping[str, behavior_tree_pb2.BehaviorTree] | None = None,
    ) -> None:
        """`earlier`: trees of rows written before this one in the same transaction (a
        created row and the first state change, committed together by a group)."""
        self.trees = store._trees
        self.record = record
        ident = record.operation_id
        written = earlier[ident] if earlier and ident in earlier else store._trees.get(ident)
        self.unchanged = written is record.tree

    def committed(self) -> None:
        ident = self.record.operation_id
        if self.record.state in TERMINAL:
            self.trees.pop(ident, None)
        else:
            self.trees[ident] = self.record.tree
