"""The world as its own process over mTLS, reached through a TLS executive with tokens."""

from __future__ import annotations

import grpc
import pytest
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc

from tests.security.conftest import Kit, bearer
from tests.support.processes import PYTHON, executive_argv, started


def test_world_over_mtls_through_the_executive(kit: Kit) -> None:
    world_argv = [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0"]
    with started([*world_argv, *kit.server_flags(mtls=True)]) as world:
        with grpc.insecure_channel(world.address) as plain, pytest.raises(grpc.RpcError) as e:
            world_pb2_grpc.WorldServiceStub(plain).GetWorldInfo(pb.GetWorldInfoRequest(), timeout=5)
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE
        extra = [
            "--world-address",
            world.address,
            *kit.server_flags(),
            "--tokens",
            kit.path("tokens"),
            "--skill-tls-ca",
            kit.path("ca.pem"),
            "--skill-tls-cert",
            kit.path("client.pem"),
            "--skill-tls-key",
            kit.path("client.key"),
        ]
        with (
            started(executive_argv(extra=extra)) as executive,
            kit.channel(executive.address) as channel,
        ):
            stub = world_pb2_grpc.WorldServiceStub(channel)
            listed = stub.ListObjects(
                pb.ListObjectsRequest(), metadata=bearer(kit.tokens["viewer"]), timeout=10
            )
            assert len(listed.objects) > 0
            with pytest.raises(grpc.RpcError) as denied:
                stub.Reset(pb.ResetRequest(), metadata=bearer(kit.tokens["operator"]), timeout=10)
            assert denied.value.code() == grpc.StatusCode.PERMISSION_DENIED
