"""WorldService on the executive's port when the world runs as its own process.

Clients then reach the world at the executive's address whichever way it is
deployed. Every call is forwarded byte for byte (no decoding), with its deadline,
and the world's status comes back unchanged.

A world with `--tokens` gets the executive's own token (`--world-token-file`,
dialing.world_metadata), not the caller's: the caller's token belongs to the executive's
token file, which the world does not share, and the executive has already checked the
caller's role for this world RPC (roles.py), so the world only needs to know the call comes
through the executive. Forwarding callers' tokens would hand each one to another server
and make every user a principal of the world too.
"""

from __future__ import annotations

from typing import Any

import grpc
from btexec.server.security.dialing import dial, world_metadata
from btexec.v1 import world_pb2

SERVICE = world_pb2.DESCRIPTOR.services_by_name["WorldService"].full_name
PREFIX = f"/{SERVICE}/"


class WorldProxy(grpc.GenericRpcHandler):
    def __init__(self, address: str) -> None:
        self.address = address
        self.channel = dial(address)  # TLS when --skill-tls-ca is given

    def service(self, handler_call_details: grpc.HandlerCallDetails) -> Any:
        method = handler_call_details.method
        if not method.startswith(PREFIX):
            return None
        call: grpc.aio.UnaryUnaryMultiCallable[bytes, bytes] = self.channel.unary_unary(method)

        async def forward(request: bytes, context: grpc.aio.ServicerContext[Any, Any]) -> bytes:
            try:
                reply: bytes = await call(
                    request, timeout=context.time_remaining(), metadata=world_metadata()
                )
            except grpc.aio.AioRpcError as error:
                code = error.code()
                details = error.details() or ""
                if code == grpc.StatusCode.UNAVAILABLE:
                    details = f"the world at {self.address} is unreachable: {details}"
                await context.abort(code, details)
            return reply

        return grpc.unary_unary_rpc_method_handler(forward)

    async def close(self) -> None:
        await self.channel.close()
