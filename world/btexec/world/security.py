"""Who may call the standalone world: `--tokens FILE` and the world's role table.

Without --tokens anyone reaching the port may move the robot, so a world off loopback
should have both TLS and tokens. The token file is the executive's format
(btexec.skills.tokens: `ROLE PRINCIPAL SHA256HEX`) and the roles mean what they mean on the
executive's port: viewers read the cell, operators move the robot and its I/O as a Task
would, admins rewrite the simulation (SetObjectPose, ForceInputs, Step, Reset) and anything
this table does not know. Typical principals: the executive (admin: it forwards world calls
for its own callers after checking their roles, `--world-token-file`) and each robot skill
server (operator, its `--world-token-file`).
"""

from __future__ import annotations

import argparse
import os

from btexec.skills.roles import ADMIN, COMMON, WORLD
from btexec.skills.tokens import TokenGate, TokenTable, load_tokens

ROLE_OF: dict[str, str] = {**COMMON, **WORLD}
"""The world's role table: the rows the executive's table has too (btexec.skills.roles)."""


def role_for(method: str) -> str:
    """The role `method` needs on the world: '' when open, admin when not in the table."""
    return ROLE_OF.get(method, ADMIN)


def add_token_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tokens",
        default=os.environ.get("BTEXEC_WORLD_TOKENS", ""),
        metavar="PATH",
        help="require bearer tokens: lines 'ROLE PRINCIPAL SHA256HEX' (viewer reads, operator "
        "moves the robot, admin resets the simulation); re-read on SIGHUP "
        "(env BTEXEC_WORLD_TOKENS)",
    )


def gate_from_args(args: argparse.Namespace) -> TokenGate | None:
    """The world's token gate, None without --tokens; TokenFileError naming a bad file."""
    if not args.tokens:
        return None
    table: TokenTable = load_tokens(args.tokens)
    return TokenGate(table, role_for)
