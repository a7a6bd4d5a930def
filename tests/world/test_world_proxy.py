"""An executive pointed at a separate world process serves WorldService on its own port too."""

from __future__ import annotations

import grpc
import pytest
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc

from tests.support.processes import BTEXEC, PYTHON, started


def test_world_calls_are_forwarded_with_their_errors() -> None:
    world_argv = [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0", "--seed", "3"]
    with started(world_argv) as world:
        executive_argv = [
            BTEXEC,
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--db",
            ":memory:",
            "--world-address",
            world.address,
        ]
        with (
            started(executive_argv) as executive,
            grpc.insecure_channel(world.address) as direct,
            grpc.insecure_channel(executive.address) as proxied,
        ):
            straight = world_pb2_grpc.WorldServiceStub(direct)
            through = world_pb2_grpc.WorldServiceStub(proxied)
            assert through.ListObjects(pb.ListObjectsRequest(), timeout=10) == straight.ListObjects(
                pb.ListObjectsRequest(), timeout=10
            )
            with pytest.raises(grpc.RpcError) as info:
                through.GetObject(pb.GetObjectRequest(name="unicorn"), timeout=10)
            assert info.value.code() == grpc.StatusCode.NOT_FOUND
            assert "unicorn" in (info.value.details() or "")
            world.stop()
            with pytest.raises(grpc.RpcError) as info:
                through.ListObjects(pb.ListObjectsRequest(), timeout=10)
            assert info.value.code() == grpc.StatusCode.UNAVAILABLE
            assert world.address in (info.value.details() or "")
