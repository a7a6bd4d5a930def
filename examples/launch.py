"""Start btexec processes for example scripts: port 0, wait for "listening on", always stop."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@contextlib.contextmanager
def process(argv: Sequence[str], label: str, timeout: float = 60.0) -> Iterator[str]:
    """Run argv until the block ends; yields the address it printed."""
    child = subprocess.Popen(
        list(argv),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=REPO,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert child.stdout is not None
    address = ""
    deadline = time.monotonic() + timeout
    try:
        for line in child.stdout:
            if "listening on " in line:
                address = line.strip().rsplit(" ", 1)[1]
                break
            if time.monotonic() > deadline:
                break
        if not address:
            raise RuntimeError(f"{label} did not start: {' '.join(argv)}")
        print(f"started {label} on {address}", flush=True)
        threading.Thread(target=lambda: [None for _ in child.stdout], daemon=True).start()  # type: ignore[union-attr]
        yield address
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
            try:
                child.wait(10)
            except subprocess.TimeoutExpired:
                child.kill()
        print(f"stopped {label}", flush=True)


def executive(
    *skill_servers: str, extra: Sequence[str] = ()
) -> contextlib.AbstractContextManager[str]:
    argv = [str(BIN / "btexec"), "serve", "--listen", "127.0.0.1:0", "--db", ":memory:"]
    for address in skill_servers:
        argv += ["--skill-server", address]
    return process([*argv, *extra], "executive")


def skill_server(script: str, *extra: str) -> contextlib.AbstractContextManager[str]:
    argv = [
        sys.executable,
        str(REPO / "examples" / "skills" / script),
        "--listen",
        "127.0.0.1:0",
        *extra,
    ]
    return process(argv, f"skill server {script}")
