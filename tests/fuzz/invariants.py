"""The promises every fuzzed operation must keep, as checks over what a client saw.

Each check returns a list of problems (empty when the promise holds), so one case can
report everything wrong with it at once. They know nothing of gRPC: they take the events
of one WatchOperation stream and the final Operation from GetOperation.

The node-state machine is the one in behavior_tree.proto and nodes/base.py:
ACCEPTED -> SELECTED -> (EVALUATING_CONDITION) -> RUNNING -> SUCCEEDED | FAILED, a Debug node
RUNNING <-> SUSPENDED, a Task waiting for equipment RUNNING -> WAITING -> RUNNING
(resources/binding.py; it stays WAITING while its operation is suspended), cancellation (from
any live state, WAITING included) CANCELING -> CANCELED, and a node run again by a Loop or a
Retry goes from its last end state back to SELECTED.
"""

from __future__ import annotations

from collections.abc import Sequence

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import short_name
from google.longrunning import operations_pb2
from google.rpc import code_pb2

N = bt.NodeState
ACCEPTED = N.NODE_STATE_ACCEPTED
SELECTED = N.NODE_STATE_SELECTED
EVALUATING = N.NODE_STATE_EVALUATING_CONDITION
RUNNING = N.NODE_STATE_RUNNING
SUCCEEDED = N.NODE_STATE_SUCCEEDED
FAILED = N.NODE_STATE_FAILED
SUSPENDED = N.NODE_STATE_SUSPENDED
CANCELING = N.NODE_STATE_CANCELING
CANCELED = N.NODE_STATE_CANCELED
WAITING = N.NODE_STATE_WAITING
# The ends are stated here again, not taken from btexec.v1.enums: the oracle stays independent.
NODE_ENDS = frozenset({SUCCEEDED, FAILED, CANCELED})

NODE_MOVES: dict[int, frozenset[int]] = {
    ACCEPTED: frozenset({SELECTED}),
    SELECTED: frozenset({EVALUATING, RUNNING, CANCELING}),
    EVALUATING: frozenset({RUNNING, FAILED, CANCELING}),
    RUNNING: frozenset({SUCCEEDED, FAILED, SUSPENDED, WAITING, CANCELING}),
    SUSPENDED: frozenset({RUNNING, CANCELING}),
    # A Task leaves the resource queue holding everything it asked for, or cancelled.
    WAITING: frozenset({RUNNING, CANCELING}),
    CANCELING: frozenset({CANCELED}),
    SUCCEEDED: frozenset({SELECTED}),
    FAILED: frozenset({SELECTED}),
    CANCELED: frozenset({SELECTED}),
}

OS = ex.OperationState
OP_ACCEPTED = OS.OPERATION_STATE_ACCEPTED
OP_RUNNING = OS.OPERATION_STATE_RUNNING
OP_SUSPENDED = OS.OPERATION_STATE_SUSPENDED
OP_SUSPENDING = OS.OPERATION_STATE_SUSPENDING
OP_CANCELING = OS.OPERATION_STATE_CANCELING
OP_SUCCEEDED = OS.OPERATION_STATE_SUCCEEDED
OP_FAILED = OS.OPERATION_STATE_FAILED
OP_CANCELED = OS.OPERATION_STATE_CANCELED
OP_ENDS = frozenset({OP_SUCCEEDED, OP_FAILED, OP_CANCELED})

OPERATION_MOVES: dict[int, frozenset[int]] = {
    OP_ACCEPTED: frozenset({OP_RUNNING}),
    OP_RUNNING: frozenset({OP_SUSPENDING, OP_SUSPENDED, OP_CANCELING, OP_SUCCEEDED, OP_FAILED}),
    # SUSPENDING: skill calls in flight finish (executive.proto); a tree may end meanwhile.
    OP_SUSPENDING: frozenset({OP_SUSPENDED, OP_RUNNING, OP_CANCELING, OP_SUCCEEDED, OP_FAILED}),
    # -> SUSPENDING: a Task past its node boundary before the suspension starts its call.
    OP_SUSPENDED: frozenset({OP_RUNNING, OP_SUSPENDING, OP_CANCELING, OP_FAILED}),
    # FAILED: the run was stopped for a reason of the executive's (its record or a budget).
    OP_CANCELING: frozenset({OP_CANCELED, OP_FAILED}),
    OP_SUCCEEDED: frozenset({OP_RUNNING}),  # a rerun
    OP_FAILED: frozenset({OP_RUNNING}),
    OP_CANCELED: frozenset({OP_RUNNING}),
}

NodeKey = tuple[str, int]


def node_name(state: int) -> str:
    return short_name(N, state)


def op_name(state: int) -> str:
    return short_name(OS, state)


def metadata(operation: operations_pb2.Operation) -> ex.RunMetadata:
    meta = ex.RunMetadata()
    operation.metadata.Unpack(meta)
    return meta


def tree_nodes(tree: bt.BehaviorTree) -> dict[NodeKey, bt.Node]:
    """Every node of a (rendered) tree by (tree_id, node_id), subtrees included."""
    from tests.fuzz.trees import walk

    return {(owner.tree_id, node.id): node for node, owner in walk(tree)}


def check_events(
    events: Sequence[ex.NodeStateEvent],
    name: str,
    execution: int,
    first_sequence: int,
    start_state: int,
    known: set[NodeKey],
) -> tuple[list[str], dict[NodeKey, int], int]:
    """One execution's stream: numbering, one terminal state at the end, legal moves.

    Returns (problems, last state per node, final operation state).
    """
    problems: list[str] = []
    nodes: dict[NodeKey, int] = {}
    state = start_state
    terminals = 0
    resumes = 0  # SUSPENDED/SUSPENDING -> RUNNING moves of the operation so far
    held: dict[NodeKey, int] = {}  # node -> resumes when it went SUSPENDED
    expected = first_sequence
    for position, event in enumerate(events):
        where = f"event #{position} (sequence {event.sequence})"
        if event.sequence != expected:
            problems.append(f"{where}: sequence gap, expected {expected}")
        expected = event.sequence + 1
        if event.operation != name:
            problems.append(f"{where}: operation {event.operation!r}, expected {name!r}")
        if event.execution != execution:
            problems.append(f"{where}: execution {event.execution}, expected {execution}")
        if event.HasField("blackboard"):  # a write: numbered with the rest, not a move
            if event.new_state or event.old_state or event.operation_state:
                problems.append(f"{where}: a blackboard write that also changes a state")
            continue
        if event.operation_state:
            new = event.operation_state
            if new not in OPERATION_MOVES.get(state, frozenset()):
                problems.append(f"{where}: operation {op_name(state)} -> {op_name(new)}")
            if state in (OP_SUSPENDED, OP_SUSPENDING) and new == OP_RUNNING:
                resumes += 1
            if new in OP_ENDS:
                terminals += 1
                if position != len(events) - 1:
                    problems.append(f"{where}: terminal {op_name(new)} is not the last event")
            state = new
            continue
        key = (event.tree_id, event.node_id)
        if key not in known:
            problems.append(f"{where}: node {key} is not in the tree")
        if state in OP_ENDS or state == OP_ACCEPTED:
            problems.append(f"{where}: node event while the operation is {op_name(state)}")
        if event.new_state == SELECTED and state in (OP_SUSPENDING, OP_SUSPENDED):
            problems.append(f"{where}: node {key} SELECTED while the operation is {op_name(state)}")
        old = nodes.get(key, ACCEPTED)
        if event.old_state != old:
            problems.append(
                f"{where}: node {key} old_state {node_name(event.old_state)}, "
                f"but its last event left it {node_name(old)}"
            )
        if event.new_state not in NODE_MOVES.get(event.old_state, frozenset()):
            problems.append(
                f"{where}: node {key} {node_name(event.old_state)} -> "
                f"{node_name(event.new_state)} is not a legal transition"
            )
        if event.new_state == SUSPENDED:
            held[key] = resumes
        resumed = resumes > held.get(key, resumes)
        if event.old_state == SUSPENDED and event.new_state == RUNNING and not resumed:
            # A held node goes on only once the operation was resumed (and says RUNNING).
            problems.append(f"{where}: node {key} went on before the operation was resumed")
        if event.new_state == FAILED and not event.failure_reason:
            problems.append(f"{where}: node {key} FAILED without a failure reason")
        if "inline cost" in event.failure_message:  # the loop's share, not a limit
            problems.append(f"{where}: node {key} {event.failure_message[:300]}")
        if "internal error" in event.failure_message:
            problems.append(f"{where}: node {key} {event.failure_message[:300]}")
        nodes[key] = event.new_state
    if terminals != 1:
        problems.append(f"{terminals} terminal operation states in the stream, expected 1")
    return problems, nodes, state


def check_final(
    operation: operations_pb2.Operation,
    final_state: int,
    last_sequence: int,
    execution: int,
    nodes: dict[NodeKey, int],
) -> list[str]:
    """GetOperation after the stream ended: agrees with the stream; no node left running."""
    problems: list[str] = []
    meta = metadata(operation)
    if not operation.done:
        problems.append(f"GetOperation: done is false in state {op_name(meta.state)}")
    if meta.state != final_state:
        problems.append(
            f"GetOperation: state {op_name(meta.state)}, the stream ended {op_name(final_state)}"
        )
    if meta.last_sequence != last_sequence:
        problems.append(
            f"GetOperation: last_sequence {meta.last_sequence}, the stream ended at {last_sequence}"
        )
    if meta.execution != execution:
        problems.append(f"GetOperation: execution {meta.execution}, expected {execution}")
    result = operation.WhichOneof("result")
    if meta.state == OP_SUCCEEDED and result != "response":
        problems.append(f"GetOperation: SUCCEEDED with result {result}")
    if meta.state == OP_FAILED and (result != "error" or operation.error.code == code_pb2.OK):
        problems.append(f"GetOperation: FAILED with result {result}")
    if meta.state == OP_CANCELED and operation.error.code != code_pb2.CANCELLED:
        problems.append(f"GetOperation: CANCELED with error code {operation.error.code}")
    tree = tree_nodes(meta.behavior_tree)
    for key, node in tree.items():
        state = node.state
        if state not in NODE_ENDS and state != ACCEPTED:
            problems.append(f"final tree: node {key} is {node_name(state)} after the end")
        if state != nodes.get(key, ACCEPTED):
            problems.append(
                f"final tree: node {key} is {node_name(state)}, its last event says "
                f"{node_name(nodes.get(key, ACCEPTED))}"
            )
        if state == FAILED and not node.failure_reason:
            problems.append(f"final tree: node {key} FAILED without a failure reason")
        if state != FAILED and (node.failure_reason or node.failure_message):
            problems.append(f"final tree: node {key} is {node_name(state)} with a failure set")
    root = (meta.behavior_tree.tree_id, meta.behavior_tree.root.id)
    root_state = tree[root].state if root in tree else ACCEPTED
    allowed = {
        OP_SUCCEEDED: {SUCCEEDED},
        OP_FAILED: {FAILED, CANCELED},
        OP_CANCELED: {CANCELED, ACCEPTED},
    }.get(meta.state, set())
    if root_state not in allowed:
        problems.append(
            f"final tree: root is {node_name(root_state)}, operation {op_name(meta.state)}"
        )
    if meta.state == OP_FAILED and operation.error.details:
        failure = ex.NodeFailure()
        operation.error.details[0].Unpack(failure)
        origin = (failure.tree_id, failure.node_id)
        if failure.node_id and (origin not in tree or tree[origin].state != FAILED):
            seen = node_name(tree[origin].state) if origin in tree else "missing"
            problems.append(f"GetOperation: the failure names node {origin}, which is {seen}")
    return problems
