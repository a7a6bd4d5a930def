"""A group's writes to the SQLite record as one statement.

Why one: each statement the writer thread runs lets go of the GIL while SQLite works and
must then win it back from the busy event loop, which can take up to the interpreter's
switch interval (5 ms). Under the 30 x 1 load (bench/load.py) the writer held the GIL for
~2.5% of the time and waited for it for ~90%: its groups took ~5x their CPU time, at about
ten statements a group, and events waited for the writer. Here a group's batches,
operation rows, final trees and blackboards are the rows of one INSERT into a temporary
view whose INSTEAD OF triggers make each write; SQLite runs the whole statement in one
step, and in autocommit mode one statement is one transaction: all or nothing. Even the
check that a new operation's first batch follows what the record holds is the statement's.

Each view row is (kind, c1 .. cN); the triggers say what each kind writes. An UPDATE of an
operation row whose row is missing, or a first batch that does not follow the record, aborts
the statement (REFUSED): the store then writes the group the long way, whose checks say what
is wrong, and which writes a missing row whole (sqlite.py).

The view and its triggers are TEMP objects of the writer's connection only (`install`):
nothing of them is in the file, so the record's layout (schema.py) is unchanged.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from btexec.server.store.base import BlackboardSave
from btexec.server.store.sql_rows import BATCH_COLUMNS, COLUMNS

BATCH, WHOLE_ROW, ROW_UPDATE, TREE, BOARD_CLEAR, BOARD_VALUE, FIRST_BATCH = range(1, 8)
"""The kinds of view rows: an event batch; an operation row with its tree (INSERT OR
REPLACE); one without it (UPDATE); a final tree; a blackboard's removal; one of its values;
the batch of an operation whose last recorded event the store does not know yet, which must
come right after it (the statement checks, instead of a query of its own before it)."""

ROW_COLUMNS = ("id", *COLUMNS, "tree")
"""An operation row's columns as WHOLE_ROW and ROW_UPDATE rows give them (ROW_UPDATE
without the tree)."""
WIDTH = len(ROW_COLUMNS)
"""Columns of a view row besides its kind: the widest kind's."""
BOARD_COLUMNS = ("operation_id", "key", "execution", "type_url", "value")
REFUSED = "btexec group: "
"""How the statement's own checks begin their errors: the store then writes the group the
long way, whose checks say what is wrong (or, for a missing row, write it whole)."""
MISSING_ROW = REFUSED + "no operation row to update"
NOT_NEXT = REFUSED + "a batch that does not follow the recorded events"
MAX_VARIABLES = 32766
"""SQLite's limit on the parameters of one statement (SQLITE_MAX_VARIABLE_NUMBER)."""

_CELLS = [f"c{i + 1}" for i in range(WIDTH)]


def _new(columns: Sequence[str]) -> str:
    return ", ".join(f"NEW.{cell}" for cell in _CELLS[: len(columns)])


def _trigger(name: str, kind: int, body: str) -> str:
    return (
        f"CREATE TEMP TRIGGER IF NOT EXISTS {name} INSTEAD OF INSERT ON group_writes "
        f"WHEN NEW.kind = {kind} BEGIN {body}; END"
    )


_UPDATE_SETS = ", ".join(
    f"{name} = NEW.{cell}" for name, cell in zip(COLUMNS, _CELLS[1 : len(COLUMNS) + 1], strict=True)
)
INSTALL = [
    f"CREATE TEMP VIEW IF NOT EXISTS group_writes (kind, {', '.join(_CELLS)}) AS "
    f"SELECT {', '.join(['NULL'] * (WIDTH + 1))} WHERE 0",
    _trigger(
        "group_batch",
        BATCH,
        f"INSERT INTO event_batches ({', '.join(BATCH_COLUMNS)}) VALUES ({_new(BATCH_COLUMNS)})",
    ),
    _trigger(
        "group_first_batch",
        FIRST_BATCH,
        f"SELECT RAISE(ABORT, '{NOT_NEXT}') WHERE NEW.c2 != 1 + coalesce("
        "(SELECT max(last_sequence) FROM main.event_batches WHERE operation_id = NEW.c1), 0); "
        f"INSERT INTO event_batches ({', '.join(BATCH_COLUMNS)}) VALUES ({_new(BATCH_COLUMNS)})",
    ),
    _trigger(
        "group_whole_row",
        WHOLE_ROW,
        f"INSERT OR REPLACE INTO operations ({', '.join(ROW_COLUMNS)}) "
        f"VALUES ({_new(ROW_COLUMNS)})",
    ),
    _trigger(
        "group_row_update",
        ROW_UPDATE,
        f"SELECT RAISE(ABORT, '{MISSING_ROW}') WHERE NOT EXISTS "
        "(SELECT 1 FROM main.operations WHERE id = NEW.c1); "
        f"UPDATE operations SET {_UPDATE_SETS} WHERE id = NEW.c1",
    ),
    _trigger("group_tree", TREE, "UPDATE operations SET tree = NEW.c2 WHERE id = NEW.c1"),
    _trigger(
        "group_board_clear", BOARD_CLEAR, "DELETE FROM blackboards WHERE operation_id = NEW.c1"
    ),
    _trigger(
        "group_board_value",
        BOARD_VALUE,
        f"INSERT INTO blackboards ({', '.join(BOARD_COLUMNS)}) VALUES ({_new(BOARD_COLUMNS)})",
    ),
]


def install(conn: sqlite3.Connection) -> None:
    """The view and its triggers, on this connection (TEMP: nothing goes in the file)."""
    for statement in INSTALL:
        conn.execute(statement)


class GroupWrites:
    """The view rows of one group, in the order they are to be written."""

    def __init__(self) -> None:
        self.rows: list[tuple[Any, ...]] = []

    def add(self, kind: int, values: Sequence[Any]) -> None:
        self.rows.append((kind, *values, *([None] * (WIDTH - len(values)))))

    def add_row(self, update: bool, row: Mapping[str, Any]) -> None:
        """An operation row: an UPDATE without its tree, or the whole row."""
        self.add(
            ROW_UPDATE if update else WHOLE_ROW, [row[name] for name in ROW_COLUMNS if name in row]
        )

    def add_blackboards(self, saves: Sequence[BlackboardSave]) -> None:
        """Each operation's kept blackboard replaced by its last save's values."""
        for ident, save in {save.operation_id: save for save in saves}.items():
            self.add(BOARD_CLEAR, (ident,))
            for key, value in save.values.items():
                self.add(BOARD_VALUE, (ident, key, save.execution, value.type_url, value.value))

    @property
    def one_statement(self) -> bool:
        """Whether the rows fit one statement's parameters (else the long way writes them)."""
        return len(self.rows) <= MAX_VARIABLES // (WIDTH + 1)

    def execute(self, conn: sqlite3.Connection) -> None:
        """Every row in one INSERT: in autocommit mode, one transaction on its own. Only
        when they fit one statement (`one_statement`)."""
        if not self.rows:
            return
        marks = f"({', '.join('?' * (WIDTH + 1))})"
        conn.execute(
            f"INSERT INTO temp.group_writes VALUES {', '.join([marks] * len(self.rows))}",
            [value for row in self.rows for value in row],
        )


def chunks(rows: Sequence[Sequence[Any]]) -> Iterator[Sequence[Sequence[Any]]]:
    """`rows` in runs whose values fit one statement's parameters (MAX_VARIABLES)."""
    per_statement = max(1, MAX_VARIABLES // len(rows[0])) if rows else 1
    for start in range(0, len(rows), per_statement):
        yield rows[start : start + per_statement]
