"""Unit tests of the per-call blackboard scope (tree_scope.py) and of the record's schema
step that added the trees table; the behaviour through real processes is in test_calls.py."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from btexec.server.blackboard import Blackboard
from btexec.server.store.sqlite import SqliteStore
from btexec.server.tree_scope import ScopedBlackboard
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import any_pb2, wrappers_pb2


def _public(cls: type) -> set[str]:
    return {
        name
        for name, member in vars(cls).items()
        if not name.startswith("_") and (callable(member) or isinstance(member, property))
    } | {
        name for name in ("__getitem__", "__contains__", "__iter__", "__len__") if name in vars(cls)
    }


def test_every_public_blackboard_method_is_scoped() -> None:
    """A method added to Blackboard but not to ScopedBlackboard would read or write the
    operation's keys unprefixed from inside a call: this fails until it is overridden."""
    missing = _public(Blackboard) - set(vars(ScopedBlackboard))
    assert not missing, f"ScopedBlackboard must override {sorted(missing)}"
    # Its public attributes (version, bytes, log, ...) are the operation's: properties here.
    attributes = {name for name in vars(Blackboard(lambda value: value)) if name[0] != "_"}
    assert attributes and all(
        isinstance(vars(ScopedBlackboard).get(name), property) for name in attributes
    ), attributes


def test_a_scope_reads_and_writes_only_its_own_prefixed_keys() -> None:
    board = Blackboard(lambda value: value)
    board.set_cel("said", "outside")
    one, two = ScopedBlackboard(board, "root-3-greet"), ScopedBlackboard(board, "root-4-greet")
    one.set_cel("said", "one")
    two.set_counter("said", 2)
    assert board["said"] == "outside" and one["said"] == "one" and two["said"] == 2
    assert sorted(board) == ["root-3-greet/said", "root-4-greet/said", "said"]
    assert list(one) == ["said"] and len(two) == 1 and "said" in one and "other" not in one
    nested = ScopedBlackboard(one, "root-3-greet-2-inner")  # a call inside a call
    nested.set_message("x", wrappers_pb2.Int64Value(value=5))
    assert "root-3-greet-2-inner/x" in board and nested.get_int("x", 0) == 5
    one.clear()
    assert sorted(board) == ["root-3-greet-2-inner/x", "root-4-greet/said", "said"]
    packed = any_pb2.Any()
    packed.Pack(wrappers_pb2.StringValue(value="v"))
    two.set_any("v", packed)
    assert board.get_any("root-4-greet/v") == packed and two.type_url("v") == packed.type_url
    assert two.snapshot() == {"said": two.get_any("said"), "v": packed}
    assert two.bytes == board.bytes and two.version == board.version


def test_a_version_2_record_gets_the_trees_table(tmp_path: Path) -> None:
    db = tmp_path / "record.db"
    SqliteStore(db).close()
    raw = sqlite3.connect(db)
    raw.execute("DROP TABLE trees")
    raw.execute("PRAGMA user_version = 2")
    raw.commit()
    raw.close()
    store = SqliteStore(db)
    try:
        assert store.trees() == []
        from btexec.server.store.base import TreeRecord

        tree = bt_pb2.BehaviorTree(tree_id="kept", name="kept")
        store.save_tree(TreeRecord("kept", tree, 12.5))
        store.save_tree(TreeRecord("kept", tree, 13.5))  # replaced, not duplicated
        assert store.trees() == [TreeRecord("kept", tree, 13.5)]
        store.delete_tree("kept")
        store.delete_tree("kept")  # nothing to delete: no error
        assert store.trees() == []
    finally:
        store.close()
    assert sqlite3.connect(db).execute("PRAGMA user_version").fetchone() == (3,)


class _NoSkills:
    """A skill registry with no skills (the trees below call only trees)."""

    def get(self, skill_id: str) -> None:
        return None

    async def call(self, *args: object) -> None:
        raise AssertionError("no skill is called")


def test_a_cycle_in_the_registry_is_refused_at_create_time_too() -> None:
    """Registration refuses cycles; a record that held one anyway (written by hand, or by an
    older executive) still cannot make CreateOperation expand forever."""
    from btexec.server.compiler import TreeError, compile_tree
    from btexec.server.tree_registry import TreeLookup, build

    def calling(tree_id: str, callee: str) -> bt_pb2.BehaviorTree:
        tree = bt_pb2.BehaviorTree(tree_id=tree_id)
        tree.root.id = 1
        tree.root.task.call_behavior.skill_id = callee
        return tree

    trees = {t: build(calling(t, c), lambda name: None) for t, c in (("a", "b"), ("b", "a"))}
    operation = calling("root", "a")
    try:
        compile_tree(operation, _NoSkills(), lambda value: value, trees=TreeLookup(trees))
    except TreeError as error:
        assert error.path == "root.task.called_tree.root.task.called_tree.root.task"
        assert error.message == (
            "tree 'a' calls itself: a -> b -> a (recursion between registered trees is refused)"
        )
    else:
        raise AssertionError("a cycle was compiled")
