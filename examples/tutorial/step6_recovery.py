"""Step 6: recover from a fault. A jammed gripper fails the grasp; the failure's status goes
to the blackboard, a recovery matched by its code opens the gripper and re-homes, and the
pick is tried again."""

from __future__ import annotations

from typing import Any

from btexec.client import BT
from cell import inject_fault, robot_cell, succeeded
from step4_perceive import perceive
from step5_pick_and_place import slot, transfer

GRIPPER_JAMMED = 2101  # a SkillError code robot.py declares (btexec skills lists them)


def recovery(skills: Any, status_key: str) -> Any:
    """The first try whose status matches runs; nothing matching fails the Retry."""
    return BT.Fallback(
        tries=[
            BT.Fallback.Try(
                BT.ExtendedStatusMatch(status_key, code=GRIPPER_JAMMED),
                BT.Sequence(
                    [BT.Task(skills.release()), BT.Task(skills.move_joints(named_pose="home"))],
                    name="recover: open and re-home",
                ),
            ),
            BT.Fallback.Try(None, BT.Fail("no recovery for this fault", name="give up")),
        ],
        name="recovery",
    )


def pick_with_recovery(skills: Any, obj: str, place: dict[str, float]) -> Any:
    """Perceive and transfer obj; on a failure, recover by its status and try again."""
    looked, estimate = perceive(skills, obj)
    pick = BT.Sequence([looked, transfer(skills, obj, estimate, place)], name=f"{obj}: pick")
    # When pick fails, its ExtendedStatus (component, code, message) goes to this key.
    status_key = f"error_{obj}"
    pick.on_failure.emit_extended_status_to(status_key)
    return BT.Retry(
        max_tries=3,
        child=pick,
        recovery=recovery(skills, status_key),
        name=f"{obj}: pick with recovery",
    )


if __name__ == "__main__":
    with robot_cell(fault_injection=True) as cell:
        skills = cell.solution.skills
        inject_fault(cell.solution, "grasp", GRIPPER_JAMMED)  # the next grasp jams
        tree = BT.Sequence(
            [
                BT.Task(skills.enable_motion(), name="enable"),
                pick_with_recovery(skills, "red_cube", slot(cell.tray(), 0)),
                BT.Task(skills.move_joints(named_pose="home"), name="home"),
            ],
            name="pick with recovery",
        )
        operation = cell.solution.executive.run(tree)
        ran = [name for name in succeeded(operation) if name.startswith("recover:")]
        status = operation.get_value(BT.BlackboardValue("error_red_cube"))
        print(f"operation: {operation.state.name}")
        print(f"the fault: {status.component} {status.code} {status.title}")
        print(f"recovered by: {', '.join(ran)}")
        for obj in cell.objects():
            print(f"{obj.name}: in the tray: {obj.in_tray}")
