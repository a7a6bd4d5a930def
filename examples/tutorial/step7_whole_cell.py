"""Step 7: the whole cell. Every cube into the tray, each pick with its recovery, while two
fault drills jam the gripper and blind the camera once each."""

from __future__ import annotations

from btexec.client import BT
from cell import inject_fault, robot_cell, succeeded
from step5_pick_and_place import slot
from step6_recovery import GRIPPER_JAMMED, pick_with_recovery

if __name__ == "__main__":
    with robot_cell(fault_injection=True) as cell:
        skills = cell.solution.skills
        names = [obj.name for obj in cell.objects()]
        tray = cell.tray()
        tree = BT.Sequence(
            [
                BT.Task(skills.enable_motion(), name="enable"),
                *(pick_with_recovery(skills, n, slot(tray, i)) for i, n in enumerate(names)),
                BT.Task(skills.move_joints(named_pose="home"), name="home"),
            ],
            name="pick and place with recovery",
        )
        inject_fault(cell.solution, "estimate_pose", 2202)  # OBJECT_NOT_FOUND: the first look
        inject_fault(cell.solution, "grasp", GRIPPER_JAMMED)  # and the first grasp jams
        operation = cell.solution.executive.run(tree, timeout=300)
        ran = [name for name in succeeded(operation) if name.endswith(("survey", "re-home"))]
        print(f"operation: {operation.state.name}")
        print(f"recovered by: {', '.join(ran)}")
        for obj in cell.objects():
            print(f"{obj.name}: in the tray: {obj.in_tray}")
