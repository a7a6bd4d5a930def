"""Request sizes the executive accepts, kept consistent with the gRPC server's own limit.

A CreateOperation request is at most --max-tree-bytes; a blackboard value at most
MAX_VALUE_BYTES. The gRPC server refuses anything larger than the largest of these plus
an envelope before parsing it (RESOURCE_EXHAUSTED "Received message larger than max");
requests between a limit and that bound are answered with INVALID_ARGUMENT naming the
limit and its flag.
"""

from __future__ import annotations

from btexec.server.operations import ErrorKind, OperationError

ENVELOPE_BYTES = 64 * 1024  # a request's own fields around its tree or value


def max_receive_bytes(max_tree_bytes: int, max_value_bytes: int) -> int:
    """The gRPC server's max_receive_message_length for these limits."""
    return max(max_tree_bytes, max_value_bytes) + ENVELOPE_BYTES


def check_tree_bytes(size: int, limit: int) -> None:
    if size > limit:
        raise OperationError(
            ErrorKind.INVALID,
            f"behavior_tree is {size} bytes serialized; the executive's limit is {limit} "
            f"(--max-tree-bytes)",
        )
