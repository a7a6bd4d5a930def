"""One bash session fed a walk-through's commands in order, as a reader types them.

Variables, `export`s, `cd` and background jobs carry from one command to the next, as in
the reader's shell, so a document is checked as it is read, not command by command in
shells of their own. Each command is written to a file and `source`d with standard input
from /dev/null (a command that reads standard input cannot swallow the next ones); a
marker line after it carries its exit status. The shell leads a process group of its own:
`close()` ends it and whatever it left running, even when a command failed half-way.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import threading
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import IO

COMMAND_TIMEOUT = 120.0  # seconds for one command: a bound on a hang, not a timing check


class ShellSession:
    def __init__(self, cwd: Path, env: Mapping[str, str], scratch: Path) -> None:
        self._scratch = scratch
        self._count = 0
        self.process = subprocess.Popen(
            ["bash", "--noprofile", "--norc"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=cwd,
            env=dict(env),
            start_new_session=True,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        assert self.process.stdout is not None
        threading.Thread(target=self._pump, args=(self.process.stdout,), daemon=True).start()

    def _pump(self, stream: IO[str]) -> None:
        for line in iter(stream.readline, ""):
            self._lines.put(line)
        self._lines.put(None)

    def run(self, text: str) -> tuple[int, str]:
        """Run one command in the session; its exit status and output (stderr included)."""
        self._count += 1
        script = self._scratch / f"command-{self._count}.sh"
        script.write_text(text + "\n")
        marker = f"__command_done_{uuid.uuid4().hex}__"
        assert self.process.stdin is not None
        self.process.stdin.write(f"source {script} < /dev/null\nprintf '\\n{marker} %d\\n' $?\n")
        self.process.stdin.flush()
        output: list[str] = []
        while True:
            try:
                line = self._lines.get(timeout=COMMAND_TIMEOUT)
            except queue.Empty:
                raise AssertionError(
                    f"no end after {COMMAND_TIMEOUT} s of {text!r}; output:\n{''.join(output)}"
                ) from None
            if line is None:
                raise AssertionError(f"the shell ended during {text!r}:\n{''.join(output)}")
            if line.startswith(marker):
                text_out = "".join(output)
                # The marker's own leading newline; the command's last line may lack one.
                return int(line.split()[1]), text_out.removesuffix("\n")
            output.append(line)

    def close(self) -> None:
        """End the shell and everything it started (one process group)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()
