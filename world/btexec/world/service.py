"""WorldService over gRPC: each RPC becomes one command for the WorldActor."""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import TypeVar

import grpc  # type: ignore[import-untyped]
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc
from btexec.world.actor import WorldActor
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.scene import Scene

T = TypeVar("T")

SERVICE_NAME: str = pb.DESCRIPTOR.services_by_name["WorldService"].full_name

_CODES = {kind: getattr(grpc.StatusCode, kind.value) for kind in ErrorKind}


class WorldServicer(world_pb2_grpc.WorldServiceServicer):
    """Translates requests into Scene calls on the actor thread and WorldErrors into statuses."""

    def __init__(self, actor: WorldActor) -> None:
        self.actor = actor

    async def _call(
        self,
        context: grpc.aio.ServicerContext,
        fn: Callable[[Scene], T | Generator[None, None, T]],
        label: str,
        motion: bool = False,
        resets: bool = False,
    ) -> T:
        try:
            return await self.actor.call(fn, label, motion=motion, resets=resets)
        except WorldError as error:
            await context.abort(_CODES[error.kind], error.message)
            raise  # unreachable: abort raises

    async def ListObjects(
        self, request: pb.ListObjectsRequest, context: grpc.aio.ServicerContext
    ) -> pb.ListObjectsResponse:
        return await self._call(context, lambda s: s.list_objects(), "list objects")

    async def GetObject(
        self, request: pb.GetObjectRequest, context: grpc.aio.ServicerContext
    ) -> pb.WorldObject:
        return await self._call(context, lambda s: s.get_object(request.name), "get an object")

    async def SetObjectPose(
        self, request: pb.SetObjectPoseRequest, context: grpc.aio.ServicerContext
    ) -> pb.WorldObject:
        return await self._call(
            context,
            lambda s: s.set_object_pose(request.name, request.pose),
            f"set the pose of {request.name!r}",
            motion=True,
        )

    async def GetRobotState(
        self, request: pb.GetRobotStateRequest, context: grpc.aio.ServicerContext
    ) -> pb.RobotState:
        return await self._call(context, lambda s: s.robot_state(), "get the robot state")

    async def MoveRobot(
        self, request: pb.MoveRobotRequest, context: grpc.aio.ServicerContext
    ) -> pb.MoveRobotResponse:
        return await self._call(context, lambda s: s.move(request), "move the robot", motion=True)

    async def Grasp(
        self, request: pb.GraspRequest, context: grpc.aio.ServicerContext
    ) -> pb.GraspResponse:
        return await self._call(context, lambda s: s.grasp(request.force), "grasp", motion=True)

    async def Release(
        self, request: pb.ReleaseRequest, context: grpc.aio.ServicerContext
    ) -> pb.ReleaseResponse:
        return await self._call(context, lambda s: s.release(), "release", motion=True)

    async def SetMotionEnabled(
        self, request: pb.SetMotionEnabledRequest, context: grpc.aio.ServicerContext
    ) -> pb.RobotState:
        return await self._call(
            context,
            lambda s: s.set_motion_enabled(request.enabled, request.clear_faults),
            "set motion enabled",
        )

    async def ReadIo(
        self, request: pb.ReadIoRequest, context: grpc.aio.ServicerContext
    ) -> pb.DigitalIo:
        return await self._call(context, lambda s: s.read_io(), "read I/O")

    async def WriteOutputs(
        self, request: pb.WriteOutputsRequest, context: grpc.aio.ServicerContext
    ) -> pb.DigitalIo:
        return await self._call(
            context, lambda s: s.write_outputs(request.outputs), "write outputs"
        )

    async def ForceInputs(
        self, request: pb.ForceInputsRequest, context: grpc.aio.ServicerContext
    ) -> pb.DigitalIo:
        return await self._call(context, lambda s: s.force_inputs(request.inputs), "force inputs")

    async def Step(
        self, request: pb.StepRequest, context: grpc.aio.ServicerContext
    ) -> pb.StepResponse:
        return await self._call(context, lambda s: s.step(request.steps), "step", motion=True)

    async def Reset(
        self, request: pb.ResetRequest, context: grpc.aio.ServicerContext
    ) -> pb.ResetResponse:
        return await self._call(
            context, lambda s: s.reset(request.seed), "reset the world", resets=True
        )

    async def RenderSnapshot(
        self, request: pb.RenderSnapshotRequest, context: grpc.aio.ServicerContext
    ) -> pb.RenderSnapshotResponse:
        return await self._call(
            context,
            lambda s: s.render(request.width, request.height, request.camera),
            "render a snapshot",
        )

    async def EstimatePose(
        self, request: pb.EstimatePoseRequest, context: grpc.aio.ServicerContext
    ) -> pb.EstimatePoseResponse:
        return await self._call(
            context,
            lambda s: s.estimate_pose(request.object, request.camera),
            "estimate a pose",
        )

    async def GetWorldInfo(
        self, request: pb.GetWorldInfoRequest, context: grpc.aio.ServicerContext
    ) -> pb.WorldInfo:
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
