"""The subcommands another distribution adds: the server's, found through entry points.

The CLI ships with btexec-client, which must not import the server (a remote operator
installs only the client). btexec-server declares its parts of the CLI as entry points
instead (server/pyproject.toml): ``btexec.commands`` (name: the subcommand, value: its
``register(sub)``) and ``btexec.ops_db`` (``handle``: `btexec ops --db`). A part whose
distribution is absent, or whose metadata is visible but whose package does not import
(a half-installed server), counts as absent: the client then says what to install.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

# The server's subcommands, named here so that without the server each still answers with
# one line saying what to install (instead of argparse's "invalid choice").
SERVER_COMMANDS = {
    "serve": "start the executive",
    "web": "serve the web frontend (a client of the executive)",
    "dev-certs": "write a development CA, certificates and tokens",
}
INSTALL_SERVER = "pip install btexec-server"


def server_part(group: str, name: str) -> Callable[..., Any] | None:
    """The object entry point ``name`` of ``group`` names, or None when it cannot load."""
    for point in entry_points(group=group, name=name):
        try:
            loaded = point.load()
        except ImportError:
            return None
        return loaded if callable(loaded) else None
    return None


def server_commands() -> dict[str, Callable[..., Any]]:
    """Subcommand name -> register(sub), for each server subcommand that loads here."""
    found: dict[str, Callable[..., Any]] = {}
    for point in entry_points(group="btexec.commands"):
        register = server_part("btexec.commands", point.name)
        if register is not None:
            found[point.name] = register
    return found
