"""Operation -> google.longrunning.Operation (AIP-151), and back-translation helpers."""

from __future__ import annotations

from btexec.server.failures import reason_name
from btexec.server.operations import CANCELED, FAILED, SUCCEEDED
from btexec.server.store.base import OperationRecord
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2
from google.protobuf import any_pb2, timestamp_pb2
from google.rpc import code_pb2, status_pb2


def _timestamp(seconds: float | None) -> timestamp_pb2.Timestamp | None:
    if seconds is None:
        return None
    stamp = timestamp_pb2.Timestamp()  # fields set directly: FromNanoseconds is Python code
    stamp.seconds, stamp.nanos = divmod(int(seconds * 1e9), 1_000_000_000)
    return stamp


def record_message(record: OperationRecord, with_tree: bool = True) -> operations_pb2.Operation:
    """The wire form of an operation, from its record (live or stored); without its tree
    (the field unset) when `with_tree` is False (operation_answers adds it as bytes)."""
    metadata = ex.RunMetadata(
        behavior_tree=record.tree if with_tree else None,
        state=record.state,
        create_time=_timestamp(record.create_time),
        start_time=_timestamp(record.start_time),
        end_time=_timestamp(record.end_time),
        last_sequence=record.last_sequence,
        execution=record.execution,
        creator=record.creator,
    )
    message = operations_pb2.Operation(name=f"operations/{record.operation_id}")
    message.metadata.Pack(metadata)
    message.done = record.state in (SUCCEEDED, FAILED, CANCELED)
    if record.state == SUCCEEDED:
        message.response.Pack(ex.RunResponse(blackboard_keys=record.blackboard_keys))
    elif record.state == FAILED:
        message.error.CopyFrom(failure_status(record.failure))
    elif record.state == CANCELED:
        message.error.CopyFrom(
            status_pb2.Status(code=code_pb2.CANCELLED, message="the operation was cancelled")
        )
    return message


def failure_status(failure: ex.NodeFailure | None) -> status_pb2.Status:
    if failure is None:
        return status_pb2.Status(code=code_pb2.ABORTED, message="the operation failed")
    name = f"'{failure.node_name}' " if failure.node_name else ""
    where = (
        f"node {name}(id {failure.node_id}, tree {failure.tree_id})"
        if failure.node_id
        else "the operation"
    )
    text = f"{where} failed ({reason_name(failure.failure_reason)}): {failure.failure_message}"
    detail = any_pb2.Any()
    detail.Pack(failure)
    code = code_pb2.ABORTED
    if failure.failure_reason == bt.FAILURE_REASON_RESOURCE_EXHAUSTED:
        code = code_pb2.RESOURCE_EXHAUSTED  # stopped by a budget (budget.py), not by its tree
    return status_pb2.Status(code=code, message=text, details=[detail])


__all__ = ["failure_status", "record_message"]
