"""A local certificate authority for development and tests (`btexec dev-certs DIR`).

One CA signs a server certificate (every btexec server may use it: the executive, skill
servers, the world) and a client certificate, the executive's identity when it dials skill
servers with mTLS. The subjects are fixed and documented in docs/security.md, so a skill
server can check that the caller is the executive.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from btexec.server.security.tokens import ROLES, token_digest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

ORGANIZATION = "btexec development"
CA_NAME = "btexec development CA"
SERVER_NAME = "btexec-server"
# The executive's client identity; skill servers may require it (--allow-client-subject).
CLIENT_NAME = "btexec-executive"
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")
# Service tokens: the executive's shared token towards skill servers (executive.token; skill
# servers keep its hash, executive.token.sha256), and the skill servers' own token for world
# calls (skills.token, principal SKILLS_PRINCIPAL with the operator role in `tokens`).
# world.tokens is a standalone world's --tokens file: the executive (its executive.token,
# --world-token-file) as admin, the skill servers (skills.token) as operator.
SERVICE_FILES = ("executive.token", "executive.token.sha256", "skills.token", "world.tokens")
SKILLS_PRINCIPAL = "dev-skills"
EXECUTIVE_PRINCIPAL = "btexec-executive"
FILES = (
    "ca.pem",
    "ca.key",
    "server.pem",
    "server.key",
    "client.pem",
    "client.key",
    "tokens",
    *SERVICE_FILES,
)
VALID_DAYS = 825


class DevCertsError(Exception):
    """The kit cannot be written; the message names the file or the value."""


@dataclass(frozen=True)
class Issued:
    """What was written: the directory and, once, each role's token (principal, token)."""

    directory: Path
    tokens: dict[str, tuple[str, str]]


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host.strip("[]"))))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _builder(
    subject: x509.Name, issuer: x509.Name, key: ec.EllipticCurvePrivateKey
) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.UTC)
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
    )


def _leaf(
    common_name: str,
    usage: x509.ObjectIdentifier,
    hosts: Iterable[str],
    ca_key: ec.EllipticCurvePrivateKey,
    ca_name: x509.Name,
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    builder = (
        _builder(_name(common_name), ca_name, key)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(_san(hosts), critical=False)
    )
    return builder.sign(ca_key, hashes.SHA256()), key


def _pem(certificate: x509.Certificate) -> bytes:
    return certificate.public_bytes(serialization.Encoding.PEM)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _write(path: Path, data: bytes, private: bool) -> None:
    """Writes a new file; private ones (keys, tokens) are readable by the owner only."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def write_kit(directory: Path, hosts: Iterable[str] = (), force: bool = False) -> Issued:
    """Writes ca.pem/ca.key, server.pem/server.key (SANs: localhost, 127.0.0.1, ::1 and
    `hosts`), client.pem/client.key, `tokens` and the SERVICE_FILES into `directory`;
    returns the role tokens (the service tokens are only in their files)."""
    existing = [name for name in FILES if (directory / name).exists()]
    if existing and not force:
        raise DevCertsError(
            f"{directory} already holds {', '.join(existing)}; pass --force to replace them"
        )
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DevCertsError(f"cannot create {directory}: {error.strerror}") from None
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name(CA_NAME)
    ca = (
        _builder(ca_name, ca_name, ca_key)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    all_hosts = list(dict.fromkeys([*DEFAULT_HOSTS, *hosts]))
    server, server_key = _leaf(
        SERVER_NAME, ExtendedKeyUsageOID.SERVER_AUTH, all_hosts, ca_key, ca_name
    )
    client, client_key = _leaf(
        CLIENT_NAME, ExtendedKeyUsageOID.CLIENT_AUTH, [CLIENT_NAME], ca_key, ca_name
    )
    tokens = {role: (f"dev-{role}", secrets.token_urlsafe(32)) for role in ROLES}
    executive_token, skills_token = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
    lines = [
        "# btexec tokens: ROLE PRINCIPAL SHA256HEX (the hex SHA-256 of the token, never the",
        "# token itself). Written by `btexec dev-certs`; edit, then SIGHUP the executive.",
        *(f"{role} {name} {token_digest(token)}" for role, (name, token) in tokens.items()),
        "# the skill servers' own principal, for world calls (skills.token)",
        f"operator {SKILLS_PRINCIPAL} {token_digest(skills_token)}",
    ]
    try:
        _write(directory / "ca.pem", _pem(ca), private=False)
        _write(directory / "ca.key", _key_pem(ca_key), private=True)
        _write(directory / "server.pem", _pem(server), private=False)
        _write(directory / "server.key", _key_pem(server_key), private=True)
        _write(directory / "client.pem", _pem(client), private=False)
        _write(directory / "client.key", _key_pem(client_key), private=True)
        _write(directory / "tokens", ("\n".join(lines) + "\n").encode(), private=True)
        _write(directory / "executive.token", (executive_token + "\n").encode(), private=True)
        digest = token_digest(executive_token) + "\n"
        _write(directory / "executive.token.sha256", digest.encode(), private=True)
        _write(directory / "skills.token", (skills_token + "\n").encode(), private=True)
        world = [
            "# a standalone world's --tokens (python -m btexec.world): ROLE PRINCIPAL SHA256HEX",
            f"admin {EXECUTIVE_PRINCIPAL} {token_digest(executive_token)}",
            f"operator {SKILLS_PRINCIPAL} {token_digest(skills_token)}",
        ]
        _write(directory / "world.tokens", ("\n".join(world) + "\n").encode(), private=True)
    except OSError as error:
        raise DevCertsError(f"cannot write into {directory}: {error.strerror}") from None
    return Issued(directory, tokens)


def issue_client(directory: Path, common_name: str) -> tuple[Path, Path]:
    """Another client certificate from the kit's CA in `directory` (e.g. a person's, or a
    test's intruder): writes NAME.pem and NAME.key there and returns their paths."""
    try:
        ca = x509.load_pem_x509_certificate((directory / "ca.pem").read_bytes())
        ca_key = serialization.load_pem_private_key((directory / "ca.key").read_bytes(), None)
    except (OSError, ValueError) as error:
        raise DevCertsError(f"cannot read the CA in {directory}: {error}") from None
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise DevCertsError(f"{directory}/ca.key is not an EC key written by btexec dev-certs")
    certificate, key = _leaf(
        common_name, ExtendedKeyUsageOID.CLIENT_AUTH, [common_name], ca_key, ca.subject
    )
    pem, key_path = directory / f"{common_name}.pem", directory / f"{common_name}.key"
    _write(pem, _pem(certificate), private=False)
    _write(key_path, _key_pem(key), private=True)
    return pem, key_path
