"""The one place where the SQLite and PostgreSQL records' SQL differs (store/sql_dialect.py):
each shared statement, written once in PostgreSQL's spelling, comes out right for both, and
a store's scope (a fleet's cell) is in every WHERE it builds."""

from __future__ import annotations

import sqlite3

from btexec.server.store.sql_dialect import POSTGRES, SQLITE, Where


def test_sqlite_gets_question_marks_and_no_schema_postgres_the_statement_as_written() -> None:
    text = "UPDATE btexec.operations SET state = %s, failure = %b WHERE id = %s"
    assert SQLITE.sql(text) == "UPDATE operations SET state = ?, failure = ? WHERE id = ?"
    assert POSTGRES.sql(text) == text


def test_a_list_is_one_array_for_postgres_and_one_mark_per_value_for_sqlite() -> None:
    pg = Where(POSTGRES, {"cell": "a"}).among("state", [3, 4]).not_among("id", ["x"])
    assert pg.clause == " WHERE cell = %s AND state = ANY(%s) AND NOT (id = ANY(%s))"
    assert pg.parameters == ["a", [3, 4], ["x"]]
    lite = Where(SQLITE).among("state", [3, 4]).not_among("id", ["x", "y"])
    assert lite.clause == " WHERE state IN (%s, %s) AND id NOT IN (%s, %s)"
    assert lite.parameters == [3, 4, "x", "y"]


def test_nothing_to_spare_adds_no_condition_and_no_condition_adds_no_where() -> None:
    assert Where(SQLITE).not_among("id", []).clause == ""
    assert Where(POSTGRES, {"cell": "c"}).not_among("id", ()).clause == " WHERE cell = %s"


def test_the_sqlite_translation_runs_on_sqlite() -> None:
    """The translated text is SQL that SQLite accepts, and the marks line up with the
    parameters (a real in-memory database, not a string comparison only)."""
    conn = sqlite3.connect(":memory:")
    conn.execute("CREATE TABLE operations (id TEXT, state INTEGER, end_time REAL)")
    conn.executemany(
        "INSERT INTO operations VALUES (?, ?, ?)", [("a", 3, 1.0), ("b", 4, 2.0), ("c", 1, 3.0)]
    )
    where = Where(SQLITE).among("state", [3, 4]).not_among("id", ["b"]).add("end_time < %s", 5)
    query = SQLITE.sql(f"SELECT id FROM btexec.operations{where.clause} ORDER BY id LIMIT %s")
    assert conn.execute(query, [*where.parameters, SQLITE.unlimited]).fetchall() == [("a",)]
    conn.close()
