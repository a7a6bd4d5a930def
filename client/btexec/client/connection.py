"""The stubs one executive connection shares, and unary calls with readable errors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import grpc
from btexec.client.descriptors import ProtoRegistry
from btexec.client.errors import rejected
from btexec.client.watching import Watching
from btexec.v1 import blackboard_pb2_grpc, executive_pb2_grpc

Response = TypeVar("Response")


def unary(rpc: str, method: Callable[..., Response], request: object, timeout: float) -> Response:
    """One unary call; a failure raises the client's error for its status."""
    try:
        return method(request, timeout=timeout)
    except grpc.RpcError as error:
        raise rejected(rpc, error) from None


@dataclass(frozen=True)
class Connection:
    """ExecutiveService and BlackboardService on one channel, the catalog's types, a timeout,
    and how the channel follows events (`watching`: batches or per-event, learnt once)."""

    executive: executive_pb2_grpc.ExecutiveServiceStub
    blackboard: blackboard_pb2_grpc.BlackboardServiceStub
    registry: ProtoRegistry
    rpc_timeout: float
    watching: Watching

    @classmethod
    def on(
        cls, channel: grpc.Channel, registry: ProtoRegistry, rpc_timeout: float = 30.0
    ) -> Connection:
        executive = executive_pb2_grpc.ExecutiveServiceStub(channel)
        return cls(
            executive,
            blackboard_pb2_grpc.BlackboardServiceStub(channel),
            registry,
            rpc_timeout,
            Watching(executive),
        )

    def call(self, rpc: str, method: Callable[..., Response], request: object) -> Response:
        """One unary call with the default timeout; a failure raises the client's error."""
        return unary(rpc, method, request, self.rpc_timeout)
