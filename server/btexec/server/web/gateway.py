"""The web process's one channel to the executive (grpc.aio, so the page server's loop never
blocks on a call), its stubs, and the skills' message types for rendering Any values as JSON.

A browser session's token travels as per-call `authorization` metadata; the channel itself
carries only the process's TLS settings (and its own token, if it was given one).
"""

from __future__ import annotations

import asyncio
import ipaddress
from collections.abc import Sequence

import grpc
from btexec.client.credentials import Credentials, CredentialsError
from btexec.client.tree_files import TreeFileError, descriptor_pool_for
from btexec.server.web.watching import Watching
from btexec.v1 import (
    blackboard_pb2_grpc,
    executive_pb2_grpc,
    skill_pb2,
    skill_pb2_grpc,
    world_pb2_grpc,
)
from google.protobuf import descriptor_pool

# How long one unary call may take: a loaded executive answers well within it.
CALL_TIMEOUT = 10.0
Metadata = Sequence[tuple[str, str]]


def _loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_aio_channel(address: str, credentials: Credentials) -> grpc.aio.Channel:
    """An asyncio channel with the same rules as the CLI's (a token only over TLS or loopback)."""
    host = address.rpartition(":")[0].strip("[]")
    if not host or ":" not in address:
        raise CredentialsError(f"--executive must be HOST:PORT, got {address!r}")
    if credentials.token and not credentials.tls and not _loopback(host):
        raise CredentialsError(
            f"a token is sent only over TLS or to loopback, and {address} is neither"
        )
    composite = credentials.composite()
    if composite is None:
        return grpc.aio.insecure_channel(address)
    return grpc.aio.secure_channel(address, composite)


def token_metadata(token: str | None) -> Metadata:
    return (("authorization", f"Bearer {token}"),) if token else ()


class Gateway:
    """Stubs for one executive on one aio channel."""

    def __init__(self, address: str, credentials: Credentials) -> None:
        self.address = address
        self.channel = open_aio_channel(address, credentials)
        self.executive = executive_pb2_grpc.ExecutiveServiceStub(self.channel)
        # How this connection follows operations (batches, or WatchOperation once refused).
        self.watching = Watching(self.executive)
        self.blackboard = blackboard_pb2_grpc.BlackboardServiceStub(self.channel)
        self.skills = skill_pb2_grpc.SkillRegistryStub(self.channel)
        self.world = world_pb2_grpc.WorldServiceStub(self.channel)
        self._pool: descriptor_pool.DescriptorPool | None = None
        self._pool_lock = asyncio.Lock()

    async def close(self) -> None:
        await self.channel.close(grace=0.5)

    async def pool(self, metadata: Metadata = ()) -> descriptor_pool.DescriptorPool | None:
        """The skills' message types, asked for once; None if the registry cannot say."""
        async with self._pool_lock:
            if self._pool is None:
                try:
                    listing = await self.skills.ListSkills(
                        skill_pb2.ListSkillsRequest(), metadata=metadata, timeout=CALL_TIMEOUT
                    )
                    sets = [s.file_descriptor_set for s in listing.skills]
                    self._pool = await asyncio.to_thread(descriptor_pool_for, sets)
                except (grpc.RpcError, TreeFileError):
                    return None
            return self._pool

    def forget_pool(self) -> None:
        """After a skill server registers: types may have changed."""
        self._pool = None
