"""Debian's chromium driven by Playwright for Python, and the web process beside real servers.

Playwright's own browser download is never used: the tests launch /usr/bin/chromium. Without it
the browser tests are skipped with how to install it, unless BTEXEC_REQUIRE_BROWSER=1 (CI),
where a skip would hide a broken frontend and is a failure instead.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.processes import BTEXEC, ServerProcess, started

CHROMIUM = os.environ.get("BTEXEC_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
INSTALL_HINT = "install it with `apt-get install -y chromium` (Debian)"
SKIPPED: list[str] = []
# Figures the browser tests measured, shown at the end of `make test` (never asserted: benches).
FIGURES: list[str] = []


def report(line: str) -> None:
    FIGURES.append(line)
    print(f"\n{line}", file=sys.stderr)


def require_chromium() -> None:
    """Skip (or, with BTEXEC_REQUIRE_BROWSER=1, fail) when no chromium is installed."""
    found = Path(CHROMIUM).exists()
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        found = False
    if found:
        return
    reason = f"browser tests skipped: no chromium at {CHROMIUM}; {INSTALL_HINT}"
    if os.environ.get("BTEXEC_REQUIRE_BROWSER") == "1":
        pytest.fail(f"{reason} (BTEXEC_REQUIRE_BROWSER=1 makes this a failure)")
    SKIPPED.append(reason)
    pytest.skip(reason)


@contextlib.contextmanager
def web_process(executive: str, listen: str = "127.0.0.1:0") -> Iterator[ServerProcess]:
    """`btexec web` in front of `executive`; its address is the page's base URL."""
    with started([BTEXEC, "web", "--listen", listen, "--executive", executive]) as server:
        yield server


class PageErrors:
    """Console errors and uncaught exceptions of one page: every test asserts there are none."""

    def __init__(self, page: Any) -> None:
        self.messages: list[str] = []
        page.on("console", self._console)
        page.on("pageerror", lambda error: self.messages.append(f"page error: {error}"))

    def _console(self, message: Any) -> None:
        if message.type == "error":
            self.messages.append(f"console error: {message.text} at {message.location}")
