"""add_server_flags: every TLS flag of every btexec server reads the variable named after it.

The executive (BTEXEC_), the world (BTEXEC_WORLD_) and skill servers (BTEXEC_SKILLS_) share
these flags, and deployments set them through the environment (the container files use
BTEXEC_TLS_CERT, BTEXEC_TLS_KEY), so a flag whose variable drifted from its name would be
silently ignored. Unit tests: a parser, no server.
"""

from __future__ import annotations

import argparse

import pytest
from btexec.skills.tls import add_server_flags

VARIABLES = {
    "tls_cert": "TLS_CERT",
    "tls_key": "TLS_KEY",
    "tls_client_ca": "TLS_CLIENT_CA",
}


def parsed(env_prefix: str, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_server_flags(parser, env_prefix)
    return parser.parse_args(list(argv))


def test_each_flag_defaults_to_its_own_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    for dest, variable in VARIABLES.items():
        monkeypatch.setenv(f"BTEXEC_WORLD_{variable}", f"{dest}.pem")
    monkeypatch.setenv("BTEXEC_WORLD_INSECURE", "yes")
    args = parsed("BTEXEC_WORLD")
    assert {dest: getattr(args, dest) for dest in VARIABLES} == {
        dest: f"{dest}.pem" for dest in VARIABLES
    }
    assert args.insecure is True


def test_a_flag_beats_its_variable_and_no_prefix_reads_none(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("BTEXEC_TLS_CERT", "from-env.pem")
    assert parsed("BTEXEC", "--tls-cert", "given.pem").tls_cert == "given.pem"
    unprefixed = parsed("")
    assert (unprefixed.tls_cert, unprefixed.tls_key, unprefixed.tls_client_ca) == ("", "", "")
    assert unprefixed.insecure is False


def test_help_names_each_variable() -> None:
    parser = argparse.ArgumentParser()
    add_server_flags(parser, "BTEXEC_SKILLS")
    text = " ".join(parser.format_help().split())
    for variable in VARIABLES.values():
        assert f"env BTEXEC_SKILLS_{variable}" in text
    assert "env BTEXEC_SKILLS_INSECURE=1" in text
    bare = argparse.ArgumentParser()
    add_server_flags(bare)
    assert "--tls-client-ca" in bare.format_help() and "env " not in bare.format_help()
