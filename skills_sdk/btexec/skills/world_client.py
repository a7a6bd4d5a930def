"""A small async WorldService client for skills, reaching the world the executive names.

    from btexec.skills.world_client import world_for

    @skill(parameters=..., returns=...)
    async def lift(params, context):
        world = world_for(context)          # the call's context.world_address
        await world.move_to(pose, timeout=...)

Every failed call raises WorldCallError, a SkillError whose code is the gRPC status code's
number and whose message names the call and carries the world's own explanation, so a skill
can let it propagate and the node's failure message reads e.g. "MoveRobot failed
(OUT_OF_RANGE): pose (1.500, 0.000, 0.900) is out of reach ...". Cancelling the skill (the
executive cancels the call) cancels the world call in flight, which stops the arm.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Sequence
from datetime import UTC, datetime
from typing import TypeVar

import grpc
from btexec.skills.context import SkillContext
from btexec.skills.errors import SkillError
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc

T = TypeVar("T")

# SkillError code when the executive passed no world address.
NO_WORLD = 1001


class WorldCallError(SkillError):
    """A WorldService call failed; `status` is the gRPC status code."""

    def __init__(self, method: str, status: grpc.StatusCode, details: str) -> None:
        super().__init__(f"{method} failed ({status.name}): {details}", code=status.value[0])
        self.method = method
        self.status = status
        self.details = details


class WorldClient:
    """WorldService on one channel. Methods return the response messages; each takes an
    optional timeout in seconds (None: no deadline)."""

    def __init__(self, address: str) -> None:
        if not address:
            raise SkillError(
                "this skill acts on the world, but its call has no world address"
                " (run the executive with its world, or point it at one with --world-address)",
                code=NO_WORLD,
            )
        self.address = address
        self._channel = grpc.aio.insecure_channel(address)
        self.stub: world_pb2_grpc.WorldServiceAsyncStub = world_pb2_grpc.WorldServiceStub(
            self._channel
        )

    async def close(self) -> None:
        await self._channel.close()

    async def _call(self, method: str, call: Awaitable[T]) -> T:
        try:
            return await call
        except grpc.aio.AioRpcError as error:
            details = error.details() or ""
            if error.code() == grpc.StatusCode.UNAVAILABLE:
                details = f"the world at {self.address} is unreachable: {details}"
            raise WorldCallError(method, error.code(), details) from None

    # ------------------------------------------------------------------ scene

    async def list_objects(self, timeout: float | None = None) -> pb.ListObjectsResponse:
        return await self._call(
            "ListObjects", self.stub.ListObjects(pb.ListObjectsRequest(), timeout=timeout)
        )

    async def get_object(self, name: str, timeout: float | None = None) -> pb.WorldObject:
        return await self._call(
            "GetObject", self.stub.GetObject(pb.GetObjectRequest(name=name), timeout=timeout)
        )

    async def info(self, timeout: float | None = None) -> pb.WorldInfo:
        return await self._call(
            "GetWorldInfo", self.stub.GetWorldInfo(pb.GetWorldInfoRequest(), timeout=timeout)
        )

    async def reset(self, seed: int, timeout: float | None = None) -> pb.ResetResponse:
        return await self._call(
            "Reset", self.stub.Reset(pb.ResetRequest(seed=seed), timeout=timeout)
        )

    async def step(self, steps: int, timeout: float | None = None) -> pb.StepResponse:
        return await self._call(
            "Step", self.stub.Step(pb.StepRequest(steps=steps), timeout=timeout)
        )

    # ------------------------------------------------------------------ robot

    async def robot_state(self, timeout: float | None = None) -> pb.RobotState:
        return await self._call(
            "GetRobotState", self.stub.GetRobotState(pb.GetRobotStateRequest(), timeout=timeout)
        )

    async def move(
        self, request: pb.MoveRobotRequest, timeout: float | None = None
    ) -> pb.MoveRobotResponse:
        return await self._call("MoveRobot", self.stub.MoveRobot(request, timeout=timeout))

    async def move_to(
        self,
        pose: pb.Pose,
        *,
        tolerance: float = 0.0,
        max_steps: int = 0,
        speed: float = 0.0,
        timeout: float | None = None,
    ) -> pb.MoveRobotResponse:
        request = pb.MoveRobotRequest(
            pose=pose, tolerance=tolerance, max_steps=max_steps, speed=speed
        )
        return await self.move(request, timeout)

    async def move_joints(
        self,
        positions: Sequence[float],
        *,
        tolerance: float = 0.0,
        max_steps: int = 0,
        speed: float = 0.0,
        timeout: float | None = None,
    ) -> pb.MoveRobotResponse:
        request = pb.MoveRobotRequest(
            joints=pb.JointPositions(positions=list(positions)),
            tolerance=tolerance,
            max_steps=max_steps,
            speed=speed,
        )
        return await self.move(request, timeout)

    async def grasp(self, force: float = 0.0, timeout: float | None = None) -> pb.GraspResponse:
        return await self._call(
            "Grasp", self.stub.Grasp(pb.GraspRequest(force=force), timeout=timeout)
        )

    async def release(self, timeout: float | None = None) -> pb.ReleaseResponse:
        return await self._call("Release", self.stub.Release(pb.ReleaseRequest(), timeout=timeout))

    async def set_motion_enabled(
        self, enabled: bool, clear_faults: bool = False, timeout: float | None = None
    ) -> pb.RobotState:
        request = pb.SetMotionEnabledRequest(enabled=enabled, clear_faults=clear_faults)
        return await self._call(
            "SetMotionEnabled", self.stub.SetMotionEnabled(request, timeout=timeout)
        )

    # ------------------------------------------------------------------ I/O

    async def read_io(self, timeout: float | None = None) -> pb.DigitalIo:
        return await self._call("ReadIo", self.stub.ReadIo(pb.ReadIoRequest(), timeout=timeout))

    async def write_outputs(
        self, values: dict[int, bool], timeout: float | None = None
    ) -> pb.DigitalIo:
        request = pb.WriteOutputsRequest(
            outputs=[pb.OutputValue(index=i, value=v) for i, v in sorted(values.items())]
        )
        return await self._call("WriteOutputs", self.stub.WriteOutputs(request, timeout=timeout))

    async def force_inputs(
        self, values: dict[int, bool | None], timeout: float | None = None
    ) -> pb.DigitalIo:
        """Force inputs (None releases one back to its wiring)."""
        request = pb.ForceInputsRequest(
            inputs=[
                pb.InputForce(index=i, value=bool(v), release=v is None)
                for i, v in sorted(values.items())
            ]
        )
        return await self._call("ForceInputs", self.stub.ForceInputs(request, timeout=timeout))

    # ------------------------------------------------------------------ cameras

    async def snapshot(
        self,
        width: int = 0,
        height: int = 0,
        camera: pb.Camera.ValueType = pb.CAMERA_UNSPECIFIED,
        timeout: float | None = None,
    ) -> pb.RenderSnapshotResponse:
        request = pb.RenderSnapshotRequest(width=width, height=height, camera=camera)
        return await self._call(
            "RenderSnapshot", self.stub.RenderSnapshot(request, timeout=timeout)
        )

    async def estimate_pose(
        self,
        name: str,
        camera: pb.Camera.ValueType = pb.CAMERA_UNSPECIFIED,
        timeout: float | None = None,
    ) -> pb.EstimatePoseResponse:
        request = pb.EstimatePoseRequest(object=name, camera=camera)
        return await self._call("EstimatePose", self.stub.EstimatePose(request, timeout=timeout))


_clients: dict[tuple[str, int], WorldClient] = {}


def world_for(context: SkillContext) -> WorldClient:
    """The client for the world of this call (one channel per address and event loop, kept
    for the life of the process). SkillError if the call names no world."""
    loop = asyncio.get_running_loop()
    key = (context.world_address, id(loop))
    client = _clients.get(key)
    if client is None:
        client = _clients[key] = WorldClient(context.world_address)
    return client


def time_left(context: SkillContext) -> float | None:
    """Seconds until the call's deadline (None without one), for a world call's timeout."""
    if context.deadline is None:
        return None
    return max((context.deadline - datetime.now(UTC)).total_seconds(), 0.001)


async def close_world_clients() -> None:
    """Close every cached client of the running event loop."""
    loop_id = id(asyncio.get_running_loop())
    for key in [k for k in _clients if k[1] == loop_id]:
        await _clients.pop(key).close()
