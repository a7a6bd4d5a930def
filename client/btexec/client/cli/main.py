"""`btexec`: the command line's entry point (client/pyproject.toml's script).

Every subcommand here is a client of an executive, so the entry point ships with
btexec-client. The server's subcommands (`serve`, `web`, `dev-certs`) are added when
btexec-server is installed (its ``btexec.commands`` entry points, _plugins.py); without
it, each answers with one line naming what to install.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn, cast

import btexec.client.cli as commands
from btexec.client.cli._plugins import INSTALL_SERVER, SERVER_COMMANDS, server_commands

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]


class _Parser(argparse.ArgumentParser):
    """Bad arguments are one line on stderr (subparsers inherit this class)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="btexec", description="btexec: a behavior-tree executive for robot cells")
    # The subcommands' parsers are _Parsers too; the commands only need ArgumentParser's API.
    sub = cast(
        "argparse._SubParsersAction[argparse.ArgumentParser]",
        parser.add_subparsers(dest="command", metavar="COMMAND", required=True),
    )
    for _, register in _registrations():
        register(sub)
    return parser


def _registrations() -> list[tuple[str, Register]]:
    """`serve` first, then every other subcommand by name (modules here and the server's)."""
    found: dict[str, Register] = {}
    for info in pkgutil.iter_modules(commands.__path__):
        module = importlib.import_module(f"btexec.client.cli.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            found[info.name] = register
    installed = server_commands()
    for name, summary in SERVER_COMMANDS.items():
        found[name.replace("-", "_")] = installed.get(name) or _absent(name, summary)
    serve = found.pop("serve")
    return [("serve", serve), *sorted(found.items())]


def _absent(name: str, summary: str) -> Register:
    """A server subcommand's place in --help when the server is not installed."""

    def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
        sub.add_parser(name, help=f"{summary} (needs btexec-server: {INSTALL_SERVER})")

    return register


def _missing_server_command(argv: Sequence[str]) -> str | None:
    """The server subcommand ``argv`` asks for when the server is not installed, if any."""
    if not argv or argv[0] not in SERVER_COMMANDS:
        return None
    return None if argv[0] in server_commands() else argv[0]


def main(argv: Sequence[str] | None = None) -> int:
    given = list(sys.argv[1:] if argv is None else argv)
    missing = _missing_server_command(given)
    if missing is not None:
        print(
            f"btexec {missing}: needs the btexec server, which is not installed here "
            f"({INSTALL_SERVER})",
            file=sys.stderr,
        )
        return 2
    parser = build_parser()
    args = parser.parse_args(given)
    logging.basicConfig(
        level=os.environ.get("BTEXEC_LOG", "WARNING"),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.error(f"unknown command {args.command}")
    return int(handler(args))


if __name__ == "__main__":
    sys.exit(main())
