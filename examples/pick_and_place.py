"""The pick-and-place demo tree: every cube into the tray, driven by a behavior tree.

    .venv/bin/python examples/pick_and_place.py [--seed 0] [--out var/demo]
    .venv/bin/python examples/pick_and_place.py --executive HOST:PORT [--world HOST:PORT]
        (an executive already running with the robot skill server registered; --world when
        its world runs as its own process, otherwise the executive serves it)

For each object: estimate_pose under a Retry whose recovery moves the wrist camera above the
rough estimate while the score is not above 0.75; a Branch skips objects already in the tray;
otherwise move above, descend, grasp, lift while a Parallel reads the digital inputs, carry to
the object's slot in the tray and release, but only if input 1 (part_in_gripper) said the part
was held. Before and after snapshots are written as PNGs. `build_tree` is the reusable part.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
from btexec.client import BT, connect
from btexec.v1 import world_pb2, world_pb2_grpc

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SCORE_THRESHOLD = 0.75
LOOK_HEIGHT = 0.25  # the recovery looks from this far above the rough estimate
HOVER = 0.12  # above an object before descending to it
LIFT = 0.15
RELEASE_HEIGHT = 0.01  # a cube's bottom this far above the tray floor when let go
SLOT_SPACING = 0.065


@dataclass(frozen=True)
class Cell:
    """What the tree needs to know of the world: object names and the tray."""

    objects: tuple[str, ...]
    tray: world_pb2.Tray
    cube_size: float

    @classmethod
    def read(cls, address: str) -> Cell:
        """Ask the WorldService at address (the executive serves it on its own port)."""
        with grpc.insecure_channel(address) as channel:
            listed = world_pb2_grpc.WorldServiceStub(channel).ListObjects(
                world_pb2.ListObjectsRequest(), timeout=30
            )
        return cls(
            tuple(o.name for o in listed.objects),
            listed.tray,
            max(o.size_z for o in listed.objects),
        )

    def slot(self, index: int) -> dict[str, float]:
        """Where object `index` is let go: side by side along x across the tray's middle."""
        offset = (index - (len(self.objects) - 1) / 2) * SLOT_SPACING
        floor = self.tray.pose
        return {
            "x": floor.x + offset,
            "y": floor.y,
            "z": floor.z + self.cube_size / 2 + RELEASE_HEIGHT,
        }


def pick_and_place(skills: Any, name: str, slot: dict[str, float]) -> Any:
    """The subtree for one object."""
    key = f"estimate_{name}"
    score_ok = f"{key}.score > {SCORE_THRESHOLD}"
    estimate = skills.estimate_pose(object=name, return_value_key=key)
    seen_well = BT.Data(
        blackboard_key=f"score_{name}",
        cel_expression=f"{key}.score",
        name=f"{name}: score above {SCORE_THRESHOLD}",
    ).set_decorators(BT.Decorators(BT.Blackboard(score_ok)))
    look_closer = BT.Task(
        skills.move_to_pose(pose=estimate.result.pose, offset_z=LOOK_HEIGHT),
        name=f"{name}: look from above",
    )
    perceive = BT.Retry(
        max_tries=4,
        child=BT.Sequence([estimate, seen_well], name=f"{name}: estimate"),
        recovery=look_closer,
        name=f"{name}: perceive",
    )
    io_key = f"inputs_{name}"
    above_slot = dict(slot, z=slot["z"] + LIFT)

    def move(label: str, **params: Any) -> Any:
        return BT.Task(skills.move_to_pose(**params), name=f"{name}: {label}")

    release = BT.Task(skills.release(), name=f"{name}: release").set_decorators(
        BT.Decorators(BT.Blackboard(f"{io_key}[1] == true"))  # part_in_gripper
    )
    transfer = BT.Sequence(
        [
            move("above", pose=estimate.result.pose, offset_z=HOVER),
            move("down", pose=estimate.result.pose, offset_z=0.0),
            BT.Task(skills.grasp(), name=f"{name}: grasp"),
            BT.Parallel(
                [
                    move("lift", pose=estimate.result.pose, offset_z=LIFT),
                    BT.Task(
                        skills.dio_read_input(return_value_key=io_key),
                        name=f"{name}: read inputs",
                    ),
                ],
                name=f"{name}: lift and read inputs",
            ),
            move("over the tray", pose=above_slot),
            move("into the tray", pose=slot),
            release,
            move("back up", pose=above_slot),
        ],
        name=f"{name}: pick and place",
    )
    skip = BT.Data(
        blackboard_key=f"skipped_{name}", cel_expression="true", name=f"{name}: already in tray"
    )
    return BT.Sequence(
        [
            perceive,
            BT.Branch(
                if_condition=BT.Blackboard(f"{key}.in_tray"),
                then_child=skip,
                else_child=transfer,
                name=f"{name}: in the tray?",
            ),
        ],
        name=name,
    )


def build_tree(skills: Any, cell: Cell, snapshots: Path | None = None) -> Any:
    """The whole demo: enable motion, (snapshot), every object, home, (snapshot)."""
    inputs = skills.dio_read_input(return_value_key="inputs")
    enable = skills.enable_motion(clear_faults=inputs.result[0])  # safety_ok
    children: list[Any] = [inputs, enable]
    if snapshots is not None:
        children.append(
            BT.Task(
                skills.snapshot(path=str(snapshots / "before.png"), width=640, height=480),
                name="snapshot before",
            )
        )
    children += [pick_and_place(skills, name, cell.slot(i)) for i, name in enumerate(cell.objects)]
    children.append(BT.Task(skills.move_joints(named_pose="home"), name="home"))
    if snapshots is not None:
        children.append(
            BT.Task(
                skills.snapshot(path=str(snapshots / "after.png"), width=640, height=480),
                name="snapshot after",
            )
        )
    return BT.Sequence(children, name="pick and place")


def in_tray(obj: world_pb2.WorldObject, tray: world_pb2.Tray) -> bool:
    """Checked from the pose itself (not the world's in_tray flag)."""
    p, t = obj.pose, tray.pose
    return (
        abs(p.x - t.x) <= tray.inner_size_x / 2
        and abs(p.y - t.y) <= tray.inner_size_y / 2
        and t.z < p.z < t.z + tray.wall_height
    )


@contextlib.contextmanager
def _cell_processes(seed: int) -> Iterator[str]:
    sys.path.insert(0, str(HERE))
    from launch import executive, skill_server  # type: ignore[import-not-found]

    with (
        skill_server("robot.py") as skills_address,
        executive(skills_address, extra=["--seed", str(seed)]) as address,
    ):
        print(f"demo: plaintext on loopback ({address}), no tokens; TLS: docs/security.md")
        yield address


def run(address: str, out: Path, world: str = "") -> int:
    world = world or address
    solution = connect(address)
    cell = Cell.read(world)
    tree = build_tree(solution.skills, cell, out.resolve())
    print(f"running the pick-and-place tree on {len(cell.objects)} objects:", flush=True)
    solution.executive.run(tree, show_progress=True)
    with grpc.insecure_channel(world) as channel:
        listed = world_pb2_grpc.WorldServiceStub(channel).ListObjects(
            world_pb2.ListObjectsRequest(), timeout=30
        )
    for obj in listed.objects:
        p = obj.pose
        verdict = "in the tray" if in_tray(obj, listed.tray) else "NOT in the tray"
        print(f"{obj.name}: ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) {verdict}")
    print(f"snapshots: {out / 'before.png'}, {out / 'after.png'}")
    return 0 if all(in_tray(o, listed.tray) for o in listed.objects) else 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--executive", metavar="HOST:PORT", help="use a running executive")
    parser.add_argument(
        "--world", metavar="HOST:PORT", default="", help="the WorldService (default: --executive)"
    )
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument("--out", type=Path, default=REPO / "var" / "demo", help="snapshot folder")
    args = parser.parse_args(argv)
    if args.executive:
        return run(args.executive, args.out, args.world)
    with _cell_processes(args.seed) as address:
        return run(address, args.out)


if __name__ == "__main__":
    sys.exit(main())
