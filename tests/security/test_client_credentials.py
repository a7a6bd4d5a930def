"""The client's credentials: environment, PEM as bytes or path, and a token kept off the wire
in plaintext to anything but loopback."""

from __future__ import annotations

import pytest
from btexec.client import ExecutiveUnavailable, connect
from btexec.client.credentials import Credentials, CredentialsError

from tests.security.conftest import Kit
from tests.support.processes import executive_argv, started


def test_environment_fills_what_is_not_given(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("BTEXEC_CLIENT_CERT", "BTEXEC_CLIENT_KEY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("BTEXEC_TOKEN", "from-env")
    monkeypatch.setenv("BTEXEC_CA_CERT", "/env/ca.pem")
    assert Credentials.from_env() == Credentials("from-env", "/env/ca.pem")
    assert Credentials.from_env(token="given").token == "given"


def test_repr_never_shows_the_token() -> None:
    assert "s3cret" not in repr(Credentials(token="s3cret"))


def test_a_token_is_not_sent_in_plaintext_off_loopback() -> None:
    with pytest.raises(CredentialsError, match="only over TLS or to loopback"):
        Credentials(token="t").channel("192.0.2.10:50051")
    Credentials(token="t").channel("[::1]:50051").close()


def test_bad_pem_files_are_named(kit: Kit) -> None:
    with pytest.raises(CredentialsError, match=r"CA certificate /nonexistent.pem: cannot read"):
        Credentials(ca_cert="/nonexistent.pem").channel_credentials()
    with pytest.raises(CredentialsError, match="not a PEM file"):
        Credentials(ca_cert=kit.path("tokens")).channel_credentials()
    with pytest.raises(CredentialsError, match="go together"):
        Credentials(
            ca_cert=kit.path("ca.pem"), client_cert=kit.path("client.pem")
        ).channel_credentials()


def test_connect_with_pem_bytes_and_a_wrong_ca_says_tls(kit: Kit, other_kit: Kit) -> None:
    extra = ["--no-world", *kit.server_flags(), "--tokens", kit.path("tokens")]
    with started(executive_argv(extra=extra)) as executive:
        token = kit.tokens["viewer"]
        with connect(executive.address, token=token, ca_cert=kit.read("ca.pem")) as solution:
            assert solution.executive is not None
        with pytest.raises(ExecutiveUnavailable, match="over TLS"):
            connect(executive.address, token=token, ca_cert=other_kit.read("ca.pem"), timeout=2)
