"""Building trees: the proto of every node kind and condition, ids, setters, bad input."""

from __future__ import annotations

import re

import pytest
from btexec.client import BT
from btexec.client.skills import Skills
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import wrappers_pb2

from .catalog import PACKAGE, catalog


@pytest.fixture(scope="module")
def skills() -> Skills:
    return catalog()


def _ids(root: bt_pb2.Node) -> list[int]:
    """The ids of one tree's nodes (not of subtrees or condition trees)."""
    from btexec.client.ids import same_tree_children

    ids, stack = [], [root]
    while stack:
        node = stack.pop()
        ids.append(node.id)
        stack.extend(reversed(list(same_tree_children(node))))
    return ids


def test_task_wraps_a_skill_instance(skills: Skills) -> None:
    echo = skills.echo(text="hi", return_value_key="greeting")
    node = BT.Task(echo, name="say hi", timeout=2.5).proto()
    assert node.WhichOneof("kind") == "task"
    call = node.task.call_behavior
    assert (call.skill_id, call.return_value_name) == ("echo", "greeting")
    assert call.parameters.type_url.endswith(f"{PACKAGE}.EchoParams")
    assert call.timeout.seconds == 2 and call.timeout.nanos == 500_000_000
    assert node.name == "say hi" and node.id == 1
    assert BT.Task(echo).name == "echo"
    assert str(BT.Task(echo).result) == "greeting"
    with pytest.raises(ValueError, match=r"a timeout is a positive number of seconds"):
        BT.Task(echo, timeout=0)
    with pytest.raises(TypeError, match=r"BT.Task takes a skill instance"):
        BT.Task("echo")  # type: ignore[arg-type]


def test_sequence_and_parallel(skills: Skills) -> None:
    sequence = BT.Sequence([skills.echo(), BT.Fail("x")], name="seq").proto()
    assert [child.WhichOneof("kind") for child in sequence.sequence.children] == ["task", "fail"]
    assert BT.Sequence().proto().WhichOneof("kind") == "sequence"  # empty is allowed
    parallel = BT.Parallel([skills.echo(), skills.echo()]).proto()
    assert parallel.parallel.failure_policy == bt_pb2.ParallelNode.FAILURE_POLICY_CANCEL_SIBLINGS
    waiting = BT.Parallel(failure_policy="WAIT_FOR_ALL").set_children(skills.echo()).proto()
    assert waiting.parallel.failure_policy == bt_pb2.ParallelNode.FAILURE_POLICY_WAIT_FOR_ALL
    assert len(waiting.parallel.children) == 1
    with pytest.raises(ValueError, match=r"failure_policy 'FIRST' is not CANCEL_SIBLINGS"):
        BT.Parallel(failure_policy="FIRST")
    with pytest.raises(TypeError, match=r"Sequence 'seq' child 1: expected a node or a skill"):
        BT.Sequence([skills.echo(), 3], name="seq")


def test_selector_branches(skills: Skills) -> None:
    selector = BT.Selector(
        branches=[
            BT.Selector.Branch(BT.Blackboard("x > 1"), skills.echo(text="big")),
            BT.Selector.Branch("true", BT.Fail("small")),
        ]
    ).proto()
    branches = selector.selector.branches
    assert [b.condition.blackboard.cel_expression for b in branches] == ["x > 1", "true"]
    assert [b.node.WhichOneof("kind") for b in branches] == ["task", "fail"]
    pairs = BT.Selector().set_branches(("a", skills.echo()), ("b", skills.echo())).proto()
    assert len(pairs.selector.branches) == 2
    with pytest.raises(TypeError, match=r"Selector branch 0: expected Selector.Branch"):
        BT.Selector().set_branches(skills.echo())  # type: ignore[arg-type]


def test_fallback_children_or_tries(skills: Skills) -> None:
    from_children = BT.Fallback([skills.echo(), BT.Fail()]).proto()
    assert [t.HasField("condition") for t in from_children.fallback.tries] == [False, False]
    with_tries = BT.Fallback(
        tries=[
            BT.Fallback.Try(BT.Blackboard("ok"), skills.echo()),
            BT.Fallback.Try(None, BT.Fail()),
        ]
    ).proto()
    first, second = with_tries.fallback.tries
    assert first.condition.blackboard.cel_expression == "ok" and not second.HasField("condition")
    with pytest.raises(ValueError, match=r"give children or tries, not both"):
        BT.Fallback([skills.echo()], tries=[BT.Fallback.Try(None, skills.echo())])


def test_retry_with_recovery_and_counter(skills: Skills) -> None:
    retry = BT.Retry(max_tries=3, child=skills.echo(), recovery=BT.Fail("r"), name="again")
    message = retry.proto().retry
    assert message.max_tries == 3
    assert message.child.WhichOneof("kind") == "task"
    assert message.recovery.WhichOneof("kind") == "fail"
    assert re.match(r"retry_counter_[0-9a-f]{32}\Z", message.retry_counter_key)
    assert str(retry.retry_counter) == message.retry_counter_key
    named = BT.Retry(retry_counter_key="tries").set_child(skills.echo()).proto().retry
    assert named.retry_counter_key == "tries" and not named.HasField("recovery")
    with pytest.raises(ValueError, match=r"Retry 'again' has no child; give it with set_child"):
        BT.Retry(name="again").proto()
    with pytest.raises(ValueError, match=r"max_tries must be an int from 0"):
        BT.Retry(max_tries=-1)


def test_loop_with_while_and_counter(skills: Skills) -> None:
    loop = BT.Loop(max_times=3, loop_counter_key="i")
    loop.set_do_child(skills.echo(number=loop.loop_counter))
    loop.set_while_condition(BT.Blackboard(f"{loop.loop_counter} < 5"))
    message = loop.proto().loop
    assert message.max_times == 3 and message.loop_counter_key == "i"
    assert getattr(message, "while").blackboard.cel_expression == "i < 5"
    assert message.do.task.call_behavior.assignments[0].cel_expression == "i"
    generated = BT.Loop(do_child=skills.echo()).proto().loop
    assert re.match(r"loop_counter_[0-9a-f]{32}\Z", generated.loop_counter_key)
    assert not generated.HasField("while") and generated.max_times == 0
    assert BT.Loop(while_condition="x").while_condition is not None
    with pytest.raises(ValueError, match=r"Loop has no do_child; give it with set_do_child"):
        BT.Loop(max_times=2).proto()


def test_branch_if_then_else(skills: Skills) -> None:
    branch = BT.Branch(
        if_condition=BT.Blackboard("has_failed"), then_child=BT.Fail(), else_child=skills.echo()
    ).proto()
    assert getattr(branch.branch, "if").blackboard.cel_expression == "has_failed"
    assert branch.branch.then.WhichOneof("kind") == "fail"
    assert getattr(branch.branch, "else").WhichOneof("kind") == "task"
    built = BT.Branch().set_if_condition("x").set_then_child(skills.echo()).proto()
    assert not built.branch.HasField("else")
    with pytest.raises(ValueError, match=r"Branch has no then_child"):
        BT.Branch(if_condition="x").proto()
    with pytest.raises(ValueError, match=r"Branch has no if_condition"):
        BT.Branch(then_child=skills.echo()).proto()


def test_data_create_from_proto_or_cel_and_remove() -> None:
    from_proto = BT.Data(blackboard_key="has_failed", proto=wrappers_pb2.BoolValue(value=True))
    write = from_proto.proto().data.create_or_update
    assert write.blackboard_key == "has_failed"
    assert write.proto.type_url == "type.googleapis.com/google.protobuf.BoolValue"
    assert str(from_proto.result) == "has_failed"
    from_cel = BT.Data(blackboard_key="n", cel_expression="1 + 2").proto().data.create_or_update
    assert from_cel.cel_expression == "1 + 2"
    remove = BT.Data(blackboard_key="n", operation=BT.Data.OperationType.REMOVE).proto()
    assert remove.data.remove.blackboard_key == "n"
    assert BT.Data(blackboard_key="n", operation="remove").operation is BT.Data.OperationType.REMOVE
    with pytest.raises(ValueError, match=r"needs exactly one of cel_expression and proto"):
        BT.Data(blackboard_key="n")
    with pytest.raises(ValueError, match=r"a REMOVE takes no cel_expression"):
        BT.Data(blackboard_key="n", operation="REMOVE", cel_expression="1")
    with pytest.raises(ValueError, match=r"BT.Data blackboard_key '' is not usable in CEL"):
        BT.Data(cel_expression="1")


def test_fail_debug_subtree(skills: Skills) -> None:
    assert BT.Fail(failure_message="boom").proto().fail.failure_message == "boom"
    assert BT.Debug(fail_on_resume=True).proto().debug.fail_on_resume
    inner = BT.BehaviorTree("inner", skills.echo(), tree_id="inner-tree")
    sub = BT.SubTree(inner).proto()
    assert sub.sub_tree.tree.name == "inner" and sub.sub_tree.tree.tree_id == "inner-tree"
    from_node = BT.SubTree(BT.Sequence([skills.echo()]), name="group").proto().sub_tree.tree
    assert from_node.name == "group" and from_node.root.WhichOneof("kind") == "sequence"
    with pytest.raises(ValueError, match=r"SubTree has no tree"):
        BT.SubTree().proto()


def test_conditions_protos(skills: Skills) -> None:
    assert BT.Blackboard("false").proto().blackboard.cel_expression == "false"
    empty_all = BT.AllOf(conditions=[]).proto()
    assert empty_all.WhichOneof("kind") == "all_of" and not empty_all.all_of.conditions
    empty_any = BT.AnyOf(conditions=[]).proto()
    assert empty_any.WhichOneof("kind") == "any_of" and not empty_any.any_of.conditions
    both = BT.AllOf(conditions=[BT.Blackboard("a"), "b"]).proto()
    assert [c.blackboard.cel_expression for c in both.all_of.conditions] == ["a", "b"]
    negated = BT.Not(condition=BT.Blackboard("a")).proto()
    assert getattr(negated, "not").blackboard.cel_expression == "a"
    for target in (skills.echo(), BT.Task(skills.echo()), BT.BehaviorTree("t", skills.echo())):
        subtree = BT.SubTreeCondition(target).proto()
        assert subtree.behavior_tree.root.task.call_behavior.skill_id == "echo"
        assert subtree.behavior_tree.tree_id
    assert (
        BT.SubTreeCondition(tree=[skills.echo(), skills.echo()])
        .proto()
        .behavior_tree.root.HasField("sequence")
    )
    with pytest.raises(TypeError, match=r"BT.Blackboard takes CEL text"):
        BT.Blackboard(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"the CEL expression is empty"):
        BT.Blackboard("")
    with pytest.raises(TypeError, match=r"AllOf takes a list of conditions, not a single one"):
        BT.AllOf(BT.Blackboard("a"))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"BT.SubTreeCondition: expected a BehaviorTree"):
        BT.SubTreeCondition(3)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"BT.Not: expected a condition"):
        BT.Not(condition=skills.echo())  # type: ignore[arg-type]


def test_decorators(skills: Skills) -> None:
    node = BT.Task(skills.echo())
    returned = node.set_decorators(
        BT.Decorators(BT.Not(condition=BT.SubTreeCondition(tree=skills.estimate_pose())))
    )
    assert returned is node
    condition = node.proto().decorators.condition
    inner = getattr(condition, "not").behavior_tree.root.task.call_behavior
    assert inner.skill_id == "estimate_pose"
    bare = BT.Fail().set_decorators("x == 0").proto()
    assert bare.decorators.condition.blackboard.cel_expression == "x == 0"
    assert not BT.Fail().set_decorators(None).proto().HasField("decorators")


def test_node_ids_unique_non_zero_and_explicit_ones_kept(skills: Skills) -> None:
    echo = skills.echo()
    tree = BT.BehaviorTree(
        "t",
        BT.Sequence(
            [
                echo,
                echo,  # one instance twice: two nodes, two ids
                BT.Fail(node_id=2),
                BT.Retry(child=BT.Loop(do_child=echo), recovery=BT.Fail()),
                BT.Branch(if_condition="x", then_child=echo, else_child=BT.Debug()),
                BT.Selector([BT.Selector.Branch("y", echo)]),
                BT.Fallback([echo]),
                BT.Parallel([echo, echo]),
            ]
        ),
    )
    root = tree.proto().root
    ids = _ids(root)
    assert len(ids) == 18
    assert len(set(ids)) == len(ids) and 0 not in ids
    assert root.sequence.children[2].id == 2
    assert root.id == 1 and root.sequence.children[0].id == 3  # numbered around explicit 2


def test_subtrees_and_condition_trees_are_their_own_id_spaces(skills: Skills) -> None:
    inner = BT.BehaviorTree("inner", BT.Sequence([skills.echo(), skills.echo()]))
    root = BT.Sequence(
        [
            BT.SubTree(inner),
            BT.SubTree(inner),  # the same tree twice: two distinct tree ids
            BT.Task(skills.echo()).set_decorators(BT.SubTreeCondition(skills.estimate_pose())),
        ]
    )
    message = BT.BehaviorTree("outer", root).proto()
    first = message.root.sequence.children[0].sub_tree.tree
    second = message.root.sequence.children[1].sub_tree.tree
    condition = message.root.sequence.children[2].decorators.condition.behavior_tree
    tree_ids = {message.tree_id, first.tree_id, second.tree_id, condition.tree_id}
    assert len(tree_ids) == 4
    assert all(re.match(r"[a-zA-Z0-9][a-zA-Z0-9_-]*\Z", tree_id) for tree_id in tree_ids)
    assert _ids(first.root) == [1, 2, 3] and _ids(second.root) == [1, 2, 3]
    assert _ids(condition.root) == [1]
    assert sorted(_ids(message.root)) == [1, 2, 3, 4]


def test_id_errors(skills: Skills) -> None:
    with pytest.raises(
        ValueError, match=r"node id 5 is used twice in tree .*: by fail 'a' and by fail 'b'"
    ):
        BT.BehaviorTree(
            "t", BT.Sequence([BT.Fail(name="a", node_id=5), BT.Fail(name="b", node_id=5)])
        ).proto()
    fixed = BT.Fail(node_id=7)
    with pytest.raises(ValueError, match=r"node id 7 is used twice"):
        BT.Sequence([fixed, fixed]).proto()
    with pytest.raises(ValueError, match=r"node_id 0 must be an int from 1 to 4294967295"):
        BT.Fail(node_id=0)
    fixed_tree = BT.BehaviorTree("f", skills.echo(), tree_id="fixed")
    with pytest.raises(ValueError, match=r"tree_id 'fixed' is used by two trees"):
        BT.Sequence([BT.SubTree(fixed_tree), BT.SubTree(fixed_tree)]).proto()
    with pytest.raises(ValueError, match=r"tree_id 'bad id' must match"):
        BT.BehaviorTree(tree_id="bad id")


def test_cycles_and_missing_roots_are_refused(skills: Skills) -> None:
    sequence = BT.Sequence(name="loopy")
    sequence.set_children(skills.echo(), sequence)
    with pytest.raises(ValueError, match=r"Sequence 'loopy' contains itself"):
        sequence.proto()
    with pytest.raises(ValueError, match=r"BehaviorTree 'empty' has no root"):
        BT.BehaviorTree("empty").proto()


def test_lists_become_sequences_at_the_root(skills: Skills) -> None:
    from btexec.client.tree import as_tree

    tree = as_tree([skills.echo(), [skills.echo(), skills.echo()]]).proto()
    assert tree.root.WhichOneof("kind") == "sequence"
    assert tree.root.sequence.children[1].WhichOneof("kind") == "sequence"
    assert as_tree(skills.echo()).proto().root.WhichOneof("kind") == "task"
    with pytest.raises(TypeError, match=r"use BT.Sequence\(\[...\]\) for a list"):
        BT.Sequence([[skills.echo()]])
