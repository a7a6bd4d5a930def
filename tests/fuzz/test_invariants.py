"""The fuzz test's checks catch what they claim to: each broken promise is reported."""

from __future__ import annotations

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2

from tests.fuzz import invariants as inv
from tests.fuzz.trees import generate, walk

NAME = "operations/x"
KNOWN = {("t", 1), ("t", 2)}


def op_event(sequence: int, state: int) -> ex.NodeStateEvent:
    return ex.NodeStateEvent(
        operation=NAME,
        sequence=sequence,
        execution=1,
        operation_state=state,  # type: ignore[arg-type]
    )


def node_event(sequence: int, node: int, old: int, new: int) -> ex.NodeStateEvent:
    reason = bt.FAILURE_REASON_FAIL_NODE if new == inv.FAILED else 0
    return ex.NodeStateEvent(
        operation=NAME,
        sequence=sequence,
        execution=1,
        tree_id="t",
        node_id=node,
        old_state=old,  # type: ignore[arg-type]
        new_state=new,  # type: ignore[arg-type]
        failure_reason=reason,  # type: ignore[arg-type]
    )


def good_run() -> list[ex.NodeStateEvent]:
    return [
        op_event(1, inv.OP_RUNNING),
        node_event(2, 1, inv.ACCEPTED, inv.SELECTED),
        node_event(3, 1, inv.SELECTED, inv.RUNNING),
        node_event(4, 1, inv.RUNNING, inv.SUCCEEDED),
        op_event(5, inv.OP_SUCCEEDED),
    ]


def check(events: list[ex.NodeStateEvent]) -> list[str]:
    return inv.check_events(events, NAME, 1, 1, inv.OP_ACCEPTED, KNOWN)[0]


def test_a_clean_run_has_no_problems() -> None:
    problems, nodes, final = inv.check_events(good_run(), NAME, 1, 1, inv.OP_ACCEPTED, KNOWN)
    assert problems == [] and nodes == {("t", 1): inv.SUCCEEDED} and final == inv.OP_SUCCEEDED


def test_a_gap_a_second_terminal_and_a_missing_terminal_are_reported() -> None:
    events = good_run()
    del events[2]
    assert any("sequence gap" in p for p in check(events))
    assert any("2 terminal" in p for p in check([*good_run(), op_event(6, inv.OP_FAILED)]))
    assert any("0 terminal" in p for p in check(good_run()[:-1]))


def test_illegal_and_inconsistent_transitions_are_reported() -> None:
    events = good_run()
    events[3] = node_event(4, 1, inv.RUNNING, inv.ACCEPTED)
    assert any("not a legal transition" in p for p in check(events))
    events = good_run()
    events[3] = node_event(4, 1, inv.CANCELING, inv.CANCELED)
    assert any("last event left it RUNNING" in p for p in check(events))
    events = good_run()
    events[3] = node_event(4, 9, inv.ACCEPTED, inv.SELECTED)
    assert any("not in the tree" in p for p in check(events))


def test_a_task_waiting_for_equipment_is_a_legal_detour_but_ends_only_through_running() -> None:
    waited = good_run()
    waited[3:4] = [
        node_event(4, 1, inv.RUNNING, inv.WAITING),
        node_event(5, 1, inv.WAITING, inv.RUNNING),
        node_event(6, 1, inv.RUNNING, inv.SUCCEEDED),
    ]
    waited[-1] = op_event(7, inv.OP_SUCCEEDED)
    assert check(waited) == []
    cancelled = [
        *good_run()[:3],
        node_event(4, 1, inv.RUNNING, inv.WAITING),
        op_event(5, inv.OP_CANCELING),
        node_event(6, 1, inv.WAITING, inv.CANCELING),
        node_event(7, 1, inv.CANCELING, inv.CANCELED),
        op_event(8, inv.OP_CANCELED),
    ]
    assert check(cancelled) == []
    skipped = [*waited[:4], node_event(5, 1, inv.WAITING, inv.SUCCEEDED)]
    assert any("WAITING -> SUCCEEDED is not a legal transition" in p for p in check(skipped))
    early = [*good_run()[:2], node_event(3, 1, inv.SELECTED, inv.WAITING)]
    assert any("SELECTED -> WAITING is not a legal transition" in p for p in check(early))


def final_operation(state: int, node_state: int) -> operations_pb2.Operation:
    tree = bt.BehaviorTree(tree_id="t", root=bt.Node(id=1, state=node_state, fail=bt.FailNode()))  # type: ignore[arg-type]
    meta = ex.RunMetadata(behavior_tree=tree, state=state, last_sequence=5, execution=1)  # type: ignore[arg-type]
    operation = operations_pb2.Operation(name=NAME, done=state in inv.OP_ENDS)
    operation.metadata.Pack(meta)
    if state == inv.OP_SUCCEEDED:
        operation.response.Pack(ex.RunResponse())
    return operation


def test_the_final_tree_must_agree_and_hold_no_running_node() -> None:
    done = final_operation(inv.OP_SUCCEEDED, inv.SUCCEEDED)
    assert inv.check_final(done, inv.OP_SUCCEEDED, 5, 1, {("t", 1): inv.SUCCEEDED}) == []
    running = final_operation(inv.OP_SUCCEEDED, inv.RUNNING)
    problems = inv.check_final(running, inv.OP_SUCCEEDED, 5, 1, {("t", 1): inv.RUNNING})
    assert any("RUNNING after the end" in p for p in problems)
    assert any("last_sequence" in p for p in inv.check_final(done, inv.OP_SUCCEEDED, 7, 1, {}))
    assert any(
        "the stream ended FAILED" in p for p in inv.check_final(done, inv.OP_FAILED, 5, 1, {})
    )


def test_cases_are_reproducible_from_seed_and_index_and_cover_every_node_kind() -> None:
    assert generate(11, 3) == generate(11, 3)
    kinds: set[str | None] = set()
    for index in range(300):
        case = generate(11, index)
        if case.tree is not None and case.tree.HasField("root"):
            kinds |= {node.WhichOneof("kind") for node, _ in walk(case.tree)}
    assert {f.name for f in bt.Node.DESCRIPTOR.oneofs_by_name["kind"].fields} <= kinds
