"""Helpers for the fleet tests: an executive for a cell, and the record read directly."""

from __future__ import annotations

import time

import psycopg

from tests.support.processes import BTEXEC


def cell_argv(url: str, cell: str, skills: str, *extra: str) -> list[str]:
    return [
        BTEXEC,
        "serve",
        "--listen",
        "127.0.0.1:0",
        "--no-world",
        "--db",
        url,
        "--cell",
        cell,
        "--skill-server",
        skills,
        *extra,
    ]


def rows(url: str, sql: str, *parameters: object) -> list[tuple[object, ...]]:
    with psycopg.connect(url, autocommit=True) as conn:
        return list(conn.execute(sql.encode(), list(parameters)))


def wait_until_unlocked(url: str, cell: str, deadline_s: float = 30.0) -> None:
    """Until no session holds `cell`'s lock (PostgreSQL drops it once it sees the killed
    executive's connection closed: an event we poll for, bounded)."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        held = rows(
            url,
            "SELECT count(*) FROM pg_locks l JOIN btexec.cells c ON l.objid::bigint = c.lock_key "
            "WHERE l.locktype = 'advisory' AND l.objsubid = 2 AND c.name = %s",
            cell,
        )
        if held[0][0] == 0:
            return
        time.sleep(0.05)
    raise AssertionError(f"cell {cell}'s lock is still held after {deadline_s} s")
