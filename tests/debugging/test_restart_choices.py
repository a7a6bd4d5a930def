"""Restart from a node under a Selector or Branch: the last execution's choice is replayed,
its conditions not evaluated again (issue 12); a node of a branch it did not choose is
refused naming the branch it chose."""

from __future__ import annotations

import grpc
import pytest
from btexec.v1 import behavior_tree_pb2 as bt

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, cel, seq, task, tree

from .session import Session
from .test_restart import data, flaky


def _ids(session: Session) -> dict[str, tuple[str, int]]:
    """Each named node's (tree_id, node_id), from GetOperation."""
    behavior_tree = session.metadata().behavior_tree
    found: dict[str, tuple[str, int]] = {}
    stack = [behavior_tree.root]
    while stack:
        node = stack.pop()
        found[node.name] = (behavior_tree.tree_id, node.id)
        stack.extend(node.sequence.children)
        stack.extend(branch.node for branch in node.selector.branches)
        for field in ("then", "else"):
            if node.branch.HasField(field):
                stack.append(getattr(node.branch, field))
    return found


def _selector_tree(tag: str) -> bt.BehaviorTree:
    ids = Counter()
    chosen = seq(
        ids,
        data(ids, "a1", "mode", '"changed"'),  # the branch's condition is false from here on
        flaky(ids, tag, "a2"),
        name="branch a",
    )
    other = task(ids, "noop", name="other")
    choose = bt.Node(
        id=ids(),
        name="choose",
        selector=bt.SelectorNode(
            branches=[
                bt.SelectorNode.Branch(condition=cel('mode == "a"'), node=chosen),
                bt.SelectorNode.Branch(condition=cel("true"), node=other),
            ]
        ),
    )
    return tree(
        seq(
            ids,
            data(ids, "set mode", "mode", '"a"'),
            choose,
            task(ids, "noop", name="after"),
            name="root",
        )
    )


def test_restart_under_a_selector_replays_its_last_choice(cell: Cell) -> None:
    session = Session(cell, _selector_tree("restart-selector"))
    session.start()
    assert session.until_stop()[-5:] == [
        ("a2", "FAILED"),
        ("branch a", "FAILED"),
        ("choose", "FAILED"),
        ("root", "FAILED"),
        ("op", "FAILED"),
    ]
    ids = _ids(session)
    with pytest.raises(grpc.RpcError) as refused:  # a branch the Selector did not choose
        session.restart(ids["other"])
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert (
        f"under Selector node 'choose' (id {ids['choose'][1]}) of tree '{ids['choose'][0]}', "
        f"whose last execution chose node 'branch a' (id {ids['branch a'][1]})"
    ) in str(refused.value.details())
    session.restart(ids["a2"])  # mode is "changed" now: evaluated again, branch a is false
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("set mode", "SELECTED"),
        ("set mode", "SUCCEEDED"),  # done
        ("choose", "SELECTED"),
        ("choose", "RUNNING"),
        ("branch a", "SELECTED"),  # replayed, its condition not evaluated
        ("branch a", "RUNNING"),
        ("a1", "SELECTED"),
        ("a1", "SUCCEEDED"),  # done
        ("a2", "SELECTED"),
        ("a2", "RUNNING"),
        ("a2", "SUCCEEDED"),
        ("branch a", "SUCCEEDED"),
        ("choose", "SUCCEEDED"),
        ("after", "SELECTED"),
        ("after", "RUNNING"),
        ("after", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_restart_under_a_branch_replays_then_or_else(cell: Cell) -> None:
    ids = Counter()
    then = seq(ids, data(ids, "t1", "go", "false"), flaky(ids, "restart-branch", "t2"), name="then")
    orelse = task(ids, "noop", name="else")
    branch = bt.Node(
        id=ids(),
        name="if go",
        branch=bt.BranchNode(then=then),
    )
    getattr(branch.branch, "if").CopyFrom(cel("go"))  # `if` and `else` are Python keywords
    getattr(branch.branch, "else").CopyFrom(orelse)
    session = Session(cell, tree(seq(ids, data(ids, "set go", "go", "true"), branch, name="root")))
    session.start()
    assert session.until_stop()[-1] == ("op", "FAILED")
    names = _ids(session)
    with pytest.raises(grpc.RpcError) as refused:
        session.restart(names["else"])
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "under Branch node 'if go'" in str(refused.value.details())
    assert "whose last execution chose node 'then'" in str(refused.value.details())
    session.restart(names["t2"])  # go is false now: replayed, not evaluated
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("set go", "SELECTED"),
        ("set go", "SUCCEEDED"),
        ("if go", "SELECTED"),
        ("if go", "RUNNING"),
        ("then", "SELECTED"),
        ("then", "RUNNING"),
        ("t1", "SELECTED"),
        ("t1", "SUCCEEDED"),
        ("t2", "SELECTED"),
        ("t2", "RUNNING"),
        ("t2", "SUCCEEDED"),
        ("then", "SUCCEEDED"),
        ("if go", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_restart_under_a_selector_that_chose_nothing_is_refused(cell: Cell) -> None:
    ids = Counter()
    inner = task(ids, "noop", name="inner")
    choose = bt.Node(
        id=ids(),
        name="choose",
        selector=bt.SelectorNode(
            branches=[bt.SelectorNode.Branch(condition=cel("false"), node=inner)]
        ),
    )
    session = Session(cell, tree(seq(ids, choose, name="root")))
    session.start()
    assert session.until_stop()[-1] == ("op", "FAILED")  # NO_BRANCH_SELECTED
    with pytest.raises(grpc.RpcError) as refused:
        session.restart(_ids(session)["inner"])
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "whose last execution chose no branch" in str(refused.value.details())
