"""Run a `btexec` command line inside the test process, as `.venv/bin/btexec` would run it.

A `btexec` subprocess costs about a second of CPU before it does anything (the interpreter,
grpc, protobuf, rich and the subcommands' imports); the surface tests ran it hundreds of
times. Where the process itself is not what a test checks (a terminal, a signal, stdin, an
install without the server), the same entry point, `btexec.client.cli.main.main`, runs here
with the environment the subprocess would get, stdout and stderr captured (so not a
terminal, as with a pipe), and SystemExit turned into the exit status. Each surface keeps at
least one real subprocess test (tests/surfaces/test_cli.py, tests/debugging/test_cli.py,
tests/trees/test_pick_cell.py, tests/resources/test_cli.py).
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from unittest import mock

from btexec.client.cli.main import main

from tests.support.processes import BTEXEC, REPO


@contextlib.contextmanager
def _cwd(path: Path) -> Iterator[None]:
    before = Path.cwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(before)


def run_cli(
    argv: Sequence[str], env: Mapping[str, str] | None = None, cwd: Path = REPO
) -> subprocess.CompletedProcess[str]:
    """`btexec ARGV` in-process: the environment is exactly `env` (os.environ if None) for
    the call, the working directory `cwd`; returns what subprocess.run would have."""
    stdout, stderr = io.StringIO(), io.StringIO()
    environment = dict(os.environ if env is None else env)
    with (
        mock.patch.dict(os.environ, environment, clear=True),
        _cwd(cwd),
        contextlib.redirect_stdout(stdout),
        contextlib.redirect_stderr(stderr),
    ):
        try:
            status = main(list(argv))
        except SystemExit as exit_:
            code = exit_.code
            if code is None:
                status = 0
            elif isinstance(code, int):
                status = code
            else:  # sys.exit("message"): printed on stderr, status 1, as the interpreter does
                print(code, file=stderr)
                status = 1
    return subprocess.CompletedProcess(
        [BTEXEC, *argv], status, stdout.getvalue(), stderr.getvalue()
    )
