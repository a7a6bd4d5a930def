"""`btexec serve`'s security flags and what the executive builds from them at start.

Without any of these flags the executive is what it was: plaintext, no tokens, and it
dials skill servers in plaintext. Plaintext on a non-loopback --listen needs --insecure.
"""

from __future__ import annotations

import argparse
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import grpc
from btexec.server.security import allowlist, dialing
from btexec.server.security.interceptor import TokenAuthenticator
from btexec.server.security.tokens import TokenFileError, load_tokens, read_token
from btexec.skills.tls import (
    TlsConfigError,
    add_server_flags,
    bind,
    channel_credentials,
    check_plaintext,
    server_credentials,
    server_tls,
)

log = logging.getLogger(__name__)

SecurityError = (TlsConfigError, TokenFileError, allowlist.PatternError)


@dataclass(frozen=True)
class SkillTls:
    """How the executive dials skill servers and a remote world: TLS when `ca` is set, with
    its client certificate (mTLS) when `cert`/`key` are set too."""

    ca: str = ""
    cert: str = ""
    key: str = ""
    token_file: str = ""  # the shared token it presents (skill servers: --executive-token-hash)
    world_token_file: str = ""  # the token it presents to --world-address (the world's --tokens)


@dataclass(frozen=True)
class SecurityConfig:
    """The flags as given; checked by Security at start (so errors are one startup line)."""

    tls_cert: str = ""
    tls_key: str = ""
    tls_client_ca: str = ""
    insecure: bool = False
    tokens: str = ""
    skill_tls: SkillTls = SkillTls()
    allow_skill_servers: tuple[str, ...] = ()


class Security:
    """What SecurityConfig becomes once checked: interceptors, the bind, token reloads."""

    def __init__(
        self, config: SecurityConfig, listen: str, skill_servers: Sequence[str] = ()
    ) -> None:
        """Checks everything before the executive opens anything: TlsConfigError,
        TokenFileError or PatternError (all ValueError), one line naming the flag and file.
        `skill_servers` (--skill-server) are always in the registration allowlist."""
        self.config = config
        self.tls = server_tls(config.tls_cert, config.tls_key, config.tls_client_ca)
        if self.tls is None:
            check_plaintext(listen, config.insecure)
        else:
            server_credentials(self.tls)  # read now: a bad file fails at start, not later
        self.authenticator: TokenAuthenticator | None = None
        if config.tokens:
            table = load_tokens(config.tokens)
            self.authenticator = TokenAuthenticator(table)
            log.info("tokens: %d principals from %s", len(table), config.tokens)
        skill = config.skill_tls
        if (skill.cert or skill.key) and not skill.ca:
            raise TlsConfigError("--skill-tls-cert/--skill-tls-key need --skill-tls-ca")
        if skill.token_file and not skill.ca:
            raise TlsConfigError(
                "--skill-token-file needs --skill-tls-ca: the token is sent only over TLS"
            )
        allowlist.configure(allowlist.Allowlist(config.allow_skill_servers, skill_servers))
        credentials = (
            channel_credentials(skill.ca, skill.cert, skill.key, flag="--skill-tls")
            if skill.ca
            else None
        )
        if skill.world_token_file and not skill.ca:
            raise TlsConfigError(
                "--world-token-file needs --skill-tls-ca: the token is sent only over TLS"
            )
        token = read_token(skill.token_file, "--skill-token-file") if skill.token_file else ""
        dialing.configure(credentials, token)
        world = skill.world_token_file
        dialing.set_world_token(read_token(world, "--world-token-file") if world else "")

    def interceptors(self) -> list[grpc.aio.ServerInterceptor]:
        return [self.authenticator] if self.authenticator is not None else []

    def bind(self, server: grpc.aio.Server, listen: str) -> int:
        return bind(server, listen, self.tls, self.config.insecure)

    def reload_tokens(self) -> None:
        """Re-reads the token file and the --skill-token-file (SIGHUP); a bad file keeps
        what is in force."""
        self._reload_skill_token()
        self._reload_world_token()
        if self.authenticator is None:
            log.warning("SIGHUP: no --tokens file to reload")
            return
        try:
            table = load_tokens(self.config.tokens)
        except TokenFileError as error:
            log.error("SIGHUP: kept the previous tokens: %s", error)
            return
        self.authenticator.replace(table)
        log.warning("SIGHUP: tokens reloaded, %d principals from %s", len(table), table.path)

    def _reload_skill_token(self) -> None:
        """The token presented to skill servers, from now on (rotation: skill servers list
        the new hash first, then the executive switches, then the old hash goes)."""
        path = self.config.skill_tls.token_file
        _reload_token(path, "--skill-token-file", dialing.set_token, "skill token")

    def _reload_world_token(self) -> None:
        """The token presented to a standalone world, from now on (rotation as above)."""
        path = self.config.skill_tls.world_token_file
        _reload_token(path, "--world-token-file", dialing.set_world_token, "world token")


def _reload_token(path: str, flag: str, present: Callable[[str], None], what: str) -> None:
    """Re-reads the token file of `flag` (none given: nothing to do) into `present`; a bad
    file keeps the token in force, logged."""
    if not path:
        return
    try:
        present(read_token(path, flag))
    except TokenFileError as error:
        log.error("SIGHUP: kept the previous %s: %s", what, error)
        return
    log.warning("SIGHUP: %s reloaded from %s", what, path)


def add_serve_flags(parser: argparse.ArgumentParser) -> None:
    """The security flags of `btexec serve` (each with a BTEXEC_ environment variable)."""
    add_server_flags(parser, env_prefix="BTEXEC")
    env = os.environ.get
    group = parser.add_argument_group("tokens and skill-server TLS")
    group.add_argument(
        "--tokens",
        default=env("BTEXEC_TOKENS", ""),
        metavar="PATH",
        help="require bearer tokens: lines 'ROLE PRINCIPAL SHA256HEX' (roles viewer, operator, "
        "admin); re-read on SIGHUP (env BTEXEC_TOKENS)",
    )
    env_allowed = [p for p in env("BTEXEC_ALLOW_SKILL_SERVERS", "").split(",") if p.strip()]
    group.add_argument(
        "--allow-skill-server",
        action="append",
        default=None,
        metavar="PATTERN",
        help="an address RegisterSkillServer may dial (repeatable): HOST:PORT, HOST:LOW-HIGH, "
        "a CIDR like 10.1.0.0/16:50000-50100, a DNS name like *.cell.example, or a scheme "
        "address listed exactly; default: the --skill-server addresses and loopback "
        "(env BTEXEC_ALLOW_SKILL_SERVERS, comma-separated)",
    )
    parser.set_defaults(env_allow_skill_servers=env_allowed)
    for flag, metavar, text in _PATH_FLAGS:
        name = "BTEXEC_" + flag.removeprefix("--").replace("-", "_").upper()
        group.add_argument(
            flag, default=env(name, ""), metavar=metavar, help=text.format(env=f"env {name}")
        )


_PATH_FLAGS = (
    (
        "--skill-tls-ca",
        "PEM",
        "dial skill servers and --world-address over TLS, trusting this CA ({env})",
    ),
    (
        "--skill-tls-cert",
        "PEM",
        "the executive's client certificate for them (mTLS; {env})",
    ),
    ("--skill-tls-key", "PEM", "its private key ({env})"),
    (
        "--skill-token-file",
        "PATH",
        "present the token in this file to skill servers (they check it with "
        "--executive-token-hash; needs --skill-tls-ca; {env})",
    ),
    (
        "--world-token-file",
        "PATH",
        "present the token in this file (the executive's own principal, admin in the "
        "world's --tokens file) with every world call forwarded to --world-address; "
        "re-read on SIGHUP (needs --skill-tls-ca; {env})",
    ),
)
"""(flag, metavar, help): the file flags of skill-server TLS and tokens, each defaulting to
its environment variable, BTEXEC_ and the flag's name (--skill-tls-ca: BTEXEC_SKILL_TLS_CA),
which `{env}` in its help names."""


def security_config(args: argparse.Namespace) -> SecurityConfig:
    """The SecurityConfig of parsed `btexec serve` arguments."""
    return SecurityConfig(
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        tls_client_ca=args.tls_client_ca,
        insecure=args.insecure,
        tokens=args.tokens,
        skill_tls=SkillTls(
            args.skill_tls_ca,
            args.skill_tls_cert,
            args.skill_tls_key,
            args.skill_token_file,
            args.world_token_file,
        ),
        allow_skill_servers=tuple(args.allow_skill_server or args.env_allow_skill_servers),
    )
