"""One operation's blackboard, read over BlackboardService.

A whole value comes back as its message (the skill's own class from the
catalog's pool); a part of one (``result.pose.z``) is evaluated by the
executive as CEL and comes back as plain Python.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, cast

import grpc
from btexec.client.blackboard_value import BlackboardValue, CelExpression, check_key
from btexec.client.connection import unary
from btexec.client.descriptors import ProtoRegistry
from btexec.client.errors import NotFound, Timeout, rejected
from btexec.client.parameters import WRAPPERS
from btexec.client.values import python_value
from btexec.v1 import blackboard_pb2, blackboard_pb2_grpc
from google.protobuf import any_pb2
from google.protobuf.message import Message

ValueRef = BlackboardValue | CelExpression | str


def _target(value: ValueRef) -> tuple[str | None, str | None]:
    """(key, None) for a whole value; (key or None, CEL text) for anything else."""
    if isinstance(value, BlackboardValue):
        if value.is_toplevel_value:
            return value.blackboard_key, None
        return value.blackboard_key, value.value_access_path()
    if isinstance(value, CelExpression):
        return None, value.text
    if isinstance(value, str):
        try:
            return check_key(value), None
        except ValueError:
            return None, value
    raise TypeError(
        f"expected a blackboard reference (e.g. skill.result), a key or CEL text, not "
        f"{type(value).__name__}"
    )


def _key_of(value: ValueRef, what: str) -> str:
    key, _ = _target(value)
    if key is None:
        raise ValueError(f"{what} needs a blackboard key or reference, not the expression {value}")
    return key


class Blackboard:
    """The blackboard of one operation."""

    def __init__(
        self,
        stub: blackboard_pb2_grpc.BlackboardServiceStub,
        operation: str,
        registry: ProtoRegistry,
        rpc_timeout: float,
    ) -> None:
        self._stub = stub
        self.operation = operation
        self._registry = registry
        self._rpc_timeout = rpc_timeout

    def keys(self) -> list[str]:
        """The keys present now, in order (every page of ListValues)."""
        return [value.key for value in self.values(include_values=False)]

    def values(self, include_values: bool = True) -> Iterator[blackboard_pb2.BlackboardValue]:
        """Every value (or only keys and types), in key order, fetched a page at a time."""
        token = ""
        while True:
            request = blackboard_pb2.ListValuesRequest(
                operation=self.operation, include_values=include_values, page_token=token
            )
            response = unary("ListValues", self._stub.ListValues, request, self._rpc_timeout)
            yield from response.values
            token = response.next_page_token
            if not token:
                return

    def is_available(self, value: ValueRef) -> bool:
        """Whether the value's key is on the blackboard now."""
        return _key_of(value, "is_available") in self.keys()

    def await_value(self, value: ValueRef, *, timeout: float | None = None) -> None:
        """Return once the value's key is on the blackboard; Timeout after timeout seconds."""
        key = _key_of(value, "await_value")
        request = blackboard_pb2.AwaitValueRequest(operation=self.operation, key=key)
        if timeout is not None:
            request.timeout.FromNanoseconds(round(timeout * 1e9))
        try:
            self._stub.AwaitValue(request, timeout=None if timeout is None else timeout + 5.0)
        except grpc.RpcError as error:
            failure = rejected("AwaitValue", error)
            if isinstance(failure, Timeout):
                raise Timeout(
                    f"blackboard key {key!r} of {self.operation} did not appear within {timeout} s"
                ) from None
            raise failure from None

    def get_value(self, value: ValueRef) -> Any:
        """A whole value as its message (a wrapper such as a counter's Int64Value as its
        plain value, as the reference library does); a field path or CEL text as a Python
        value. get_message(key) gives any whole value as its message."""
        key, expression = _target(value)
        if expression is None:
            assert key is not None
            message = self.get_message(key)
            if message.DESCRIPTOR.full_name in WRAPPERS:
                return cast(Any, message).value
            return message
        request = blackboard_pb2.EvaluateRequest(
            operation=self.operation, cel_expression=expression
        )
        response = unary("Evaluate", self._stub.Evaluate, request, self._rpc_timeout)
        return python_value(response.value, response.cel_type)

    def get_message(self, key: str) -> Message:
        """The value under key, unpacked into its message class."""
        request = blackboard_pb2.GetValueRequest(operation=self.operation, key=key)
        try:
            response = self._stub.GetValue(request, timeout=self._rpc_timeout)
        except grpc.RpcError as error:
            failure = rejected("GetValue", error)
            if isinstance(failure, NotFound):
                raise NotFound(
                    "GetValue",
                    failure.code,
                    f"no value under {key!r} on the blackboard of {self.operation} "
                    f"({failure.details})",
                ) from None
            raise failure from None
        return self._registry.unpack(response.value)

    def update_value(self, value: ValueRef, message: Message) -> None:
        """Write a message under the value's key (a counter write moves its node's counter)."""
        packed = message if isinstance(message, any_pb2.Any) else any_pb2.Any()
        if packed is not message:
            packed.Pack(message)
        request = blackboard_pb2.UpdateValueRequest(
            operation=self.operation, key=_key_of(value, "update_value"), value=packed
        )
        unary("UpdateValue", self._stub.UpdateValue, request, self._rpc_timeout)

    def delete_value(self, value: ValueRef) -> None:
        request = blackboard_pb2.DeleteValueRequest(
            operation=self.operation, key=_key_of(value, "delete_value")
        )
        unary("DeleteValue", self._stub.DeleteValue, request, self._rpc_timeout)
