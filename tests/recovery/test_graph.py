"""`btexec graph` draws the recovery pattern of docs/recovery.md with its new fields."""

from __future__ import annotations

import subprocess

from tests.support.processes import BTEXEC, REPO


def test_graph_shows_status_matches_and_emission() -> None:
    drawn = subprocess.run(
        [BTEXEC, "graph", "-f", "mermaid", str(REPO / "docs" / "recovery_pattern.json")],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "on failure: status -#gt; task_error" in drawn
    assert "if task_error is (*, 2101)" in drawn
