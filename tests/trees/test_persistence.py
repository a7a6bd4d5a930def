"""The tree registry is kept in the record: an executive restarted on the same SQLite file
has the same trees, an operation created before the restart (calling one) still starts, and
a deleted tree stays deleted. Real processes; the record is an SQLite file."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import grpc
from btexec.client import BT, connect
from btexec.v1 import executive_pb2, executive_pb2_grpc
from btexec.v1 import tree_registry_pb2 as tr
from btexec.v1 import tree_registry_pb2_grpc as tr_grpc

from tests.support.processes import BTEXEC, ServerProcess, started

from .trees import register_greet


def serve(db: Path, skills: str) -> list[str]:
    return [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", str(db), "--no-world",
            "--skill-server", skills]  # fmt: skip


def registered(address: str) -> dict[str, tr.RegisteredTree]:
    with grpc.insecure_channel(address) as channel:
        trees = tr_grpc.TreeRegistryStub(channel).ListTrees(tr.ListTreesRequest(), timeout=30)
    return {t.tree.tree_id: t for t in trees.trees}


def test_registered_trees_survive_a_restart_on_the_same_record(
    basic: ServerProcess, tmp_path: Path
) -> None:
    db = tmp_path / "record.db"
    with started(serve(db, basic.address)) as first:
        with connect(first.address) as solution:
            register_greet(solution)
            solution.register_tree(
                BT.BehaviorTree("gone", BT.Task(solution.skills.noop()), tree_id="gone")
            )
            call = solution.skills.greet(name="ada", times=4, return_value_key="hello")
            tree = BT.BehaviorTree("before the restart", BT.Task(call, name="greet ada"))
            with grpc.insecure_channel(first.address) as channel:
                created = executive_pb2_grpc.ExecutiveServiceStub(channel).CreateOperation(
                    executive_pb2.CreateOperationRequest(behavior_tree=tree.proto()), timeout=30
                )
            solution.executive.delete_tree("gone")
        before = registered(first.address)
    assert set(before) == {"greet"}
    rows = sqlite3.connect(db).execute("SELECT id FROM trees ORDER BY id").fetchall()
    assert rows == [("greet",)]  # the record holds it, not only the process

    with started(serve(db, basic.address)) as second:
        after = registered(second.address)
        assert set(after) == {"greet"}
        assert after["greet"].tree == before["greet"].tree
        assert after["greet"].skill == before["greet"].skill
        assert after["greet"].register_time == before["greet"].register_time
        with connect(second.address) as solution:
            assert "greet" in solution.skills and "gone" not in solution.skills
            # Created before the restart, started after it: its call is compiled again.
            with grpc.insecure_channel(second.address) as channel:
                executive_pb2_grpc.ExecutiveServiceStub(channel).StartOperation(
                    executive_pb2.StartOperationRequest(name=created.name), timeout=30
                )
            old = solution.executive.get_operation(created.name).wait(60)
            assert old.get_value("hello.text") == "ada" and old.get_value("hello.number") == 4.0
            fresh = solution.executive.run(
                solution.skills.greet(name="bo", times=1, return_value_key="again"), timeout=60
            )
            assert fresh.get_value("again.seen") == "bo"
