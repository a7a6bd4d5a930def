"""The command line of a skill server script: `main([noop, echo])`."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence

from btexec.skills import world_client
from btexec.skills.definition import SkillDefinition
from btexec.skills.health_port import add_health_flags, health_from_args
from btexec.skills.server import serve, split_address
from btexec.skills.tls import TlsConfigError, add_server_flags, tls_from_args

DEFAULT_LISTEN = "127.0.0.1:50052"


def _listen_address(value: str) -> str:
    try:
        split_address(value)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return value


def main(
    skills: Sequence[SkillDefinition],
    argv: Sequence[str] | None = None,
    *,
    parser: argparse.ArgumentParser | None = None,
    configure: Callable[[argparse.Namespace], None] | None = None,
) -> None:
    """Parses `--listen HOST:PORT`, the TLS flags (`--tls-cert`, `--tls-key`,
    `--tls-client-ca`, `--insecure`), the health port (`--health-port`, `--health-address`)
    and `--log-level`, and serves `skills` until
    SIGINT/SIGTERM. Plaintext off loopback refuses to start without --insecure (exit 2).

    A script with flags of its own passes its `parser`; `configure` gets the parsed
    arguments before the server starts.
    """
    parser = parser or argparse.ArgumentParser(description="A btexec skill server.")
    parser.add_argument(
        "--listen",
        type=_listen_address,
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"address to serve on; port 0 picks a free one (default {DEFAULT_LISTEN})",
    )
    parser.add_argument(
        "--log-level",
        type=str.lower,
        choices=["debug", "info", "warning", "error"],
        default="warning",
        help="logging level on stderr (default warning; info shows cancelled skills)",
    )
    add_server_flags(parser, env_prefix="BTEXEC_SKILLS")
    parser.add_argument(
        "--allow-client-subject",
        action="append",
        default=[],
        metavar="NAME",
        help="run ExecuteSkill only for client certificates with this common name or DNS "
        "name, e.g. btexec-executive (repeatable; needs --tls-client-ca)",
    )
    parser.add_argument(
        "--executive-token-hash",
        default=os.environ.get("BTEXEC_SKILLS_EXECUTIVE_TOKEN_HASH", ""),
        metavar="PATH",
        help="run ExecuteSkill only for callers presenting a token whose hex SHA-256 is a "
        "line of this file (the executive's --skill-token-file; needs TLS; re-read on SIGHUP; "
        "env BTEXEC_SKILLS_EXECUTIVE_TOKEN_HASH)",
    )
    add_health_flags(parser, env_prefix="BTEXEC_SKILLS")
    world_client.add_world_flags(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr)
    if configure is not None:
        configure(args)
    try:
        tls = tls_from_args(args)
        world_client.configure(world_client.access_from_args(args))
        serve(
            skills,
            args.listen,
            tls=tls,
            insecure=args.insecure,
            callers=args.allow_client_subject,
            executive_token_file=args.executive_token_hash,
            health_port=health_from_args(args),
        )
    except TlsConfigError as error:
        print(f"skill server: {error}", file=sys.stderr)
        sys.exit(2)
    except RuntimeError as error:
        sys.exit(f"skill server: {error}")
