"""The example trees carry their explanation: every .txtpb under examples/trees opens with a
comment saying what the tree is for and has a '#' comment above every node, and every .json
there is the mirror of a commented .txtpb (protobuf JSON has no comments, so the text form
is the commented original and the JSON must read to the same tree)."""

from __future__ import annotations

from pathlib import Path

import pytest
from btexec.client import tree_files

from tests.support.example_pool import examples_pool
from tests.support.processes import REPO

TREES = REPO / "examples" / "trees"
TEXT = sorted(TREES.rglob("*.txtpb"))
JSON = sorted(TREES.rglob("*.json"))


def uncommented_nodes(text: str) -> list[int]:
    """Ids of the nodes whose opening line (the line before `id: N`) has no comment above."""
    lines = text.splitlines()
    bare = []
    for i, line in enumerate(lines):
        opened = lines[i - 2] if i >= 2 else ""
        if line.strip().startswith("id: ") and not opened.lstrip().startswith("#"):
            bare.append(int(line.strip()[4:]))
    return bare


def header(text: str) -> list[str]:
    """The comment lines after the proto-file / proto-message lines, before the first field."""
    found = []
    for line in text.splitlines():
        if line.startswith("# proto-") or not line.strip():
            continue
        if not line.startswith("#"):
            break
        found.append(line)
    return found


def test_the_checks_can_fail() -> None:
    assert uncommented_nodes("root {\n  id: 1\n}") == [1]
    assert uncommented_nodes("# the root\nroot {\n  id: 1\n}") == []
    assert header("# proto-file: x\n\nname: 'a'") == []


@pytest.mark.parametrize("path", TEXT, ids=[str(p.relative_to(TREES)) for p in TEXT])
def test_every_text_tree_explains_itself(path: Path) -> None:
    text = path.read_text()
    where = path.relative_to(REPO)
    assert len(header(text)) >= 2, f"{where}: no comment saying what the tree is for"
    assert not uncommented_nodes(text), f"{where}: nodes {uncommented_nodes(text)} uncommented"


@pytest.mark.parametrize("path", JSON, ids=[str(p.relative_to(TREES)) for p in JSON])
def test_every_json_tree_mirrors_a_commented_text_tree(path: Path) -> None:
    text = path.with_suffix(".txtpb")
    assert text.exists(), f"{path.relative_to(REPO)}: no commented {text.name} beside it"
    pool = examples_pool()
    from_json = tree_files.load_tree(path, pool)
    assert from_json == tree_files.load_tree(text, pool)
