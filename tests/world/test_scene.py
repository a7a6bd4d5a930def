"""The Scene on its own (no thread, no gRPC): determinism, moves, gripper, I/O, images."""

from __future__ import annotations

import math
import zlib

import pytest
from btexec.v1 import world_pb2 as pb
from btexec.world import ErrorKind, Scene, WorldError, run_to_end
from btexec.world.png import decode_png_size
from btexec.world.scene import HOME, TABLE_TOP

from tests.world.conftest import pose, poses


def move(scene: Scene, x: float, y: float, z: float, **kwargs: object) -> pb.MoveRobotResponse:
    request = pb.MoveRobotRequest(pose=pose(x, y, z), **kwargs)  # type: ignore[arg-type]
    return run_to_end(scene.move(request))


def pick(scene: Scene, name: str) -> pb.GraspResponse:
    target = scene.get_object(name).pose
    move(scene, target.x, target.y, target.z + 0.12)
    move(scene, target.x, target.y, target.z)
    grasped = run_to_end(scene.grasp(0))
    move(scene, target.x, target.y, target.z + 0.15)
    return grasped


def place_in_tray(scene: Scene, dx: float = 0.0) -> pb.ReleaseResponse:
    tray = scene.list_objects().tray.pose
    move(scene, tray.x + dx, tray.y, TABLE_TOP + 0.2)
    move(scene, tray.x + dx, tray.y, TABLE_TOP + 0.06)
    return run_to_end(scene.release())


def check(error: pytest.ExceptionInfo[WorldError], kind: ErrorKind, *fragments: str) -> None:
    assert error.value.kind is kind, error.value
    for fragment in fragments:
        assert fragment in error.value.message, error.value.message


# ----------------------------------------------------------------------- seeds and reset


def test_same_seed_gives_bit_identical_scene_and_a_new_seed_another() -> None:
    first, second = Scene(5), Scene(5)
    try:
        assert poses(first) == poses(second)
        first.reset(6)
        assert poses(first) != poses(second)
        first.reset(5)
        assert poses(first) == poses(second)
    finally:
        first.close()
        second.close()


def test_same_seed_and_same_calls_give_bit_identical_final_poses(scene: Scene) -> None:
    def run() -> tuple[dict[str, bytes], bytes]:
        scene.reset(3)
        pick(scene, "green_cube")
        place_in_tray(scene)
        estimate = scene.estimate_pose("red_cube", pb.CAMERA_UNSPECIFIED)
        return poses(scene), estimate.SerializeToString()

    assert run() == run()


def test_reset_restores_robot_io_and_statistics(scene: Scene) -> None:
    move(scene, 0.5, 0.0, 0.9)
    scene.write_outputs([pb.OutputValue(index=2, value=True)])
    scene.set_motion_enabled(False, False)
    scene.reset(0)
    state = scene.robot_state()
    assert [j.position for j in state.joints] == pytest.approx(HOME, abs=1e-3)
    assert state.motion_enabled and not state.held_object and not state.fault
    assert not any(scene.read_io().outputs)
    assert scene.info().seed == 0


def test_reset_rejects_a_negative_seed(scene: Scene) -> None:
    with pytest.raises(WorldError) as error:
        scene.reset(-1)
    check(error, ErrorKind.INVALID_ARGUMENT, "seed")


# ----------------------------------------------------------------------- moves


def test_reachable_cartesian_move_ends_within_tolerance(scene: Scene) -> None:
    target = (0.5, -0.1, 0.85)
    before = scene.info().step_count
    result = move(scene, *target)
    assert result.position_error <= 0.005
    ee = scene.robot_state().end_effector
    assert math.dist((ee.x, ee.y, ee.z), target) <= 0.005
    # Pointing down (the default orientation): the gripper's z axis is -z in the world.
    assert abs(ee.orientation.x) == pytest.approx(1.0, abs=0.01)
    assert result.steps == scene.info().step_count - before > 0


def test_move_with_an_explicit_orientation_reaches_it(scene: Scene) -> None:
    # Down, turned 45 degrees about the world z axis.
    half = math.pi / 8
    down_yawed = pb.Quaternion(x=math.cos(half), y=math.sin(half), z=0.0, w=0.0)
    request = pb.MoveRobotRequest(pose=pb.Pose(x=0.45, y=0.1, z=0.8, orientation=down_yawed))
    result = run_to_end(scene.move(request))
    assert result.position_error <= 0.005 and result.orientation_error <= 0.05


def test_unreachable_pose_fails_at_once_without_moving(scene: Scene) -> None:
    before = scene.info().step_count
    with pytest.raises(WorldError) as error:
        move(scene, 1.4, 0.0, 0.9)
    check(error, ErrorKind.OUT_OF_RANGE, "out of reach", "(1.400, 0.000, 0.900)")
    assert scene.info().step_count == before


def test_a_pose_below_the_table_is_out_of_range(scene: Scene) -> None:
    with pytest.raises(WorldError) as error:
        move(scene, 0.5, 0.0, 0.3)
    check(error, ErrorKind.OUT_OF_RANGE, "below the table top")


@pytest.mark.parametrize(
    ("request_", "fragment"),
    [
        (pb.MoveRobotRequest(), "needs a target"),
        (pb.MoveRobotRequest(pose=pose(math.nan, 0, 0.9)), "not finite"),
        (
            pb.MoveRobotRequest(pose=pb.Pose(x=0.5, z=0.9, orientation=pb.Quaternion(x=0.5))),
            "not a unit quaternion",
        ),
        (pb.MoveRobotRequest(pose=pose(0.5, 0, 0.9), speed=1.5), "speed"),
        (pb.MoveRobotRequest(pose=pose(0.5, 0, 0.9), max_steps=10**6), "max_steps"),
        (pb.MoveRobotRequest(joints=pb.JointPositions(positions=[0.0] * 6)), "7 values"),
    ],
)
def test_malformed_moves_name_the_field(
    scene: Scene, request_: pb.MoveRobotRequest, fragment: str
) -> None:
    with pytest.raises(WorldError) as error:
        run_to_end(scene.move(request_))
    check(error, ErrorKind.INVALID_ARGUMENT, fragment)


def test_step_budget_exhausted_is_a_clear_failure_and_latches_a_fault(scene: Scene) -> None:
    with pytest.raises(WorldError) as error:
        move(scene, 0.3, 0.3, 0.8, max_steps=16)
    check(error, ErrorKind.ABORTED, "step budget exhausted", "16 steps", "cm")
    state = scene.robot_state()
    assert "step budget exhausted" in state.fault
    # The fault does not block motion; clearing it empties it.
    move(scene, 0.3, 0.3, 0.8)
    assert scene.set_motion_enabled(True, clear_faults=True).fault == ""


def test_joint_move_reaches_the_target(scene: Scene) -> None:
    target = [0.3, -0.2, 0.1, -2.0, 0.0, 1.9, 0.5]
    result = run_to_end(scene.move(pb.MoveRobotRequest(joints=pb.JointPositions(positions=target))))
    assert result.orientation_error <= 0.01
    assert [j.position for j in scene.robot_state().joints] == pytest.approx(target, abs=0.01)


def test_joint_target_outside_the_limits_names_the_joint(scene: Scene) -> None:
    target = [0.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0]  # joint 4 only goes up to 0
    with pytest.raises(WorldError) as error:
        run_to_end(scene.move(pb.MoveRobotRequest(joints=pb.JointPositions(positions=target))))
    check(error, ErrorKind.OUT_OF_RANGE, "joints.positions[3]", "panda_joint4")


def test_a_cancelled_move_stops_and_holds_where_it_was(scene: Scene) -> None:
    motion = scene.move(pb.MoveRobotRequest(pose=pose(0.3, 0.35, 0.8), speed=0.2))
    for _ in range(20):
        next(motion)
    motion.close()
    stopped = scene.robot_state().end_effector
    run_to_end(scene.step(240))
    held = scene.robot_state().end_effector
    assert math.dist((stopped.x, stopped.y, stopped.z), (held.x, held.y, held.z)) < 0.005
    assert math.dist((held.x, held.y, held.z), (0.3, 0.35, 0.8)) > 0.05


def test_disabled_motion_refuses_moves_until_enabled(scene: Scene) -> None:
    scene.set_motion_enabled(False, False)
    with pytest.raises(WorldError) as error:
        move(scene, 0.5, 0.0, 0.9)
    check(error, ErrorKind.FAILED_PRECONDITION, "motion is disabled")
    scene.set_motion_enabled(True, False)
    move(scene, 0.5, 0.0, 0.9)


# ----------------------------------------------------------------------- gripper


def test_grasp_attaches_the_object_and_release_drops_it_into_the_tray(scene: Scene) -> None:
    grasped = pick(scene, "red_cube")
    assert grasped.object.name == "red_cube" and grasped.state.held_object == "red_cube"
    lifted = scene.get_object("red_cube")
    assert lifted.held and lifted.pose.z > TABLE_TOP + 0.1
    assert scene.read_io().inputs[1].value  # part_in_gripper
    released = place_in_tray(scene)
    assert released.object.name == "red_cube" and released.object.in_tray
    assert not released.state.held_object and released.state.gripper_opening > 0.07
    assert not scene.read_io().inputs[1].value
    assert not scene.get_object("red_cube").held


def test_grasp_with_nothing_between_the_fingers_fails_clearly(scene: Scene) -> None:
    move(scene, 0.3, 0.3, 0.8)
    with pytest.raises(WorldError) as error:
        run_to_end(scene.grasp(0))
    check(error, ErrorKind.FAILED_PRECONDITION, "closed on nothing", "nearest object")
    assert scene.robot_state().held_object == ""


def test_grasp_while_holding_is_refused(scene: Scene) -> None:
    pick(scene, "blue_cube")
    with pytest.raises(WorldError) as error:
        run_to_end(scene.grasp(0))
    check(error, ErrorKind.FAILED_PRECONDITION, "already holding 'blue_cube'")


def test_release_with_nothing_held_just_opens(scene: Scene) -> None:
    assert not run_to_end(scene.release()).HasField("object")


def test_all_parts_in_tray_input_follows_the_objects(scene: Scene) -> None:
    tray = scene.list_objects().tray.pose
    assert not scene.read_io().inputs[3].value
    for i, name in enumerate(["red_cube", "green_cube", "blue_cube"]):
        placed = run_to_end(
            scene.set_object_pose(name, pose(tray.x - 0.06 + 0.06 * i, tray.y, tray.z + 0.03))
        )
        assert placed.in_tray
    assert scene.read_io().inputs[3].value


# ----------------------------------------------------------------------- digital I/O


def test_io_bank_reads_writes_and_forces(scene: Scene) -> None:
    io = scene.read_io()
    assert [i.name for i in io.inputs][:4] == [
        "safety_ok",
        "part_in_gripper",
        "tray_present",
        "all_parts_in_tray",
    ]
    assert [i.value for i in io.inputs] == [True, False, True, False, False, False, False, False]
    assert scene.write_outputs([pb.OutputValue(index=7, value=True)]).outputs[7]
    forced = scene.force_inputs([pb.InputForce(index=5, value=True)])
    assert forced.inputs[5].value and forced.inputs[5].forced
    released = scene.force_inputs([pb.InputForce(index=5, release=True)])
    assert not released.inputs[5].value and not released.inputs[5].forced


def test_io_indexes_out_of_range_are_rejected(scene: Scene) -> None:
    with pytest.raises(WorldError) as error:
        scene.write_outputs([pb.OutputValue(index=1), pb.OutputValue(index=8, value=True)])
    check(error, ErrorKind.INVALID_ARGUMENT, "outputs[1].index=8", "0..7")
    assert not any(scene.read_io().outputs)  # nothing was written
    with pytest.raises(WorldError) as error:
        scene.force_inputs([pb.InputForce(index=9)])
    check(error, ErrorKind.INVALID_ARGUMENT, "inputs[0].index=9")


def test_safety_input_false_blocks_and_aborts_motion(scene: Scene) -> None:
    scene.force_inputs([pb.InputForce(index=0, value=False)])
    with pytest.raises(WorldError) as error:
        move(scene, 0.5, 0.0, 0.9)
    check(error, ErrorKind.FAILED_PRECONDITION, "safety_ok")
    scene.force_inputs([pb.InputForce(index=0, release=True)])
    motion = scene.move(pb.MoveRobotRequest(pose=pose(0.3, 0.35, 0.8), speed=0.2))
    next(motion)
    scene.force_inputs([pb.InputForce(index=0, value=False)])
    with pytest.raises(WorldError) as error:
        run_to_end(motion)
    check(error, ErrorKind.ABORTED, "(safety_ok) went false")


# ----------------------------------------------------------------------- snapshots


def _png_pixels(data: bytes) -> bytes:
    """The raw scanlines of our own PNGs (one IDAT chunk)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    at, chunks = 8, {}
    while at < len(data):
        length = int.from_bytes(data[at : at + 4], "big")
        kind = data[at + 4 : at + 8]
        body = data[at + 8 : at + 8 + length]
        assert zlib.crc32(kind + body) == int.from_bytes(data[at + 8 + length : at + 12 + length])
        chunks[kind] = body
        at += 12 + length
    assert set(chunks) == {b"IHDR", b"IDAT", b"IEND"}
    return zlib.decompress(chunks[b"IDAT"])


def test_snapshot_is_a_valid_png_that_changes_when_the_robot_moves(scene: Scene) -> None:
    before = scene.render(0, 0, pb.CAMERA_UNSPECIFIED)
    assert (before.width, before.height, before.camera) == (320, 240, pb.CAMERA_SCENE)
    assert decode_png_size(before.png) == (320, 240)
    raw = _png_pixels(before.png)
    assert len(raw) == 240 * (1 + 320 * 3)
    assert len(set(raw)) > 50  # an image, not a flat colour
    move(scene, 0.3, 0.35, 0.8)
    after = scene.render(0, 0, pb.CAMERA_SCENE)
    changed = sum(a != b for a, b in zip(raw, _png_pixels(after.png), strict=True))
    assert changed > 1000


def test_snapshot_sizes_and_cameras(scene: Scene) -> None:
    for camera in (pb.CAMERA_TOP, pb.CAMERA_WRIST):
        image = scene.render(64, 48, camera)
        assert decode_png_size(image.png) == (64, 48) and image.camera == camera
    with pytest.raises(WorldError) as error:
        scene.render(4000, 10, pb.CAMERA_SCENE)
    check(error, ErrorKind.INVALID_ARGUMENT, "4000x10")
    with pytest.raises(WorldError) as error:
        scene.render(0, 0, 42)  # type: ignore[arg-type]
    check(error, ErrorKind.INVALID_ARGUMENT, "camera")


# ----------------------------------------------------------------------- perception


def test_estimate_is_near_the_truth_and_scores_high_from_straight_above(scene: Scene) -> None:
    truth = scene.get_object("red_cube").pose
    move(scene, truth.x, truth.y, truth.z + 0.25)
    estimate = scene.estimate_pose("red_cube", pb.CAMERA_WRIST)
    assert estimate.score > 0.9 and estimate.visible_fraction == 1.0
    assert math.dist((estimate.pose.x, estimate.pose.y), (truth.x, truth.y)) < 0.01
    assert (estimate.pose.x, estimate.pose.y) != (truth.x, truth.y)  # there is noise


def test_score_drops_off_the_camera_axis(scene: Scene) -> None:
    truth = scene.get_object("red_cube").pose
    move(scene, truth.x, truth.y, truth.z + 0.25)
    centred = scene.estimate_pose("red_cube", pb.CAMERA_WRIST).score
    move(scene, truth.x - 0.12, truth.y + 0.12, truth.z + 0.25)
    aside = scene.estimate_pose("red_cube", pb.CAMERA_WRIST)
    assert aside.view_factor < 0.75 and aside.score < centred
    move(scene, 0.3, 0.4, 0.8)
    away = scene.estimate_pose("red_cube", pb.CAMERA_WRIST)
    assert away.score == 0.0 and away.view_factor == 0.0


def test_score_drops_when_the_object_is_occluded(scene: Scene) -> None:
    truth = scene.get_object("red_cube").pose
    clear = scene.estimate_pose("red_cube", pb.CAMERA_TOP)
    assert clear.visible_fraction == 1.0
    # The arm's hand right above the cube hides it from the top camera.
    move(scene, truth.x, truth.y, truth.z + 0.12)
    hidden = scene.estimate_pose("red_cube", pb.CAMERA_TOP)
    assert hidden.visible_fraction < 0.5 and hidden.score < clear.score


def test_estimating_an_unknown_object_fails_naming_the_known_ones(scene: Scene) -> None:
    with pytest.raises(WorldError) as error:
        scene.estimate_pose("connector", pb.CAMERA_UNSPECIFIED)
    check(error, ErrorKind.NOT_FOUND, "'connector'", "red_cube", "blue_cube")
