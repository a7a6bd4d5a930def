"""WorldService on the executive's port when the world runs as its own process.

Clients then reach the world at the executive's address whichever way it is
deployed. Every call is forwarded byte for byte (no decoding), with its deadline,
and the world's status comes back unchanged.
"""

from __future__ import annotations

from typing import Any

import grpc
from btexec.server.security.dialing import dial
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
                reply: bytes = await call(request, timeout=context.time_remaining())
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
