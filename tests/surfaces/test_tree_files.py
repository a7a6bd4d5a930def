"""Tree files: .json and .txtpb read to the same tree, write back, and fail clearly."""

from __future__ import annotations

from pathlib import Path

import pytest
from btexec.client import tree_files
from btexec.client.tree_files import TreeFileError, UnknownTypeError
from btexec.v1 import behavior_tree_pb2 as bt

from tests.support.example_pool import examples_pool
from tests.support.processes import ServerProcess

from .cli_support import TREES, btexec

DEMOS = sorted(path.stem for path in TREES.glob("*.json"))


def _examples_pool() -> object:
    return examples_pool(TREES)


def test_every_demo_tree_comes_in_both_forms() -> None:
    assert DEMOS and sorted(p.stem for p in TREES.glob("*.txtpb")) == DEMOS


@pytest.mark.parametrize("demo", DEMOS)
def test_both_forms_are_the_same_tree_and_write_back_identically(demo: str, tmp_path: Path) -> None:
    pool = _examples_pool()
    from_json = tree_files.load_tree(TREES / f"{demo}.json", pool)  # type: ignore[arg-type]
    from_text = tree_files.load_tree(TREES / f"{demo}.txtpb", pool)  # type: ignore[arg-type]
    assert from_json == from_text and from_json.root.id == 1
    for suffix in ("json", "txtpb"):
        written = tree_files.save_tree(from_json, tmp_path / f"{demo}.{suffix}", pool)  # type: ignore[arg-type]
        assert tree_files.load_tree(written, pool) == from_json  # type: ignore[arg-type]
    # The shipped .txtpb is the writer's output plus '#' comment lines: the commented
    # original of the tree (the writer drops comments; the .json mirrors it).
    shipped = (TREES / f"{demo}.txtpb").read_text().splitlines()
    rewritten = (tmp_path / f"{demo}.txtpb").read_text().splitlines()
    assert [x for x in shipped if x.strip() and not x.lstrip().startswith("#")] == [
        x for x in rewritten if x.strip() and not x.lstrip().startswith("#")
    ]


def test_save_takes_anything_with_proto(tmp_path: Path) -> None:
    class Built:
        def proto(self) -> bt.BehaviorTree:
            return bt.BehaviorTree(name="built", root=bt.Node(id=1, fail=bt.FailNode()))

    path = tree_files.save_tree(Built(), tmp_path / "built.json")
    assert '"name": "built"' in path.read_text()
    with pytest.raises(TreeFileError, match="expected a BehaviorTree"):
        tree_files.save_tree(42, tmp_path / "x.json")  # type: ignore[arg-type]


def test_unknown_parameter_types_are_their_own_error() -> None:
    text = (TREES / "failing.txtpb").read_text()
    with pytest.raises(UnknownTypeError, match=r"btexec\.examples\.v1\.FailParams"):
        tree_files.parse_tree(text, "txtpb", "failing.txtpb", tree_files.descriptor_pool_for([]))
    loose = tree_files.parse_tree(
        '{"root": {"id": 1, "fail": {}, "colour": "red"}}', "json", ignore_unknown_fields=True
    )
    assert loose.root.WhichOneof("kind") == "fail"


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("a.json", '{"root": ', r"a\.json: not a BehaviorTree in protobuf JSON: .*line 1"),
        ("a.json", '{"root": {"id": "one"}}', r"a\.json: .*id"),
        ("a.txtpb", "root {\n  id: 1\n  colour: 2\n}\n", r"a\.txtpb: .*line 3:3 .*colour"),
        ("a.json", '{"name": "no root"}', r"a\.json: the tree has no root node"),
    ],
)
def test_malformed_files_name_the_file_and_the_fault(
    name: str, text: str, message: str, tmp_path: Path
) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(TreeFileError, match=message) as raised:
        tree_files.load_tree(path)
    assert "\n" not in str(raised.value)


def test_suffix_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(TreeFileError, match=r"unknown tree file suffix '\.yaml'"):
        tree_files.load_tree(tmp_path / "t.yaml")
    with pytest.raises(TreeFileError, match="cannot read"):
        tree_files.load_tree(tmp_path / "missing.json")
    binary = tmp_path / "b.json"
    binary.write_bytes(b"\xff\xfe{")
    with pytest.raises(TreeFileError, match="not UTF-8"):
        tree_files.load_tree(binary)


# The registered-tree examples need the robot cell and a registered `pick`: they run in
# tests/trees/test_pick_cell.py; the others need only the basic skill server.
BASIC_DEMOS = [demo for demo in DEMOS if not demo.startswith("pick")]


@pytest.mark.parametrize("demo", BASIC_DEMOS)
@pytest.mark.parametrize("suffix", ["json", "txtpb"])
def test_the_demo_trees_run(demo: str, suffix: str, executive: ServerProcess) -> None:
    result = btexec(executive.address, "run", str(TREES / f"{demo}.{suffix}"))
    if demo == "failing":
        assert result.status == 1 and "gripper jammed" in result.stderr
    else:
        assert result.status == 0, result.stderr
        assert result.lines[-1].split()[1] == "SUCCEEDED"
