"""Secure by default: plaintext off loopback, or half a TLS configuration, never starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.security.conftest import Kit, run
from tests.support.processes import BTEXEC, PYTHON, REPO, started

BASIC = str(REPO / "examples" / "skills" / "basic.py")
SERVERS = {
    "executive": [BTEXEC, "serve", "--db", ":memory:", "--no-world"],
    "skill server": [PYTHON, BASIC],
    "world": [PYTHON, "-m", "btexec.world"],
}


def _one_line(stderr: str) -> str:
    # pybullet prints its build time when btexec.world is imported: not ours to silence.
    lines = [
        line for line in stderr.splitlines() if line.strip() and "pybullet build time" not in line
    ]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize("name", list(SERVERS))
@pytest.mark.parametrize("listen", ["0.0.0.0:0", "[::]:0"])
def test_plaintext_off_loopback_exits_2_saying_what_to_pass(name: str, listen: str) -> None:
    done = run([*SERVERS[name], "--listen", listen])
    assert done.returncode == 2, done
    line = _one_line(done.stderr)
    assert f"refusing to serve plaintext on {listen}" in line
    assert "--tls-cert" in line and "--insecure" in line


def test_insecure_allows_plaintext_off_loopback() -> None:
    argv = [*SERVERS["skill server"], "--listen", "0.0.0.0:0", "--insecure"]
    with started(argv) as server:
        assert server.address.startswith("0.0.0.0:")


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--tls-cert", "server.pem"], "--tls-cert and --tls-key go together"),
        (["--tls-client-ca", "ca.pem"], "--tls-client-ca needs --tls-cert and --tls-key"),
        (["--tls-cert", "missing.pem", "--tls-key", "server.key"], "--tls-cert "),
        (["--tls-cert", "tokens", "--tls-key", "server.key"], "not a PEM file"),
    ],
)
def test_bad_tls_flags_are_one_line(kit: Kit, flags: list[str], message: str) -> None:
    resolved = [
        str(kit.directory / f) if f.endswith((".pem", ".key", "tokens")) else f for f in flags
    ]
    for name in ("executive", "skill server"):
        done = run([*SERVERS[name], "--listen", "127.0.0.1:0", *resolved])
        assert done.returncode == 2, (name, done)
        assert message in _one_line(done.stderr), name


def test_bad_token_file_names_the_line(tmp_path: Path) -> None:
    tokens = tmp_path / "tokens"
    tokens.write_text("# ok\nviewer alice not-a-hash\n")
    done = run([*SERVERS["executive"], "--listen", "127.0.0.1:0", "--tokens", str(tokens)])
    assert done.returncode == 2
    line = _one_line(done.stderr)
    assert f"{tokens}:2: the third field must be 64 hex digits" in line
    assert "not-a-hash" not in line
