"""Checks and migrations a record file goes through before the store uses it."""

from __future__ import annotations

import sqlite3

from btexec.server.store import schema
from btexec.server.store.errors import StoreError
from sqlite_utils import Database

SQLITE_HEADER = b"SQLite format 3\x00"


def check_header(path: str) -> None:
    """Refuse a file that is not SQLite before SQLite gets a chance to misreport it."""
    try:
        with open(path, "rb") as handle:
            header = handle.read(len(SQLITE_HEADER))
    except FileNotFoundError:
        return
    except OSError as error:
        raise StoreError(f"cannot read {path}: {error.strerror}") from None
    if header and header != SQLITE_HEADER:
        raise StoreError(
            f"{path} is not a btexec record (not an SQLite database: it starts with "
            f"{header[:8]!r}); move it away or pass another --db"
        )


def quick_check(db: Database, path: str) -> None:
    """SQLite's structural check (43 ms for a 155 MB record here): a damaged file is refused."""
    problems = [str(row[0]) for row in db.execute("PRAGMA quick_check(5)").fetchall()]
    if problems != ["ok"]:
        found = "; ".join(" ".join(problem.split()) for problem in problems)
        raise StoreError(
            f"{path} is damaged ({found}); restore it from a backup or pass another --db"
        )


def migrate(db: Database, version: int, path: str) -> None:
    while version < schema.VERSION:
        step = schema.MIGRATIONS.get(version)
        if step is None:
            raise StoreError(
                f"{path} is at record schema {version} and this btexec has no migration "
                f"from it; pass another --db"
            )
        with db.atomic():
            step(db)
            version += 1
            db.execute(f"PRAGMA user_version = {version}")


def explain(path: str, error: sqlite3.Error) -> str:
    name = getattr(error, "sqlite_errorname", "")
    if name in ("SQLITE_NOTADB", "SQLITE_CORRUPT"):
        return f"{path} is damaged or not a btexec record ({error}); pass another --db"
    if name.startswith("SQLITE_READONLY") or name.startswith("SQLITE_CANTOPEN"):
        return f"{path} cannot be written ({error}); pass a --db on a writable disk"
    if name == "SQLITE_FULL":
        return f"{path}: the disk is full ({error}); free some space or pass another --db"
    return f"cannot open the record {path}: {error}"
