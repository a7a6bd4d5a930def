"""`btexec dev-certs`: what it writes, and the token file format it shares with --tokens."""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import stat
from pathlib import Path

import pytest
from btexec.server.security.dev_ca import SERVICE_FILES, SKILLS_PRINCIPAL
from btexec.server.security.roles import ROLE_OF, role_for
from btexec.server.security.tokens import Principal, TokenFileError, load_tokens, parse_tokens
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from tests.security.conftest import Kit, run
from tests.support.processes import BTEXEC


def _certificate(kit: Kit, name: str) -> x509.Certificate:
    return x509.load_pem_x509_certificate(kit.read(name))


def test_server_certificate_names_loopback_and_is_signed_by_the_ca(kit: Kit) -> None:
    ca, server = _certificate(kit, "ca.pem"), _certificate(kit, "server.pem")
    san = server.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost"]
    assert san.get_values_for_type(x509.IPAddress) == [
        ipaddress.ip_address("127.0.0.1"),
        ipaddress.ip_address("::1"),
    ]
    server.verify_directly_issued_by(ca)
    usage = server.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.SERVER_AUTH in usage


def test_client_certificate_is_the_documented_executive_identity(kit: Kit) -> None:
    client = _certificate(kit, "client.pem")
    client.verify_directly_issued_by(_certificate(kit, "ca.pem"))
    names = client.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    assert [n.value for n in names] == ["btexec-executive"]
    usage = client.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.CLIENT_AUTH in usage


def test_keys_and_tokens_are_private_and_the_file_holds_only_hashes(kit: Kit) -> None:
    for name in ("ca.key", "server.key", "client.key", "tokens", *SERVICE_FILES):
        mode = stat.S_IMODE((kit.directory / name).stat().st_mode)
        assert mode == 0o600, (name, oct(mode))
    text = kit.read("tokens").decode()
    table = load_tokens(kit.path("tokens"))
    assert len(table) == 4
    skills_token = kit.read("skills.token").decode().strip()
    assert skills_token not in text and skills_token not in kit.output
    assert table.lookup(skills_token) == Principal(SKILLS_PRINCIPAL, "operator")
    executive_token = kit.read("executive.token").decode().strip()
    assert table.lookup(executive_token) is None  # for skill servers only, not a principal
    digest = hashlib.sha256(executive_token.encode()).hexdigest()
    assert kit.read("executive.token.sha256").decode() == digest + "\n"
    for role, token in kit.tokens.items():
        assert token not in text
        assert hashlib.sha256(token.encode()).hexdigest() in text
        assert table.lookup(token) == Principal(f"dev-{role}", role)
    assert table.lookup("not-a-token") is None


def test_extra_host_names_and_refusal_to_overwrite(tmp_path: Path) -> None:
    first = run([BTEXEC, "dev-certs", str(tmp_path), "--host", "executive"])
    assert first.returncode == 0, first.stderr
    san = x509.load_pem_x509_certificate((tmp_path / "server.pem").read_bytes()).extensions
    names = san.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "executive" in names.get_values_for_type(x509.DNSName)
    again = run([BTEXEC, "dev-certs", str(tmp_path)])
    assert again.returncode == 2
    assert again.stderr.count("\n") == 1 and "--force" in again.stderr
    assert run([BTEXEC, "dev-certs", str(tmp_path), "--force"]).returncode == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("viewer alice", "1: expected ROLE PRINCIPAL SHA256HEX, got 2 fields"),
        ("# c\nroot alice " + "0" * 64, "2: unknown role 'root'"),
        ("viewer alice my-secret-token", "1: the third field must be 64 hex digits"),
        (f"viewer a {'a' * 64}\nadmin b {'a' * 64}", "2: the same token hash appears twice"),
    ],
)
def test_bad_token_files_name_the_line_and_never_quote_a_token(text: str, message: str) -> None:
    with pytest.raises(TokenFileError) as raised:
        parse_tokens(text, "tokens")
    assert f"tokens:{message}" in str(raised.value)
    assert "my-secret-token" not in str(raised.value)


def test_missing_token_file_is_named() -> None:
    with pytest.raises(TokenFileError, match=r"--tokens /nonexistent/tokens: cannot read"):
        load_tokens("/nonexistent/tokens")


def test_roles_per_rpc() -> None:
    assert role_for("/grpc.health.v1.Health/Check") == ""
    assert role_for("/btexec.v1.ExecutiveService/ListOperations") == "viewer"
    assert role_for("/btexec.v1.BlackboardService/Evaluate") == "viewer"
    assert role_for("/btexec.v1.SkillRegistry/ListSkills") == "viewer"
    assert role_for("/btexec.v1.ExecutiveService/CreateOperation") == "operator"
    assert role_for("/btexec.v1.BlackboardService/UpdateValue") == "operator"
    assert role_for("/btexec.v1.SkillRegistry/RegisterSkillServer") == "admin"
    assert role_for("/btexec.v1.ExecutiveService/SomethingNew") == "admin"
    assert role_for("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo") == "viewer"
    assert set(ROLE_OF.values()) <= {"", "viewer", "operator", "admin"}
    assert Principal("a", "admin").has("operator") and not Principal("v", "viewer").has("operator")


def test_lookup_compares_every_entry_in_constant_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """No early exit: a match on the first entry still compares all of them, with
    hmac.compare_digest, so timing says nothing about which entry was close."""
    table = parse_tokens(
        "\n".join(f"viewer p{i} {hashlib.sha256(str(i).encode()).hexdigest()}" for i in range(5))
    )
    calls: list[int] = []
    real = hmac.compare_digest

    def counting(a: bytes, b: bytes) -> bool:
        calls.append(1)
        return bool(real(a, b))

    monkeypatch.setattr(hmac, "compare_digest", counting)  # what tokens.py calls
    assert table.lookup("0") == Principal("p0", "viewer")
    assert len(calls) == 5
    assert table.lookup("nope") is None and len(calls) == 10
