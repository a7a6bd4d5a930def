"""The writer's connection to the PostgreSQL record, and what happens when it is lost.

Every write of the record runs here, on the store writer's one thread (writer.py), as one
transaction (or one statement in autocommit, atomic on its own) on one connection: the
connection that holds the cell's advisory lock, so no write can land without it.

Losing the connection (the server restarted, the network went away) is not an error of the
operation whose write was under way. The write is retried on a new connection, with backoff
(RETRY_FIRST doubling up to RETRY_MOST seconds), for up to `outage_limit` seconds. The
writer thread waits meanwhile and the executive keeps running its trees: their events wait
in the writer's queue and their logs, unseen by watchers (nothing is told before it is
committed, DESIGN §10), and go in, in order, once the record is back. That is the buffer, and
its bound is `outage_limit` (--db-outage-limit, default 30 s) of the executive's event rate,
itself capped by the event budgets (budget.py). Past the bound the write fails with a clear
reason, and so does every later write at once, except one reconnection attempt each backoff
period: the executive fails each operation with that reason (operations.py:
`_store_failed`), and once the record is back, new writes go in again.

A write whose commit was under way when the connection went may have committed or not;
the retry finds out: the batch caches are dropped on reconnection and re-read from the
record, and a batch the record already holds exactly is taken as written (`retrying`).
A reconnection takes the cell's lock again first (postgres_cells.relock).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import psycopg
from btexec.server.store.errors import StoreError
from psycopg.rows import dict_row

log = logging.getLogger("btexec.server.store.postgres")
R = TypeVar("R")
Conn = psycopg.Connection[tuple[Any, ...]]

OUTAGE_LIMIT = 30.0
"""Seconds the writer retries a write whose connection was lost before failing it."""
RETRY_FIRST = 0.05
RETRY_MOST = 2.0
CONNECT_TIMEOUT = 5
"""Seconds a connection attempt may take (libpq's connect_timeout, whole seconds)."""


KEEPALIVE = (10, 5, 3)
"""TCP keepalives (idle, interval seconds; probes), both ways: without them a cell whose host
died without closing its connection (power, network) would keep its advisory lock on the
server until the kernel's default timeout (about two hours), and no replacement executive
could take the cell; with them the server drops that session, and the lock, within ~25 s."""


def connect(url: str) -> Conn:
    """A connection in autocommit mode (transactions are explicit) with synchronous commit
    on whatever the server's default: a commit returns once it is on the server's disk."""
    idle, interval, count = KEEPALIVE
    return psycopg.connect(
        url,
        autocommit=True,
        connect_timeout=CONNECT_TIMEOUT,
        options=(
            f"-c synchronous_commit=on -c tcp_keepalives_idle={idle} "
            f"-c tcp_keepalives_interval={interval} -c tcp_keepalives_count={count}"
        ),
        keepalives=1,
        keepalives_idle=idle,
        keepalives_interval=interval,
        keepalives_count=count,
        application_name="btexec",
    )


def one_line(error: BaseException) -> str:
    """libpq's message (which spans lines) on one line, for a StoreError or the log."""
    return " ".join(str(error).split())


def read_rows(conn: Conn, query: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
    """The rows of one query as dicts (a reader's connection, autocommit)."""
    with conn.cursor(row_factory=dict_row) as cursor:
        return list(cursor.execute(query.encode(), parameters))


def lost(conn: Conn, error: psycopg.Error) -> bool:
    """Whether `error` means the connection is gone (a new one may succeed)."""
    return isinstance(error, psycopg.OperationalError) and (conn.broken or conn.closed)


def read_error(what: str, where: str, error: psycopg.Error) -> StoreError:
    """A read that failed, naming what was read and from which record."""
    reason = one_line(error) if isinstance(error, psycopg.OperationalError) else str(error)
    return StoreError(f"cannot read {what} from {where}: {reason}")


class Link:
    """The writer connection: `run` one transaction, riding out a lost connection."""

    def __init__(
        self,
        url: str,
        where: str,
        outage_limit: float,
        on_connect: Callable[[Conn], None],
        on_reconnect: Callable[[Conn], None],
    ) -> None:
        self.url = url
        self.where = where
        self.outage_limit = outage_limit
        self._on_reconnect = on_reconnect
        self.conn: Conn | None = None
        self.down_since: float | None = None
        self.last_error = ""
        self.retrying = False  # the current write is being retried after a lost connection
        self.fenced = ""  # set when the cell was taken meanwhile: nothing is written again
        self.reconnections = 0
        self._backoff = RETRY_FIRST
        self._next_try = 0.0
        conn = connect(url)
        try:
            on_connect(conn)
        except BaseException:
            conn.close()
            raise
        self.conn = conn

    def run(self, what: str, work: Callable[[Conn], R], transaction: bool = True) -> R:
        """`work` in one transaction; StoreError naming `what` and the record if it fails.

        With `transaction` False, `work` runs in autocommit: for a write that is a single
        statement (atomic on its own), which then costs one round trip instead of three
        (BEGIN, the statement, COMMIT): a small commit took ~3.8 ms here under load with
        them and ~3.0 ms without (265 -> 329 commits/s, bench/fleet.py small commits, on
        this 2-core machine at load average 12)."""
        self.retrying = False
        while True:
            if self.fenced:
                raise StoreError(f"cannot record {what}: {self.fenced}")
            conn = self.conn
            try:
                if conn is None:
                    conn = self._reconnect(what)
                if transaction:
                    with conn.transaction():
                        result = work(conn)
                else:
                    result = work(conn)
            except psycopg.OperationalError as error:
                if conn is not None and not conn.broken and not conn.closed:
                    raise StoreError(f"cannot record {what} in {self.where}: {error}") from None
                self._lost(error)
                time.sleep(self._wait(what))
                self.retrying = True
                continue
            except psycopg.Error as error:
                raise StoreError(f"cannot record {what} in {self.where}: {error}") from None
            if self.down_since is not None:
                log.warning(
                    "the record %s is reachable again after %.1f s",
                    self.where,
                    time.monotonic() - self.down_since,
                )
            self.down_since = None
            self._backoff = RETRY_FIRST
            return result

    def _lost(self, error: Exception) -> None:
        message = one_line(error) or type(error).__name__
        if self.down_since is None:
            self.down_since = time.monotonic()
            log.error("lost the connection to the record %s: %s; retrying", self.where, message)
        self.last_error = message
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def _wait(self, what: str) -> float:
        """Seconds to wait before the next attempt, or StoreError once past the bound."""
        assert self.down_since is not None
        now = time.monotonic()
        down = now - self.down_since
        wait = self._backoff
        self._backoff = min(self._backoff * 2, RETRY_MOST)
        self._next_try = now + wait
        if down + wait > self.outage_limit:
            raise StoreError(self._unreachable(what, down))
        return wait

    def _unreachable(self, what: str, down: float) -> str:
        return (
            f"cannot record {what}: the record {self.where} has been unreachable for "
            f"{down:.0f} s, more than --db-outage-limit {self.outage_limit:g} s "
            f"({self.last_error})"
        )

    def _reconnect(self, what: str) -> Conn:
        """A new connection holding the cell's lock; raises OperationalError while the
        server is away, StoreError (without trying) past the bound until the next try."""
        now = time.monotonic()
        down = now - self.down_since if self.down_since is not None else 0.0
        if down > self.outage_limit and now < self._next_try:
            raise StoreError(self._unreachable(what, down))
        conn = connect(self.url)
        try:
            self._on_reconnect(conn)
        except StoreError as error:
            conn.close()
            self.fenced = str(error)
            raise
        except BaseException:
            conn.close()
            raise
        self.reconnections += 1
        self.conn = conn
        return conn

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
