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

How the world is reached is the skill server's own setting, never the call's: the executive
sends only the world's address. `--world-tls-ca` (TLS, with `--world-tls-cert`/`--world-tls-key`
for a world that requires client certificates) and a bearer token of the skill server's own
principal (`--world-token-file`, or env BTEXEC_SKILLS_WORLD_TOKEN), so a skill server is a
principal of its own in the executive's token file (an operator can move the robot) and can
be revoked there. A token is sent only over TLS or to a loopback world (docs/security.md).
"""

from __future__ import annotations

import argparse
import asyncio
import os
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, TypedDict, TypeVar, Unpack

import grpc
from btexec.skills import tokens
from btexec.skills.context import SkillContext
from btexec.skills.errors import SkillError
from btexec.skills.tls import TlsConfigError, channel_credentials, is_loopback
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc

T = TypeVar("T")

# SkillError code when the executive passed no world address.
NO_WORLD = 1001
# SkillError code when the world cannot be dialed as configured (a token to a plaintext world).
WORLD_ACCESS = 1002
ENV = "BTEXEC_SKILLS_WORLD_"


@dataclass(frozen=True)
class WorldAccess:
    """How this skill server reaches the world: TLS trusting `ca` (with a client certificate
    when `cert`/`key` are set) and a bearer token; all empty: plaintext, no token."""

    ca: str = ""
    cert: str = ""
    key: str = ""
    token: str = ""

    def __repr__(self) -> str:  # never show the token
        token = "set" if self.token else "none"
        return f"WorldAccess(ca={self.ca!r}, cert={self.cert!r}, token={token})"

    def credentials(self) -> grpc.ChannelCredentials | None:
        """TLS channel credentials, None for plaintext; TlsConfigError naming a bad file."""
        if (self.cert or self.key) and not self.ca:
            raise TlsConfigError("--world-tls-cert/--world-tls-key need --world-tls-ca")
        return channel_credentials(self.ca, self.cert, self.key) if self.ca else None

    def metadata(self) -> tuple[tuple[str, str], ...]:
        return (("authorization", f"Bearer {self.token}"),) if self.token else ()


_access = WorldAccess()
_credentials: grpc.ChannelCredentials | None = None


def configure(access: WorldAccess) -> None:
    """How every world channel of this process is opened from now on (read the files now,
    so a bad one stops the skill server at start with one line)."""
    global _access, _credentials
    _credentials = access.credentials()
    _access = access
    _clients.clear()


def read_token(path: str) -> str:
    """The token in a file (its first non-comment line); TlsConfigError naming the file
    (the skill server's start reports TlsConfigError as its one line)."""
    try:
        return tokens.read_token(path, "--world-token-file")
    except tokens.TokenFileError as error:
        raise TlsConfigError(str(error)) from None


def add_world_flags(parser: argparse.ArgumentParser) -> None:
    """--world-tls-ca, --world-tls-cert, --world-tls-key, --world-token-file, each with a
    BTEXEC_SKILLS_WORLD_ environment variable (the token itself: BTEXEC_SKILLS_WORLD_TOKEN)."""
    env = os.environ.get
    group = parser.add_argument_group("reaching the world (robot skills)")
    for flag, name, text in (
        ("--world-tls-ca", "TLS_CA", "dial the world over TLS trusting this CA"),
        ("--world-tls-cert", "TLS_CERT", "a client certificate for a world requiring one"),
        ("--world-tls-key", "TLS_KEY", "its private key"),
        (
            "--world-token-file",
            "TOKEN_FILE",
            "send the token in this file (this skill server's principal, operator role) "
            "with every world call; or the token itself in env BTEXEC_SKILLS_WORLD_TOKEN",
        ),
    ):
        group.add_argument(
            flag, default=env(ENV + name, ""), metavar="PATH", help=f"{text} (env {ENV}{name})"
        )


def access_from_args(args: argparse.Namespace) -> WorldAccess:
    """The WorldAccess of parsed add_world_flags() arguments (the token file read now)."""
    token = read_token(args.world_token_file) if args.world_token_file else ""
    return WorldAccess(
        args.world_tls_ca,
        args.world_tls_cert,
        args.world_tls_key,
        token or os.environ.get(ENV + "TOKEN", ""),
    )


class WorldCallError(SkillError):
    """A WorldService call failed; `status` is the gRPC status code."""

    def __init__(self, method: str, status: grpc.StatusCode, details: str) -> None:
        super().__init__(f"{method} failed ({status.name}): {details}", code=status.value[0])
        self.method = method
        self.status = status
        self.details = details


class MoveLimits(TypedDict, total=False):
    """How move_to and move_joints may move, once for both: MoveRobotRequest's fields of the
    same names (one left out is the proto's 0, which the world reads as its default)."""

    tolerance: float  # done within this (metres; radians for joints); 0: 0.005 m / 0.01 rad
    max_steps: int  # the step budget (1/240 s each); 0: 2400
    speed: float  # fraction of each joint's maximum velocity, in (0, 1]; 0: 1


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
        self._metadata = _access.metadata()
        if _credentials is not None:
            self._channel = grpc.aio.secure_channel(address, _credentials)
        else:
            if self._metadata and not is_loopback(address.rpartition(":")[0]):
                raise SkillError(
                    f"this skill server sends its world token only over TLS or to loopback, "
                    f"and the world at {address} is neither: start it with --world-tls-ca",
                    code=WORLD_ACCESS,
                )
            self._channel = grpc.aio.insecure_channel(address)
        self.stub: world_pb2_grpc.WorldServiceAsyncStub = world_pb2_grpc.WorldServiceStub(
            self._channel
        )

    async def close(self) -> None:
        await self._channel.close()

    async def _call(
        self,
        method: str,
        stub_method: Callable[..., Awaitable[T]],
        request: Any,
        timeout: float | None,
    ) -> T:
        try:
            return await stub_method(request, timeout=timeout, metadata=self._metadata)
        except grpc.aio.AioRpcError as error:
            details = error.details() or ""
            if error.code() == grpc.StatusCode.UNAVAILABLE:
                details = f"the world at {self.address} is unreachable: {details}"
            raise WorldCallError(method, error.code(), details) from None

    # ------------------------------------------------------------------ scene

    async def list_objects(self, timeout: float | None = None) -> pb.ListObjectsResponse:
        return await self._call(
            "ListObjects", self.stub.ListObjects, pb.ListObjectsRequest(), timeout
        )

    async def get_object(self, name: str, timeout: float | None = None) -> pb.WorldObject:
        return await self._call(
            "GetObject", self.stub.GetObject, pb.GetObjectRequest(name=name), timeout
        )

    async def info(self, timeout: float | None = None) -> pb.WorldInfo:
        return await self._call(
            "GetWorldInfo", self.stub.GetWorldInfo, pb.GetWorldInfoRequest(), timeout
        )

    async def reset(self, seed: int, timeout: float | None = None) -> pb.ResetResponse:
        return await self._call("Reset", self.stub.Reset, pb.ResetRequest(seed=seed), timeout)

    async def step(self, steps: int, timeout: float | None = None) -> pb.StepResponse:
        return await self._call("Step", self.stub.Step, pb.StepRequest(steps=steps), timeout)

    # ------------------------------------------------------------------ robot

    async def robot_state(self, timeout: float | None = None) -> pb.RobotState:
        return await self._call(
            "GetRobotState", self.stub.GetRobotState, pb.GetRobotStateRequest(), timeout
        )

    async def move(
        self, request: pb.MoveRobotRequest, timeout: float | None = None
    ) -> pb.MoveRobotResponse:
        return await self._call("MoveRobot", self.stub.MoveRobot, request, timeout)

    async def move_to(
        self, pose: pb.Pose, *, timeout: float | None = None, **limits: Unpack[MoveLimits]
    ) -> pb.MoveRobotResponse:
        """Moves the end effector to `pose` (MoveRobotRequest.pose), within `limits`."""
        return await self.move(pb.MoveRobotRequest(pose=pose, **limits), timeout)

    async def move_joints(
        self,
        positions: Sequence[float],
        *,
        timeout: float | None = None,
        **limits: Unpack[MoveLimits],
    ) -> pb.MoveRobotResponse:
        """Moves the arm's joints to `positions` (MoveRobotRequest.joints), within `limits`."""
        joints = pb.JointPositions(positions=list(positions))
        return await self.move(pb.MoveRobotRequest(joints=joints, **limits), timeout)

    async def grasp(self, force: float = 0.0, timeout: float | None = None) -> pb.GraspResponse:
        return await self._call("Grasp", self.stub.Grasp, pb.GraspRequest(force=force), timeout)

    async def release(self, timeout: float | None = None) -> pb.ReleaseResponse:
        return await self._call("Release", self.stub.Release, pb.ReleaseRequest(), timeout)

    async def set_motion_enabled(
        self, enabled: bool, clear_faults: bool = False, timeout: float | None = None
    ) -> pb.RobotState:
        request = pb.SetMotionEnabledRequest(enabled=enabled, clear_faults=clear_faults)
        return await self._call("SetMotionEnabled", self.stub.SetMotionEnabled, request, timeout)

    # ------------------------------------------------------------------ I/O

    async def read_io(self, timeout: float | None = None) -> pb.DigitalIo:
        return await self._call("ReadIo", self.stub.ReadIo, pb.ReadIoRequest(), timeout)

    async def write_outputs(
        self, values: dict[int, bool], timeout: float | None = None
    ) -> pb.DigitalIo:
        request = pb.WriteOutputsRequest(
            outputs=[pb.OutputValue(index=i, value=v) for i, v in sorted(values.items())]
        )
        return await self._call("WriteOutputs", self.stub.WriteOutputs, request, timeout)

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
        return await self._call("ForceInputs", self.stub.ForceInputs, request, timeout)

    # ------------------------------------------------------------------ cameras

    async def snapshot(
        self,
        width: int = 0,
        height: int = 0,
        camera: pb.Camera.ValueType = pb.CAMERA_UNSPECIFIED,
        timeout: float | None = None,
    ) -> pb.RenderSnapshotResponse:
        request = pb.RenderSnapshotRequest(width=width, height=height, camera=camera)
        return await self._call("RenderSnapshot", self.stub.RenderSnapshot, request, timeout)

    async def estimate_pose(
        self,
        name: str,
        camera: pb.Camera.ValueType = pb.CAMERA_UNSPECIFIED,
        timeout: float | None = None,
    ) -> pb.EstimatePoseResponse:
        request = pb.EstimatePoseRequest(object=name, camera=camera)
        return await self._call("EstimatePose", self.stub.EstimatePose, request, timeout)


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
