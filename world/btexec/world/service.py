"""WorldService over gRPC: each RPC becomes one command for the WorldActor."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Generator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeAlias, TypeVar

import grpc
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc
from btexec.world.actor import WorldActor
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.scene import Scene

T = TypeVar("T")

if TYPE_CHECKING:
    Context: TypeAlias = grpc.aio.ServicerContext[Any, Any]

SERVICE_NAME: str = pb.DESCRIPTOR.services_by_name["WorldService"].full_name

_CODES = {kind: getattr(grpc.StatusCode, kind.value) for kind in ErrorKind}


async def _status(context: Context, call: Awaitable[T]) -> T:
    """The call's result, or its WorldError as the matching gRPC status."""
    try:
        return await call
    except WorldError as error:
        await context.abort(_CODES[error.kind], error.message)
        raise  # unreachable: abort raises


class WorldServicer(world_pb2_grpc.WorldServiceServicer):
    """Translates requests into Scene calls on the actor thread and WorldErrors into statuses."""

    def __init__(self, actor: WorldActor) -> None:
        self.actor = actor

    async def _call(
        self, context: Context, fn: Callable[[Scene], T], label: str, resets: bool = False
    ) -> T:
        return await _status(context, self.actor.call(fn, label, resets=resets))

    async def _motion(
        self, context: Context, fn: Callable[[Scene], Generator[None, None, T]], label: str
    ) -> T:
        return await _status(context, self.actor.run_motion(fn, label))

    async def ListObjects(
        self, request: pb.ListObjectsRequest, context: Context
    ) -> pb.ListObjectsResponse:
        return await self._call(context, lambda s: s.list_objects(), "list objects")

    async def GetObject(self, request: pb.GetObjectRequest, context: Context) -> pb.WorldObject:
        return await self._call(context, lambda s: s.get_object(request.name), "get an object")

    async def SetObjectPose(
        self, request: pb.SetObjectPoseRequest, context: Context
    ) -> pb.WorldObject:
        return await self._motion(
            context,
            lambda s: s.set_object_pose(request.name, request.pose),
            f"set the pose of {request.name!r}",
        )

    async def GetRobotState(
        self, request: pb.GetRobotStateRequest, context: Context
    ) -> pb.RobotState:
        return await self._call(context, lambda s: s.robot_state(), "get the robot state")

    async def MoveRobot(
        self, request: pb.MoveRobotRequest, context: Context
    ) -> pb.MoveRobotResponse:
        return await self._motion(context, lambda s: s.move(request), "move the robot")

    async def Grasp(self, request: pb.GraspRequest, context: Context) -> pb.GraspResponse:
        return await self._motion(context, lambda s: s.grasp(request.force), "grasp")

    async def Release(self, request: pb.ReleaseRequest, context: Context) -> pb.ReleaseResponse:
        return await self._motion(context, lambda s: s.release(), "release")

    async def SetMotionEnabled(
        self, request: pb.SetMotionEnabledRequest, context: Context
    ) -> pb.RobotState:
        return await self._call(
            context,
            lambda s: s.set_motion_enabled(request.enabled, request.clear_faults),
            "set motion enabled",
        )

    async def ReadIo(self, request: pb.ReadIoRequest, context: Context) -> pb.DigitalIo:
        return await self._call(context, lambda s: s.read_io(), "read I/O")

    async def WriteOutputs(self, request: pb.WriteOutputsRequest, context: Context) -> pb.DigitalIo:
        return await self._call(
            context, lambda s: s.write_outputs(request.outputs), "write outputs"
        )

    async def ForceInputs(self, request: pb.ForceInputsRequest, context: Context) -> pb.DigitalIo:
        return await self._call(context, lambda s: s.force_inputs(request.inputs), "force inputs")

    async def Step(self, request: pb.StepRequest, context: Context) -> pb.StepResponse:
        return await self._motion(context, lambda s: s.step(request.steps), "step")

    async def Reset(self, request: pb.ResetRequest, context: Context) -> pb.ResetResponse:
        return await self._call(
            context, lambda s: s.reset(request.seed), "reset the world", resets=True
        )

    async def RenderSnapshot(
        self, request: pb.RenderSnapshotRequest, context: Context
    ) -> pb.RenderSnapshotResponse:
        return await self._call(
            context,
            lambda s: s.render(request.width, request.height, request.camera),
            "render a snapshot",
        )

    async def EstimatePose(
        self, request: pb.EstimatePoseRequest, context: Context
    ) -> pb.EstimatePoseResponse:
        return await self._call(
            context,
            lambda s: s.estimate_pose(request.object, request.camera),
            "estimate a pose",
        )

    async def GetWorldInfo(self, request: pb.GetWorldInfoRequest, context: Context) -> pb.WorldInfo:
        return await self._call(context, lambda s: s.info(), "get world info")


@dataclass
class WorldHandle:
    """A world served on someone's grpc.aio server. `service_name` is for reflection and health;
    `actor` gives in-process access (e.g. stepping statistics)."""

    service_name: str
    actor: WorldActor

    async def close(self) -> None:
        """Stop the world thread. Stop the gRPC server first (or its calls fail UNAVAILABLE)."""
        await self.actor.close_async()


async def serve_world(
    server: grpc.aio.Server, seed: int = 0, realtime_factor: float = 0.0
) -> WorldHandle:
    """Build the world (on its own thread) and add WorldService to server; call before
    `server.start()`."""
    actor = WorldActor(seed, realtime_factor)
    await actor.start_async()
    world_pb2_grpc.add_WorldServiceServicer_to_server(WorldServicer(actor), server)
    return WorldHandle(SERVICE_NAME, actor)
