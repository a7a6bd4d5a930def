"""The skill-server allowlist: patterns, defaults, schemes, and what is left to the registry."""

from __future__ import annotations

import re

import pytest
from btexec.server.security.allowlist import Allowlist, PatternError, parse_pattern


@pytest.mark.parametrize(
    "address",
    ["127.0.0.1:50052", "127.9.9.9:1", "[::1]:50052", "localhost:7", "LOCALHOST:7"],
)
def test_default_allows_loopback(address: str) -> None:
    assert Allowlist().refusal(address) is None


@pytest.mark.parametrize(
    "address",
    [
        "10.0.0.5:50052",
        "192.168.1.2:50052",
        "[fd00::1]:50052",
        "skills-basic:50052",
        "unix-abstract:btexec",
        "unix:/run/skills.sock",
        "ipv4:127.0.0.1:50052",
        "dns:localhost:50052",
        "dns:///localhost:50052",
        "0.0.0.0:50052",
    ],
)
def test_default_refuses_the_rest_naming_the_flag(address: str) -> None:
    refusal = Allowlist().refusal(address)
    assert refusal is not None
    assert "--allow-skill-server" in refusal


def test_configured_skill_servers_are_allowed_with_loopback() -> None:
    allowlist = Allowlist(configured=["skills-basic:50052"])
    assert allowlist.refusal("skills-basic:50052") is None
    assert allowlist.refusal("skills-basic:50053") is not None
    assert allowlist.refusal("127.0.0.1:9") is None


def test_explicit_patterns_replace_loopback() -> None:
    allowlist = Allowlist(["10.1.0.0/16:50000-50100", "*.cell.example:50052", "[fd00::/8]:*"])
    assert allowlist.refusal("10.1.2.3:50000") is None
    assert allowlist.refusal("10.1.2.3:50100") is None
    assert allowlist.refusal("10.1.2.3:50101") is not None
    assert allowlist.refusal("10.2.0.1:50050") is not None
    assert allowlist.refusal("arm.cell.example:50052") is None
    assert allowlist.refusal("cell.example:50052") is not None
    assert allowlist.refusal("evilcell.example:50052") is not None
    assert allowlist.refusal("[fd00::7]:1") is None
    assert allowlist.refusal("127.0.0.1:50000") is not None


def test_names_are_not_resolved_and_ips_do_not_match_names() -> None:
    allowlist = Allowlist(["skills-basic", "10.0.0.0/8"])
    assert allowlist.refusal("skills-basic:1") is None
    assert allowlist.refusal("skills-basic.attacker.example:1") is not None
    assert allowlist.refusal("localhost:1") is not None  # a name, not in 10/8


def test_scheme_addresses_match_only_exactly() -> None:
    allowlist = Allowlist(["unix-abstract:my-skills", "unix:/run/s.sock"])
    assert allowlist.refusal("unix-abstract:my-skills") is None
    assert allowlist.refusal("unix:/run/s.sock") is None
    assert allowlist.refusal("unix-abstract:other") is not None


@pytest.mark.parametrize("address", ["", "no-port", "host:0", "host:99999", "x" * 10_000])
def test_malformed_addresses_are_left_to_the_registry(address: str) -> None:
    assert Allowlist().refusal(address) is None  # the registry answers INVALID_ARGUMENT


def test_a_long_address_is_quoted_short() -> None:
    refusal = Allowlist().refusal("a" * 100_000 + ".example:1")
    assert refusal is not None and len(refusal) < 400


@pytest.mark.parametrize(
    ("pattern", "message"),
    [
        ("", "an empty pattern"),
        ("host:70000", "ports must be 1..65535"),
        ("host:9-3", "ports must be 1..65535, low first"),
        ("bad_name!:1", "expected an IP, a CIDR network or a DNS name"),
        ("[fd00::1:50052", "expected [IPV6]:PORT"),
    ],
)
def test_bad_patterns_are_named(pattern: str, message: str) -> None:
    with pytest.raises(PatternError, match=re.escape(message)):
        parse_pattern(pattern)
