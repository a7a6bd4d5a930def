"""Step 4: perceive, and retry. Estimate a cube's pose; while the estimate is poor, look
again from above it (or from the survey pose when the camera saw nothing)."""

from __future__ import annotations

from typing import Any

from btexec.client import BT
from cell import robot_cell, succeeded

THRESHOLD = 0.75  # a score above this is a pose to grasp by


def perceive(skills: Any, obj: str) -> tuple[Any, Any]:
    """A Retry that ends with a good estimate of obj on the blackboard: (node, estimate)."""
    estimate = skills.estimate_pose(object=obj, return_value_key=f"estimate_{obj}")
    # A Data node with a condition: it fails (FAILED_CONDITION) while the score is low.
    good_enough = BT.Data(
        blackboard_key=f"score_{obj}",
        cel_expression=f"estimate_{obj}.score",
        name=f"{obj}: score high enough",
    ).set_decorators(BT.Decorators(BT.Blackboard(f"estimate_{obj}.score > {THRESHOLD}")))
    look_closer = BT.Task(
        skills.move_to_pose(pose=estimate.result.pose, offset_z=0.25), name=f"{obj}: look closer"
    )
    node = BT.Retry(
        max_tries=4,
        child=BT.Sequence([BT.Task(estimate, name=f"{obj}: estimate"), good_enough]),
        # Runs between a failed try and the next: the wrist camera 25 cm above the cube, or,
        # when there is no estimate to move above (the camera saw nothing), the survey pose.
        recovery=BT.Fallback(
            tries=[
                BT.Fallback.Try(None, look_closer),
                BT.Fallback.Try(
                    None, BT.Task(skills.move_joints(named_pose="survey"), name=f"{obj}: survey")
                ),
            ],
            name=f"{obj}: move the camera",
        ),
        name=f"{obj}: perceive",
    )
    return node, estimate


if __name__ == "__main__":
    with robot_cell() as cell:
        node, estimate = perceive(cell.solution.skills, "red_cube")
        operation = cell.solution.executive.run(node)
        closer = [name for name in succeeded(operation) if name == "red_cube: look closer"]
        print(f"operation: {operation.state.name}")
        print(f"looked closer: {len(closer)} time(s)")
        score = operation.get_value(estimate.result.score)
        print(f"score above {THRESHOLD}: {score > THRESHOLD}")
