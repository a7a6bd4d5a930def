"""BT.load and tree.save: a tree with skill parameters round-trips through .json and .txtpb."""

from __future__ import annotations

from pathlib import Path

import pytest
from btexec.client import BT
from btexec.client.tree_files import TreeFileError

from .catalog import catalog


@pytest.mark.parametrize("suffix", [".json", ".txtpb"])
def test_tree_with_skill_parameters_round_trips(tmp_path: Path, suffix: str) -> None:
    skills = catalog()
    call = skills.echo(text="hello from a file")
    tree = BT.BehaviorTree(
        "saved", BT.Sequence([call, BT.Fail(failure_message="stop")]), tree_id="saved"
    )
    path = tree.save(tmp_path / f"tree{suffix}", skills)
    text = path.read_text()
    assert "hello from a file" in text and "stop" in text  # parameters written readably
    loaded = BT.load(path, skills)
    assert loaded == tree.proto()


def test_load_reports_the_file_and_the_problem(tmp_path: Path) -> None:
    broken = tmp_path / "broken.json"
    broken.write_text('{"name": "x", "root": {"id": 1, "sequence": {"children": [}}}')
    with pytest.raises(TreeFileError, match=r"broken\.json"):
        BT.load(broken)
