"""Handlers see who is calling (`current_principal`), for the ownership checks to come."""

from __future__ import annotations

from typing import Any

import grpc
from btexec.server.security.interceptor import TokenAuthenticator, current_principal
from btexec.server.security.tokens import parse_tokens, token_digest

METHOD = "/btexec.v1.ExecutiveService/GetOperation"


async def test_the_handler_sees_the_principal_of_its_own_call() -> None:
    table = parse_tokens(
        f"viewer vera {token_digest('tv')}\nadmin ada {token_digest('ta')}\n", "tokens"
    )

    async def whoami(request: bytes, context: grpc.aio.ServicerContext[Any, Any]) -> bytes:
        principal = current_principal.get()
        return f"{principal.name}/{principal.role}".encode() if principal else b"nobody"

    handler = grpc.method_handlers_generic_handler(
        "btexec.v1.ExecutiveService", {"GetOperation": grpc.unary_unary_rpc_method_handler(whoami)}
    )
    server = grpc.aio.server(interceptors=[TokenAuthenticator(table)])
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            call: grpc.aio.UnaryUnaryMultiCallable[bytes, bytes] = channel.unary_unary(METHOD)
            answers = [
                await call(b"", metadata=[("authorization", f"Bearer {token}")], timeout=5)
                for token in ("tv", "ta", "tv")
            ]
    finally:
        await server.stop(None)
    assert answers == [b"vera/viewer", b"ada/admin", b"vera/viewer"]
