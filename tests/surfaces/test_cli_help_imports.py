"""`btexec --help` loads every command's `register` (entry points), not what the commands
run: dev-certs' CA (cryptography) is imported only when `btexec dev-certs` runs, so it is
not paid by every invocation of the CLI."""

from __future__ import annotations

import subprocess
import sys

_PROBE = """
import sys
from btexec.client.cli.main import main
try:
    main(["--help"])
except SystemExit:
    pass
print("IMPORTED:", *sorted(name for name in sys.modules if name.split(".")[0] == "cryptography"
                      or name == "btexec.server.security.dev_ca"))
"""


def test_help_does_not_import_the_dev_ca() -> None:
    done = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, check=True, timeout=120
    )
    help_text, _, imported = done.stdout.rpartition("IMPORTED:")
    assert "dev-certs" in help_text  # the command is registered, so its module was loaded
    assert not imported.split(), f"imported by btexec --help: {imported.strip()}"
