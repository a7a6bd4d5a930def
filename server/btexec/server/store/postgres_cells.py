"""One executive per cell: a session advisory lock on the cell's number, held while open.

The lock is PostgreSQL's own (pg_try_advisory_lock on the writer connection): the server
drops it when that session ends however it ends, so a killed executive (SIGKILL included)
never leaves a stale lock, and a second executive for the same cell is refused instead of
interleaving writes with the first. It is keyed on (LOCK_CLASS, cells.lock_key), a number
the record gives each cell once (no hash of the name, so two cells never collide).

A lost connection loses the lock with it: the writer takes it again on the new connection
before any write (postgres.py), and if another executive took the cell meanwhile, this one
stops writing (it would otherwise write over what the other recovered).
"""

from __future__ import annotations

import os
import re
import socket
import time

import psycopg

LOCK_CLASS = 0x62746578  # "btex"; the migration lock is (LOCK_CLASS, 0), cells start at 1
CELL_NAME = re.compile(r"[a-z0-9]([a-z0-9._-]{0,61}[a-z0-9])?")


class CellInUse(Exception):
    """Another executive holds the cell's lock; the message says which and what to do."""


def check_name(cell: str) -> str:
    """A cell name as the record keeps it, or ValueError naming --cell and the rule."""
    if not CELL_NAME.fullmatch(cell):
        raise ValueError(
            f"--cell {cell!r}: a cell name is 1-63 lowercase letters, digits, '-', '_' or '.', "
            "starting and ending with a letter or digit (e.g. cell-1)"
        )
    return cell


def register(conn: psycopg.Connection[tuple[object, ...]], cell: str) -> int:
    """The cell's lock key, creating its row the first time (caller's transaction)."""
    conn.execute(
        "INSERT INTO btexec.cells (name, created) VALUES (%s, %s) ON CONFLICT (name) DO NOTHING",
        [cell, time.time()],
    )
    row = conn.execute("SELECT lock_key FROM btexec.cells WHERE name = %s", [cell]).fetchone()
    assert row is not None
    return int(str(row[0]))


def lock(conn: psycopg.Connection[tuple[object, ...]], cell: str, key: int, where: str) -> None:
    """Take the cell's session lock (autocommit connection) and say who we are, or raise
    CellInUse naming the holder."""
    row = conn.execute("SELECT pg_try_advisory_lock(%s, %s)", [LOCK_CLASS, key]).fetchone()
    if row is None or not row[0]:
        raise CellInUse(holder(conn, cell, key, where))
    conn.execute(
        "UPDATE btexec.cells SET started = %s, host = %s, pid = %s WHERE name = %s",
        [time.time(), socket.gethostname(), os.getpid(), cell],
    )


def relock(conn: psycopg.Connection[tuple[object, ...]], cell: str, key: int, where: str) -> None:
    """After a reconnection: the same lock again, or CellInUse (someone took the cell)."""
    row = conn.execute("SELECT pg_try_advisory_lock(%s, %s)", [LOCK_CLASS, key]).fetchone()
    if row is None or not row[0]:
        raise CellInUse(
            f"{holder(conn, cell, key, where)} (it took the cell while this executive's "
            "connection to the record was lost; this executive records nothing more)"
        )


def holder(conn: psycopg.Connection[tuple[object, ...]], cell: str, key: int, where: str) -> str:
    row = conn.execute(
        "SELECT c.pid, c.host, l.pid FROM btexec.cells c LEFT JOIN pg_locks l ON "
        "l.locktype = 'advisory' AND l.classid::bigint = %s AND l.objid::bigint = %s "
        "AND l.objsubid = 2 AND l.granted WHERE c.name = %s",
        [LOCK_CLASS, key, cell],
    ).fetchone()
    pid, host, backend = row if row is not None else (0, "", None)
    return (
        f"cell {cell} of the record {where} is in use by another executive (pid {pid} on "
        f"{host or 'an unknown host'}, advisory lock {LOCK_CLASS},{key} held by server "
        f"process {backend}); stop it or pass another --cell"
    )


def announce(conn: psycopg.Connection[tuple[object, ...]], cell: str, address: str) -> None:
    """Where the cell's executive listens (the fleet view opens operations there)."""
    conn.execute("UPDATE btexec.cells SET address = %s WHERE name = %s", [address, cell])
