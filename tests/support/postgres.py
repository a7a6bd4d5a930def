"""A real PostgreSQL server for the tests: Debian's `postgresql` binaries, a throwaway cluster.

`initdb` makes a cluster in a fresh temporary folder, `pg_ctl` starts it on a free loopback
port (TCP only, trust authentication for the one user `btexec`, no Unix socket outside the
folder), and it is always stopped and the folder removed. PostgreSQL refuses to run as root:
as root (CI) the cluster is owned by and run as the `postgres` user (or `nobody`).

Without the binaries the PostgreSQL tests are skipped with how to install them, unless
BTEXEC_REQUIRE_POSTGRES=1 (CI), where a skip would hide a broken store and is a failure.

Fixtures (import them into a conftest.py): `postgres_server`, one cluster for the session;
`postgres_url`, a fresh database on it for one test (so tests never see each other's rows).
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

INSTALL_HINT = "install them with `apt-get install -y postgresql` (Debian)"
USER = "btexec"
SKIPPED: list[str] = []


def binaries() -> Path | None:
    """The folder holding initdb, pg_ctl and postgres: $BTEXEC_PG_BIN, the newest Debian
    /usr/lib/postgresql/N/bin, or wherever initdb is on PATH."""
    configured = os.environ.get("BTEXEC_PG_BIN")
    if configured:
        return Path(configured) if (Path(configured) / "initdb").exists() else None
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"),
        key=lambda p: (
            int(Path(p).parent.parent.name) if Path(p).parent.parent.name.isdigit() else 0
        ),
    )
    if found:
        return Path(found[-1]).parent
    on_path = shutil.which("initdb")
    return Path(on_path).parent if on_path else None


def require_postgres() -> Path:
    """The binaries' folder; skip (or, with BTEXEC_REQUIRE_POSTGRES=1, fail) without them."""
    folder = binaries()
    if folder is not None:
        return folder
    reason = (
        "PostgreSQL tests skipped: no PostgreSQL server binaries (initdb, pg_ctl) under "
        f"/usr/lib/postgresql or on PATH; {INSTALL_HINT}"
    )
    if os.environ.get("BTEXEC_REQUIRE_POSTGRES") == "1":
        pytest.fail(f"{reason} (BTEXEC_REQUIRE_POSTGRES=1 makes this a failure)")
    SKIPPED.append(reason)
    pytest.skip(reason)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _run_as() -> tuple[list[str], int, int]:
    """The command prefix, uid and gid the cluster runs with (not root: PostgreSQL refuses)."""
    if os.geteuid() != 0:
        return [], os.getuid(), os.getgid()
    for name in ("postgres", "nobody"):
        with contextlib.suppress(KeyError):
            entry = pwd.getpwnam(name)
            return ["runuser", "-u", name, "--"], entry.pw_uid, entry.pw_gid
    raise RuntimeError("running as root and there is no postgres or nobody user to run as")


class PostgresServer:
    """One cluster in its own folder; `start`, `stop` (any pg_ctl mode) and `start` again."""

    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.prefix, uid, gid = _run_as()
        self.root = Path(tempfile.mkdtemp(prefix="btexec-pg-"))
        os.chown(self.root, uid, gid)
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self.port = 0
        self._run(
            "initdb",
            "--pgdata",
            str(self.data),
            "--username",
            USER,
            "--auth",
            "trust",
            "--encoding",
            "UTF8",
            "--no-sync",  # a test cluster need not survive a power loss of its creation
        )

    def _run(self, tool: str, *args: str) -> subprocess.CompletedProcess[str]:
        argv: Sequence[str] = [*self.prefix, str(self.bindir / tool), *args]
        done = subprocess.run(argv, capture_output=True, text=True, cwd=self.root, timeout=120)
        if done.returncode != 0:
            raise RuntimeError(f"{tool} failed ({done.returncode}): {done.stdout}{done.stderr}")
        return done

    @property
    def running(self) -> bool:
        return (self.data / "postmaster.pid").exists()

    def start(self) -> None:
        """Start on the port it had, or on a free one the first time (retried if taken)."""
        for _attempt in range(5):
            port = self.port or free_port()
            options = (
                f"-c listen_addresses=127.0.0.1 -c port={port} "
                f"-c unix_socket_directories='{self.data}' -c max_connections=100"
            )
            try:
                self._run("pg_ctl", "start", "--wait", "-D", str(self.data), "-l", str(self.log),
                          "-o", options)  # fmt: skip
            except RuntimeError:
                if self.port:  # a restart on the same port: say why it failed
                    raise RuntimeError(self.log.read_text()) from None
                continue
            self.port = port
            return
        raise RuntimeError(f"PostgreSQL did not start:\n{self.log.read_text()}")

    def stop(self, mode: str = "fast") -> None:
        """pg_ctl stop: `fast` (clients disconnected, clean) or `immediate` (like a crash)."""
        if self.running:
            self._run("pg_ctl", "stop", "--wait", "-D", str(self.data), "-m", mode)

    def url(self, database: str = "postgres") -> str:
        return f"postgresql://{USER}@127.0.0.1:{self.port}/{database}"

    def create_database(self) -> str:
        """A fresh database; its URL."""
        import psycopg

        name = f"t_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def remove(self) -> None:
        try:
            self.stop("immediate")
        finally:
            shutil.rmtree(self.root, ignore_errors=True)


@contextlib.contextmanager
def postgres_cluster() -> Iterator[PostgresServer]:
    """A started cluster, always stopped and removed."""
    server = PostgresServer(require_postgres())
    try:
        server.start()
        yield server
    finally:
        server.remove()


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    with postgres_cluster() as server:
        yield server


@pytest.fixture
def postgres_url(postgres_server: PostgresServer) -> str:
    return postgres_server.create_database()
