"""RegisterSkillServer: admin only, and an address outside the allowlist is never dialed."""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator

import grpc
import pytest
from btexec.client.credentials import Credentials
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import duration_pb2

from tests.security.conftest import Kit
from tests.support.processes import ServerProcess, executive_argv, started


@pytest.fixture
def holes() -> Iterator[tuple[socket.socket, socket.socket]]:
    """Two listening TCP sockets on loopback that count connection attempts (no gRPC)."""
    refused, allowed = socket.socket(), socket.socket()
    try:
        for hole in (refused, allowed):
            hole.bind(("127.0.0.1", 0))
            hole.listen(8)
        yield refused, allowed
    finally:
        refused.close()
        allowed.close()


def _address(hole: socket.socket) -> str:
    return f"127.0.0.1:{hole.getsockname()[1]}"


def _register(server: ServerProcess, token: str, address: str) -> grpc.RpcError:
    request = skill_pb2.RegisterSkillServerRequest(
        address=address, timeout=duration_pb2.Duration(nanos=500_000_000)
    )
    channel = Credentials(token=token).channel(server.address)
    with channel, pytest.raises(grpc.RpcError) as refused:
        skill_pb2_grpc.SkillRegistryStub(channel).RegisterSkillServer(request, timeout=10)
    return refused.value


def _pending(hole: socket.socket, wait: float) -> bool:
    """True once a connection attempt is waiting on `hole` (within `wait` seconds)."""
    readable, _, _ = select.select([hole], [], [], wait)
    return bool(readable)


def test_registration_outside_the_allowlist_is_refused_without_a_connection(
    kit: Kit, holes: tuple[socket.socket, socket.socket]
) -> None:
    refused_hole, allowed_hole = holes
    extra = [
        "--no-world",
        "--tokens",
        kit.path("tokens"),
        "--allow-skill-server",
        _address(allowed_hole),
    ]
    with started(executive_argv(extra=extra)) as server:
        denied = _register(server, kit.tokens["operator"], _address(allowed_hole))
        assert denied.code() == grpc.StatusCode.PERMISSION_DENIED
        assert "RegisterSkillServer needs the admin role" in (denied.details() or "")

        outside = _register(server, kit.tokens["admin"], _address(refused_hole))
        assert outside.code() == grpc.StatusCode.PERMISSION_DENIED
        assert "not in the executive's allowlist" in (outside.details() or "")
        for scheme in ("unix-abstract:btexec-test", "ipv4:" + _address(refused_hole)):
            assert _register(server, kit.tokens["admin"], scheme).code() == (
                grpc.StatusCode.PERMISSION_DENIED
            )

        # The allowed address is dialed (it is no gRPC server, so the registration fails):
        # that attempt shows the counting works and bounds when a stray dial would show.
        started_at = time.monotonic()
        inside = _register(server, kit.tokens["admin"], _address(allowed_hole))
        assert inside.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
        assert _pending(allowed_hole, 10.0), "the allowed address was never dialed"
        assert time.monotonic() - started_at < 10.0
        assert not _pending(refused_hole, 0.0), "a refused address was dialed"
