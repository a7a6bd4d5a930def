"""Step 5: pick and place. Perceive the red cube, grasp it, carry it into the tray."""

from __future__ import annotations

from typing import Any

from btexec.client import BT
from btexec.v1 import world_pb2
from cell import robot_cell
from step4_perceive import perceive

HOVER = 0.12  # metres above the cube before descending to it
LIFT = 0.15  # metres to lift before carrying


def slot(tray: world_pb2.Tray, index: int, cube_size: float = 0.05) -> dict[str, float]:
    """Where the index-th cube is let go: side by side along x across the tray's floor."""
    return {
        "x": tray.pose.x + (index - 1) * 0.065,
        "y": tray.pose.y,
        "z": tray.pose.z + cube_size / 2 + 0.01,
    }


def transfer(skills: Any, obj: str, estimate: Any, place: dict[str, float]) -> Any:
    """Above the estimated pose, down, grasp, up, over the slot, down, release, up."""
    above = dict(place, z=place["z"] + LIFT)

    def move(label: str, **pose: Any) -> Any:
        return BT.Task(skills.move_to_pose(**pose), name=f"{obj}: {label}")

    return BT.Sequence(
        [
            move("above", pose=estimate.result.pose, offset_z=HOVER),
            move("down", pose=estimate.result.pose, offset_z=0.0),
            BT.Task(skills.grasp(), name=f"{obj}: grasp"),
            move("lift", pose=estimate.result.pose, offset_z=LIFT),
            move("over the tray", pose=above),
            move("into the tray", pose=place),
            BT.Task(skills.release(), name=f"{obj}: release"),
            move("back up", pose=above),
        ],
        name=f"{obj}: transfer",
    )


if __name__ == "__main__":
    with robot_cell() as cell:
        skills = cell.solution.skills
        looked, estimate = perceive(skills, "red_cube")
        tree = BT.Sequence(
            [
                BT.Task(skills.enable_motion(), name="enable"),
                looked,
                transfer(skills, "red_cube", estimate, slot(cell.tray(), 0)),
                BT.Task(skills.move_joints(named_pose="home"), name="home"),
            ],
            name="pick and place one cube",
        )
        operation = cell.solution.executive.run(tree)
        print(f"operation: {operation.state.name}")
        for obj in cell.objects():
            print(f"{obj.name}: in the tray: {obj.in_tray}")
