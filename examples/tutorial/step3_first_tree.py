"""Step 3: a first tree. Read the inputs, enable the drives with them, move home."""

from __future__ import annotations

from btexec.client import BT, NodeState
from cell import robot_cell

with robot_cell() as cell:
    skills = cell.solution.skills
    inputs = skills.dio_read_input(return_value_key="inputs")
    tree = BT.Sequence(
        [
            BT.Task(inputs, name="read inputs"),
            # The parameter comes from the blackboard when the Task starts: input 0 is safety_ok.
            BT.Task(skills.enable_motion(clear_faults=inputs.result[0]), name="enable"),
            BT.Task(skills.move_joints(named_pose="home"), name="home"),
        ],
        name="start up",
    )
    operation = cell.solution.executive.run(tree)
    print(f"operation: {operation.state.name}")
    print(f"safety_ok: {operation.get_value(inputs.result[0])}")
    for _, node in operation.nodes():
        print(f"node {node.id} {node.name!r}: {NodeState(node.state).name}")
