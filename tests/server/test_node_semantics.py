"""Node semantics, one test per rule of the DESIGN table (§3) and node docstrings."""

from __future__ import annotations

import asyncio

from btexec.server.operations import Operation
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import wrappers_pb2

from .conftest import Harness, transitions
from .scripted import (
    all_of,
    any_of,
    branch,
    cel,
    data_cel,
    data_proto,
    debug,
    fail,
    fallback,
    loop,
    not_,
    par,
    remove,
    retry,
    selector,
    seq,
    subtree,
    subtree_condition,
    task,
    tree,
)

S = bt.NodeState
R = bt.FailureReason


async def test_lifecycle_of_a_task_is_selected_running_succeeded(harness: Harness) -> None:
    op = await harness.run(tree(task("echo", name="only")))
    assert transitions(op, "only") == [
        S.NODE_STATE_SELECTED,
        S.NODE_STATE_RUNNING,
        S.NODE_STATE_SUCCEEDED,
    ]
    assert op.state == ex.OPERATION_STATE_SUCCEEDED


async def test_never_selected_node_stays_accepted(harness: Harness) -> None:
    op = await harness.run(tree(seq(fail(name="stop"), task("echo", name="later"))))
    later = next(n for n in op.compiled.nodes() if n.name == "later")
    assert later.state == S.NODE_STATE_ACCEPTED
    assert transitions(op, "later") == []


async def test_sequence_stops_at_first_failure_and_never_starts_later(harness: Harness) -> None:
    root = seq(
        task("echo", name="a", text="1"), task("fail", name="b"), task("echo", name="c", text="3")
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert [c["text"] for c in harness.skills.called("echo")] == ["1"]
    assert transitions(op, "c") == []
    assert op.failure is not None and op.failure.origin_name == "b"
    assert op.failure.reason == R.FAILURE_REASON_CHILD_FAILED


async def test_empty_sequence_succeeds(harness: Harness) -> None:
    op = await harness.run(tree(seq()))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED


async def run_or_hang(harness: Harness, root: bt.Node) -> Operation:
    """harness.run, where a tree that never ends is a failure (not a hung test)."""
    return await asyncio.wait_for(harness.run(tree(root)), 10)


async def test_parallel_children_run_concurrently(harness: Harness) -> None:
    # Each call returns only once all three have started: run one after another, the first
    # would wait for ever (run_or_hang fails); no clock is read.
    meeting = asyncio.Barrier(3)

    async def meet(params: dict[str, object]) -> dict[str, object]:
        await meeting.wait()
        return {}

    harness.skills.skills["meet"] = meet
    op = await run_or_hang(harness, par(task("meet"), task("meet"), task("meet")))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert len(harness.skills.called("meet")) == 3


async def test_parallel_cancel_siblings_cancels_running_sleep(harness: Harness) -> None:
    # "long" never ends by itself, and "boom" fails only once "long" is running: the tree
    # ends only if the failure cancels its sibling.
    long_running, cancelled = asyncio.Event(), []

    async def forever(params: dict[str, object]) -> dict[str, object]:
        long_running.set()
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            cancelled.append("long")
            raise
        return {}

    async def boom(params: dict[str, object]) -> dict[str, object]:
        await long_running.wait()
        return await harness.skills.skills["fail"](params)

    harness.skills.skills.update(forever=forever, boom=boom)
    op = await run_or_hang(harness, par(task("forever", name="long"), task("boom", name="boom")))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert cancelled == ["long"]
    assert transitions(op, "long")[-2:] == [S.NODE_STATE_CANCELING, S.NODE_STATE_CANCELED]


async def test_parallel_wait_for_all_lets_siblings_finish(harness: Harness) -> None:
    # "slow" returns only after "boom" has failed, so it is provably running then.
    failed = asyncio.Event()

    async def slow(params: dict[str, object]) -> dict[str, object]:
        await failed.wait()
        return {}

    async def boom(params: dict[str, object]) -> dict[str, object]:
        failed.set()
        return await harness.skills.skills["fail"](params)

    harness.skills.skills.update(slow=slow, boom=boom)
    root = par(
        task("slow", name="slow"),
        task("boom", name="boom"),
        policy=bt.ParallelNode.FailurePolicy.FAILURE_POLICY_WAIT_FOR_ALL,
    )
    op = await run_or_hang(harness, root)
    assert op.state == ex.OPERATION_STATE_FAILED
    assert transitions(op, "slow")[-1] == S.NODE_STATE_SUCCEEDED
    assert harness.skills.cancelled == []
    assert op.failure is not None and op.failure.origin_name == "boom"


async def test_selector_runs_first_true_branch_without_fall_through(harness: Harness) -> None:
    root = selector(
        (cel("false"), task("echo", name="x", text="x")),
        (cel("true"), task("fail", name="chosen")),
        (cel("true"), task("echo", name="y", text="y")),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert harness.skills.called("echo") == []


async def test_selector_with_no_true_condition_fails(harness: Harness) -> None:
    root = selector((cel("false"), task("echo")), (any_of(), task("echo")), name="sel")
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert op.failure is not None and op.failure.reason == R.FAILURE_REASON_NO_BRANCH_SELECTED
    assert harness.skills.calls == []


async def test_fallback_succeeds_at_first_success(harness: Harness) -> None:
    root = fallback(
        (None, task("fail", name="f1")),
        (cel("false"), task("echo", name="skipped")),
        (None, task("echo", name="ok", text="ok")),
        (None, task("echo", name="never", text="never")),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["text"] for c in harness.skills.called("echo")] == ["ok"]
    assert transitions(op, "skipped") == []


async def test_fallback_fails_when_all_tries_fail(harness: Harness) -> None:
    op = await harness.run(tree(fallback((None, task("fail")), (None, fail("second")))))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert op.failure is not None and "second" in op.failure.origin_message


async def test_retry_succeeds_on_third_try_with_counter_0_1_2(harness: Harness) -> None:
    body = seq(data_cel("seen", "counter"), task("fail_n_times", tag="t", n=2))
    record = seq(data_cel("seen_copy", "counter"), name="record")
    root = retry(body, max_tries=3, key="counter", recovery=record)
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert len(harness.skills.called("fail_n_times")) == 3
    # The counter the child saw on each try: 0, 1, 2 (the last value stays in 'seen').
    assert op.blackboard["seen"] == 2
    assert "counter" not in op.blackboard  # removed when the Retry ended


async def test_retry_counter_sequence_is_observed_per_try(harness: Harness) -> None:
    seen: list[int] = []

    async def observe(params: dict[str, object]) -> dict[str, object]:
        seen.append(int(params["c"]))  # type: ignore[call-overload]
        raise_ = len(seen) < 3
        if raise_:
            from btexec.server.skill_registry import SkillCallError

            raise SkillCallError(R.FAILURE_REASON_SKILL_ERROR, "not yet")
        return {}

    harness.skills.skills["observe"] = observe
    root = retry(task("observe", assign={"c": "counter"}), max_tries=3, key="counter")
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert seen == [0, 1, 2]


async def test_retry_exhausted_fails(harness: Harness) -> None:
    op = await harness.run(tree(retry(task("fail_n_times", tag="x", n=5), max_tries=2)))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert len(harness.skills.called("fail_n_times")) == 2


async def test_failing_recovery_fails_the_retry_at_once(harness: Harness) -> None:
    root = retry(task("fail_n_times", tag="r", n=1), max_tries=5, recovery=fail("no recovery"))
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert len(harness.skills.called("fail_n_times")) == 1
    root_node = op.compiled.root
    assert root_node.failure_reason == R.FAILURE_REASON_RECOVERY_FAILED


async def test_loop_while_is_evaluated_before_the_first_iteration(harness: Harness) -> None:
    op = await harness.run(tree(loop(task("echo", name="body"), while_=cel("false"))))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert harness.skills.calls == []


async def test_loop_max_times_runs_exactly_that_many_times(harness: Harness) -> None:
    op = await harness.run(tree(loop(task("echo", assign={"i": "i"}), max_times=3, key="i")))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["i"] for c in harness.skills.called("echo")] == [0, 1, 2]
    assert "i" not in op.blackboard


async def test_loop_while_sees_current_counter_starting_at_zero(harness: Harness) -> None:
    root = loop(task("echo", assign={"i": "n"}), while_=cel("n < 2"), key="n")
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["i"] for c in harness.skills.called("echo")] == [0, 1]


async def test_loop_without_limits_runs_until_do_fails(harness: Harness) -> None:
    root = loop(seq(task("echo", assign={"i": "k"}), branch(cel("k == 2"), fail("stop"))), key="k")
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert [c["i"] for c in harness.skills.called("echo")] == [0, 1, 2]


async def test_branch_then_else_and_missing_else(harness: Harness) -> None:
    root = seq(
        branch(cel("true"), task("echo", text="then1"), task("echo", text="else1")),
        branch(cel("false"), task("echo", text="then2"), task("echo", text="else2")),
        branch(cel("false"), task("echo", text="then3")),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["text"] for c in harness.skills.called("echo")] == ["then1", "else2"]


async def test_data_writes_and_removes(harness: Harness) -> None:
    root = seq(
        data_proto("flag", wrappers_pb2.BoolValue(value=True)),
        data_cel("n", "1 + 2"),
        data_cel("gone", "'x'"),
        remove("gone"),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert bool(op.blackboard["flag"]) is True
    assert op.blackboard["n"] == 3
    assert "gone" not in op.blackboard


async def test_fail_node_fails_with_its_message(harness: Harness) -> None:
    op = await harness.run(tree(fail("not today", name="f")))
    assert op.failure is not None
    assert op.failure.reason == R.FAILURE_REASON_FAIL_NODE
    assert op.failure.message == "not today"


async def test_subtree_runs_with_its_own_id_space(harness: Harness) -> None:
    inner = task("echo", name="inner", id=1)
    root = seq(subtree(inner, tree_id="sub"), id=1)
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    inner_events = [e for e in op.log.records if e.node_name == "inner"]
    assert {e.tree_id for e in inner_events} == {"sub"}


async def test_decorator_false_fails_with_failed_condition_and_skill_never_called(
    harness: Harness,
) -> None:
    op = await harness.run(tree(task("echo", name="guarded", condition=cel("false"))))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert harness.skills.calls == []
    node = op.compiled.root
    assert node.state == S.NODE_STATE_FAILED
    assert node.failure_reason == R.FAILURE_REASON_FAILED_CONDITION
    assert transitions(op, "guarded") == [
        S.NODE_STATE_SELECTED,
        S.NODE_STATE_EVALUATING_CONDITION,
        S.NODE_STATE_FAILED,
    ]


async def test_compound_conditions_empty_rules(harness: Harness) -> None:
    root = seq(
        task("echo", text="all", condition=all_of()),
        branch(any_of(), task("echo", text="any")),
        task("echo", text="not", condition=not_(any_of())),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["text"] for c in harness.skills.called("echo")] == ["all", "not"]


async def test_any_of_stops_at_first_true(harness: Harness) -> None:
    probe = subtree_condition(task("echo", text="probe"))
    root = branch(any_of(cel("true"), probe), task("echo", text="then"))
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["text"] for c in harness.skills.called("echo")] == ["then"]


async def test_subtree_condition_true_iff_subtree_succeeds(harness: Harness) -> None:
    root = seq(
        branch(subtree_condition(task("fail")), task("echo", text="a"), task("echo", text="b")),
        branch(subtree_condition(task("echo", text="probe")), task("echo", text="c")),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [c["text"] for c in harness.skills.called("echo")] == ["b", "probe", "c"]


async def test_cel_condition_over_a_skill_result(harness: Harness) -> None:
    root = seq(
        task("echo", key="r", score=0.9),
        branch(cel("r.score > 0.75"), task("echo", text="high"), task("echo", text="low")),
    )
    op = await harness.run(tree(root))
    assert [c["text"] for c in harness.skills.called("echo")] == ["", "high"]
    assert op.state == ex.OPERATION_STATE_SUCCEEDED


async def test_two_instances_of_the_same_skill_write_two_keys(harness: Harness) -> None:
    op = await harness.run(
        tree(seq(task("echo", key="echo_1", text="a"), task("echo", key="echo_2", text="b")))
    )
    assert op.blackboard["echo_1"]["text"] == "a"
    assert op.blackboard["echo_2"]["text"] == "b"


async def test_rerun_clears_the_blackboard_first(harness: Harness) -> None:
    root = seq(
        branch(cel("has(marker.text)"), fail("blackboard was not cleared")),
        task("echo", key="marker", text="here"),
    )
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    op.blackboard.set_counter("stale", 1)
    harness.manager.start(op.id, rerun=True)
    await op.done.wait()
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert "stale" not in op.blackboard
    assert op.execution == 2


async def test_cel_error_at_run_time_fails_the_node_with_the_message(harness: Harness) -> None:
    op = await harness.run(tree(task("echo", name="g", condition=cel("missing_key.x > 1"))))
    assert op.state == ex.OPERATION_STATE_FAILED
    node = op.compiled.root
    assert node.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert "missing_key" in node.failure_message
    assert len(node.failure_message) < 300
    assert harness.skills.calls == []


async def test_debug_suspends_until_resumed(harness: Harness) -> None:
    root = seq(debug(name="dbg"), task("echo", text="after"))
    op = harness.manager.create(tree(root))
    harness.manager.start(op.id)
    for _ in range(100):
        if op.state == ex.OPERATION_STATE_SUSPENDED:
            break
        await asyncio.sleep(0)
    assert op.state == ex.OPERATION_STATE_SUSPENDED
    assert harness.skills.calls == []
    harness.manager.resume(op.id)
    await op.done.wait()
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert S.NODE_STATE_SUSPENDED in transitions(op, "dbg")


async def test_debug_fail_on_resume_fails(harness: Harness) -> None:
    op = harness.manager.create(tree(debug(fail_on_resume=True)))
    harness.manager.start(op.id)
    while op.state != ex.OPERATION_STATE_SUSPENDED:
        await asyncio.sleep(0)
    harness.manager.resume(op.id)
    await op.done.wait()
    assert op.failure is not None and op.failure.reason == R.FAILURE_REASON_FAILED_ON_RESUME


async def test_cancel_cancels_in_flight_skill_calls(harness: Harness) -> None:
    op = harness.manager.create(tree(seq(task("sleep", name="nap", seconds=10))))
    harness.manager.start(op.id)
    while not harness.skills.calls:
        await asyncio.sleep(0)
    harness.manager.cancel(op.id)
    await op.done.wait()
    assert op.state == ex.OPERATION_STATE_CANCELED
    assert harness.skills.cancelled == ["sleep"]
    assert transitions(op, "nap")[-2:] == [S.NODE_STATE_CANCELING, S.NODE_STATE_CANCELED]


async def test_task_timeout_fails_with_timeout(harness: Harness) -> None:
    op = await harness.run(tree(task("sleep", seconds=5, timeout=0.05)))
    assert op.failure is not None and op.failure.reason == R.FAILURE_REASON_TIMEOUT


async def test_assignment_of_wrong_type_fails_with_invalid_parameters(harness: Harness) -> None:
    op = await harness.run(tree(task("echo", assign={"number": "'not a number'"})))
    assert op.failure is not None
    assert op.failure.reason == R.FAILURE_REASON_INVALID_PARAMETERS
    assert "number" in op.failure.message
