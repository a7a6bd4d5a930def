"""Extended status: what a failure carries, on_failure.emit_extended_status, status_match,
and the selective-recovery pattern (interpreter level; the PyBullet cell is in
test_robot_recovery.py)."""

from __future__ import annotations

from typing import Any

import pytest
from btexec.server.compiler import TreeError, compile_tree
from btexec.server.skill_failures import SkillErrorCall
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.server.conftest import Harness, transitions
from tests.server.scripted import (
    ScriptedSkills,
    cel,
    data_cel,
    fail,
    fallback,
    node,
    resolve,
    retry,
    seq,
    task,
    tree,
)

R = bt.FailureReason
S = bt.NodeState


def emit_to(n: bt.Node, key: str, wrapper: bt.ExtendedStatus | None = None) -> bt.Node:
    n.decorators.on_failure.emit_extended_status.to_blackboard_key = key
    if wrapper is not None:
        n.decorators.on_failure.emit_extended_status.extended_status.CopyFrom(wrapper)
    return n


def match(key: str, component: str = "", code: int = 0) -> bt.Condition:
    return bt.Condition(
        status_match=bt.ExtendedStatusMatch(blackboard_key=key, component=component, code=code)
    )


def status_at(op: Any, key: str) -> bt.ExtendedStatus:
    status = bt.ExtendedStatus()
    assert op.blackboard.get_any(key).Unpack(status)
    return status


def add_faulty_skill(harness: Harness, faults: list[int]) -> None:
    """'grip' fails with the next code of `faults` (a SkillError) until they run out."""

    async def grip(params: dict[str, Any]) -> dict[str, Any]:
        if faults:
            code = faults.pop(0)
            raise SkillErrorCall(
                f"skill 'grip' failed (code {code}): fault {code}", code, f"fault {code}"
            )
        return {}

    harness.skills.skills["grip"] = grip


async def test_skill_error_becomes_status_with_skill_component_and_code(harness: Harness) -> None:
    add_faulty_skill(harness, [2101])
    op = await harness.run(tree(seq(emit_to(task("grip", name="g"), "task_error"))))
    status = status_at(op, "task_error")
    assert (status.component, status.code, status.user_message) == ("grip", 2101, "fault 2101")
    assert "node" in status.debug_message and "'g'" in status.debug_message


async def test_success_leaves_key_untouched(harness: Harness) -> None:
    op = await harness.run(
        tree(
            seq(data_cel("task_error", "'before'"), emit_to(task("echo", name="ok"), "task_error"))
        )
    )
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert op.blackboard["task_error"] == "before"


@pytest.mark.parametrize(
    ("leaf", "code"),
    [
        (lambda: fail("stop"), R.FAILURE_REASON_FAIL_NODE),
        (lambda: data_cel("x", "missing_key + 1"), R.FAILURE_REASON_EXPRESSION_ERROR),
        (lambda: task("sleep", seconds=5, timeout=0.05), R.FAILURE_REASON_TIMEOUT),
    ],
)
async def test_executive_failures_have_btexec_component_and_reason_code(
    harness: Harness, leaf: Any, code: int
) -> None:
    # emitted at the Sequence: the status travels up from the leaf unchanged
    op = await harness.run(tree(emit_to(seq(leaf()), "err")))
    status = status_at(op, "err")
    assert (status.component, status.code) == ("btexec", code)
    assert status.title == R.Name(code).removeprefix("FAILURE_REASON_")  # type: ignore[arg-type]


async def test_unreachable_server_status(harness: Harness) -> None:
    from btexec.server.skill_registry import SkillCallError

    async def down(params: dict[str, Any]) -> dict[str, Any]:
        raise SkillCallError(R.FAILURE_REASON_SKILL_UNAVAILABLE, "skill server x is unreachable")

    harness.skills.skills["down"] = down
    op = await harness.run(tree(emit_to(task("down"), "err")))
    assert (status_at(op, "err").component, status_at(op, "err").code) == ("btexec", 6)


async def test_wrapping_status_has_child_as_context_and_travels_up(harness: Harness) -> None:
    add_faulty_skill(harness, [2202])
    wrapper = bt.ExtendedStatus(component="cell.pick", code=9, title="pick failed")
    inner = emit_to(task("grip", name="g"), "inner")
    op = await harness.run(tree(emit_to(seq(emit_to(seq(inner), "mid", wrapper)), "outer")))
    mid = status_at(op, "mid")
    assert (mid.component, mid.code, mid.title) == ("cell.pick", 9, "pick failed")
    assert [(c.component, c.code) for c in mid.context] == [("grip", 2202)]
    assert status_at(op, "outer") == mid  # the wrapper is what its ancestors carry


async def test_cel_reads_status_fields(harness: Harness) -> None:
    add_faulty_skill(harness, [2101])
    root = fallback(
        (None, emit_to(task("grip"), "task_error")),
        (cel("task_error.code == 2101 && task_error.component == 'grip'"), data_cel("seen", "1")),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert op.blackboard["seen"] == 1


async def test_status_match_wildcards(harness: Harness) -> None:
    add_faulty_skill(harness, [2101, 2101, 2101, 2101])
    for condition, expected in [
        (match("e", "grip", 2101), True),
        (match("e", "grip"), True),
        (match("e", code=2101), True),
        (match("e"), True),
        (match("e", "gr*", 2101), True),
        (match("e", "grip", 2202), False),
        (match("e", "other"), False),
    ]:
        add_faulty_skill(harness, [2101])
        root = fallback((None, emit_to(task("grip"), "e")), (condition, data_cel("hit", "true")))
        op = await harness.run(tree(root))
        assert (op.state == ex.OPERATION_STATE_SUCCEEDED) is expected, condition


async def test_status_match_on_missing_key_fails_naming_node_and_key(harness: Harness) -> None:
    root = seq(node(fail=bt.FailNode(), name="unused"))
    gated = data_cel("x", "1", name="gated")
    gated.decorators.condition.CopyFrom(match("never_written", "grip"))
    op = await harness.run(tree(seq(gated)))
    assert op.state == ex.OPERATION_STATE_FAILED
    failed = next(n for n in op.compiled.nodes() if n.name == "gated")
    assert failed.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert "'never_written' is not set" in failed.failure_message
    del root


async def test_status_match_on_wrong_type_fails(harness: Harness) -> None:
    gated = data_cel("y", "1", name="gated")
    gated.decorators.condition.CopyFrom(match("x"))
    op = await harness.run(tree(seq(data_cel("x", "3"), gated)))
    failed = next(n for n in op.compiled.nodes() if n.name == "gated")
    assert (
        "holds google.protobuf.Int64Value, not btexec.v1.ExtendedStatus" in failed.failure_message
    )


@pytest.mark.parametrize(
    ("mutate", "where"),
    [
        (
            lambda n: n.decorators.on_failure.emit_extended_status.SetInParent(),
            "root.decorators.on_failure.emit_extended_status.to_blackboard_key: missing",
        ),
        (
            lambda n: n.decorators.condition.status_match.SetInParent(),
            "root.decorators.condition.status_match.blackboard_key: missing",
        ),
    ],
)
def test_bad_fields_are_refused_at_compile_time(mutate: Any, where: str) -> None:
    root = fail("x")
    mutate(root)
    with pytest.raises(TreeError) as error:
        compile_tree(tree(root), ScriptedSkills(), resolve)  # type: ignore[arg-type]
    assert str(error.value) == where


async def test_selective_recovery_pattern(harness: Harness) -> None:
    """Flowstate's test_build_selective_recovery_tree: a Retry around a Task emitting its
    status; the recovery Fallback picks by (component, code); unknown codes fail."""
    faults = [2101, 2202, 2101]
    add_faulty_skill(harness, faults)
    recovery = fallback(
        (match("task_error", "grip", 2101), data_cel("ran", "'open_and_rehome'", name="rehome")),
        (match("task_error", "grip", 2202), data_cel("ran", "'rescan'", name="rescan")),
        (None, fail("no recovery for this fault", name="give_up")),
    )
    root = retry(emit_to(task("grip", name="grip"), "task_error"), 5, recovery=recovery)
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert len(transitions(op, "rehome")) == 6 and len(transitions(op, "rescan")) == 3
    assert transitions(op, "give_up") == []

    add_faulty_skill(harness, [2101, 3303])
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert transitions(op, "give_up")[-1] == S.NODE_STATE_FAILED
