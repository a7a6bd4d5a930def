"""`btexec web`'s bad start-ups are one line and exit 2, never a traceback (commands/web.py,
_until_stopped): a port another process holds, and credentials that cannot be read."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path

from tests.support.processes import BTEXEC


def _web(*flags: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [BTEXEC, "web", *flags], capture_output=True, text=True, timeout=60, check=False
    )


def test_a_port_in_use_is_one_line_naming_it() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = _web("--listen", f"127.0.0.1:{port}", "--executive", "127.0.0.1:1")
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"btexec web: cannot listen on 127.0.0.1:{port}: ")
    assert done.stderr.count("\n") == 1 and "listening" not in done.stdout


def test_unreadable_credentials_are_one_line_naming_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "no-ca.pem"
    done = _web("--listen", "127.0.0.1:0", "--ca-cert", str(missing))
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("btexec web: ") and str(missing) in done.stderr
    assert done.stderr.count("\n") == 1 and "listening" not in done.stdout
