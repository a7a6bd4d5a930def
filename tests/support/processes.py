"""Start real server processes on free ports for tests, and always stop them.

Every btexec server prints one line containing "listening on HOST:PORT" once
it is ready; `started` waits for that line and yields the address.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PYTHON = str(REPO / ".venv" / "bin" / "python") if (REPO / ".venv").exists() else sys.executable
BTEXEC = str(REPO / ".venv" / "bin" / "btexec")


@dataclass
class ServerProcess:
    """A running server: its address, process and everything it printed."""

    address: str
    process: subprocess.Popen[str]
    output: list[str] = field(default_factory=list)

    @property
    def port(self) -> int:
        return int(self.address.rsplit(":", 1)[1])

    def stop(self, timeout: float = 10.0) -> int:
        return stop_process(self.process, timeout)


def stop_process(process: subprocess.Popen[str], timeout: float = 10.0) -> int:
    """SIGTERM, then SIGKILL after the timeout; returns the exit code."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
    return process.returncode


def _pump(stream: object, lines: queue.Queue[str | None], sink: list[str]) -> None:
    for line in iter(stream.readline, ""):  # type: ignore[attr-defined]
        sink.append(line)
        lines.put(line)
    lines.put(None)


def start_server(
    argv: Sequence[str], ready_timeout: float = 30.0, env: dict[str, str] | None = None
) -> ServerProcess:
    """Start argv, wait for its "listening on" line, return the running server."""
    full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    process = subprocess.Popen(
        list(argv),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=full_env,
        cwd=REPO,
        start_new_session=True,
    )
    lines: queue.Queue[str | None] = queue.Queue()
    output: list[str] = []
    threading.Thread(target=_pump, args=(process.stdout, lines, output), daemon=True).start()
    deadline = time.monotonic() + ready_timeout
    while True:
        remaining = deadline - time.monotonic()
        try:
            line = lines.get(timeout=max(remaining, 0.01))
        except queue.Empty:
            line = ""
        if line is None or remaining <= 0:
            stop_process(process)
            raise RuntimeError(f"{argv} did not become ready:\n{''.join(output)}")
        if "listening on " in line:
            address = line.strip().rsplit(" ", 1)[1]
            return ServerProcess(address, process, output)


@contextlib.contextmanager
def started(argv: Sequence[str], **kwargs: object) -> Iterator[ServerProcess]:
    """Context manager around start_server that always stops the process."""
    server = start_server(argv, **kwargs)  # type: ignore[arg-type]
    try:
        yield server
    finally:
        server.stop()


def skill_server_argv(script: str = "basic.py", *extra: str) -> list[str]:
    return [PYTHON, str(REPO / "examples" / "skills" / script), "--listen", "127.0.0.1:0", *extra]


def executive_argv(*skill_servers: str, extra: Sequence[str] = ()) -> list[str]:
    argv = [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", ":memory:"]
    for address in skill_servers:
        argv += ["--skill-server", address]
    return [*argv, *extra]
