"""What differs between the SQL of the SQLite and the PostgreSQL records, in one place.

Both records keep the same tables and rows (schema.py, postgres_schema.py), so sql_store.py
writes each shared statement once, in PostgreSQL's spelling, and a Dialect turns it into the
other one. They differ in four ways only:

- Parameters: psycopg takes `%s`, and `%b` for bytes (sent binary rather than as hex text,
  half the size); sqlite3 takes `?` for both.
- Table names: PostgreSQL's are in the schema ``btexec`` (the database may hold other
  things); an SQLite file holds nothing else, so `btexec.` is dropped.
- A list parameter: PostgreSQL takes the list as one array (`column = ANY(%s)`: one statement
  text whatever the length); SQLite needs one `?` per value (`column IN (?, ?, ?)`).
- No LIMIT: -1 for SQLite, NULL for PostgreSQL.

And the scope, which `Where` starts with: a PostgreSQL record holds many cells, and a store
reads and writes only its own cell's rows (`cell = %s` in every WHERE, a `cell` column in
every INSERT); an SQLite file is one executive's, so its scope is empty.

The statements contain no string literals, so the translation (a plain replace of the marks
and the schema prefix) cannot touch a value: values are always parameters.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Dialect:
    """How one database spells the shared statements."""

    positional: bool  # `?` marks and unqualified table names (sqlite3), not psycopg's
    unlimited: int | None  # the LIMIT parameter that means "no limit"

    def sql(self, text: str) -> str:
        """`text`, written with psycopg's marks and `btexec.` tables, in this dialect."""
        if not self.positional:
            return text
        return text.replace("btexec.", "").replace("%s", "?").replace("%b", "?")


SQLITE = Dialect(positional=True, unlimited=-1)
POSTGRES = Dialect(positional=False, unlimited=None)


class Where:
    """A WHERE clause built one condition at a time (all must hold), its parameters kept in
    the order of their marks; it starts with the store's scope."""

    def __init__(self, dialect: Dialect, scope: Mapping[str, Any] | None = None) -> None:
        self.dialect = dialect
        self.conditions: list[str] = []
        self.parameters: list[Any] = []
        for column, value in (scope or {}).items():
            self.add(f"{column} = %s", value)

    def add(self, condition: str, *parameters: Any) -> Where:
        """`condition` (with a mark for each of `parameters`) must hold too."""
        self.conditions.append(condition)
        self.parameters += parameters
        return self

    def among(self, column: str, values: Iterable[Any]) -> Where:
        """`column` is one of `values` (none: nothing is)."""
        values = list(values)
        if not self.dialect.positional:
            return self.add(f"{column} = ANY(%s)", values)
        return self.add(f"{column} IN ({', '.join(['%s'] * len(values))})", *values)

    def not_among(self, column: str, values: Iterable[Any]) -> Where:
        """`column` is none of `values` (none: no condition)."""
        values = list(values)
        if not values:
            return self
        if not self.dialect.positional:
            return self.add(f"NOT ({column} = ANY(%s))", values)
        return self.add(f"{column} NOT IN ({', '.join(['%s'] * len(values))})", *values)

    @property
    def clause(self) -> str:
        """' WHERE …' to append to a statement ('' without conditions)."""
        return f" WHERE {' AND '.join(self.conditions)}" if self.conditions else ""
