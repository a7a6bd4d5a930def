"""`btexec serve` refuses bad start-up input with one line on stderr and exit status 2."""

from __future__ import annotations

import subprocess

import pytest

from tests.support.processes import BTEXEC


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--listen", "nonsense"], "--listen 'nonsense': expected HOST:PORT"),
        (
            [
                "--listen",
                "127.0.0.1:0",
                "--skill-server",
                "127.0.0.1:1",
                "--skill-server-wait",
                "0.2",
            ],
            "skill server 127.0.0.1:1 is unreachable",
        ),
        (["--listen", "127.0.0.1:0", "--max-nodes", "-5"], "must be positive, got -5"),
    ],
)
def test_bad_start_up_input(extra: list[str], expected: str) -> None:
    result = subprocess.run(
        [BTEXEC, "serve", "--db", ":memory:", "--no-world", *extra],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert expected in lines[0]
    assert "Traceback" not in result.stderr
