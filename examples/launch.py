"""Start btexec processes for the example scripts, with the helper the tests use.

`tests/support/processes.py` starts a server on port 0, waits (with a timeout) for its
"listening on HOST:PORT" line and always stops it; these wrappers only add the
"started"/"stopped" lines a demo prints and the executive's in-memory record.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.support.processes import (
    executive_argv,
    skill_server_argv,
    started,
)


@contextlib.contextmanager
def _announced(argv: Sequence[str], label: str) -> Iterator[str]:
    with started(argv, ready_timeout=60.0) as server:
        print(f"started {label} on {server.address}", flush=True)
        try:
            yield server.address
        finally:
            print(f"stopped {label}", flush=True)


def executive(
    *skill_servers: str, extra: Sequence[str] = ()
) -> contextlib.AbstractContextManager[str]:
    return _announced(executive_argv(*skill_servers, extra=extra), "executive")


def skill_server(script: str, *extra: str) -> contextlib.AbstractContextManager[str]:
    return _announced(skill_server_argv(script, *extra), f"skill server {script}")
