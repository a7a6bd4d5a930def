"""How deep a tree may be, checked while it is built: the client refuses, before sending,
what no executive can accept.

Protobuf decodes at most 100 messages nested in each other (its default in every
language; upb's Python cannot raise it per message). A request holds the tree two
levels down, and each tree level costs 2 messages (Sequence, Parallel, Retry, Loop,
Branch) to 5 (a Selector branch's condition tree). So no request with a tree deeper
than MAX_TREE_DEPTH levels decodes, and fewer SubTree, Selector or Fallback levels do.
Without these checks protobuf itself raised a raw DecodeError while the client built
the tree (it copies messages by re-parsing them).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from btexec.client.errors import InvalidRequest
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf.message import DecodeError

MAX_TREE_DEPTH = 47
"""The deepest tree any executive accepts (its --max-depth may be lower, never higher)."""

PROTOBUF_DEPTH_LIMIT = 100


def check_depth(depth: int, label: str) -> None:
    """InvalidRequest when a node would sit deeper than MAX_TREE_DEPTH (the root is 0)."""
    if depth > MAX_TREE_DEPTH:
        raise InvalidRequest.before_sending(
            f"{label} is at depth {depth}: a tree may be at most {MAX_TREE_DEPTH} levels deep "
            "(the deepest protobuf decodes; an executive's --max-depth may be lower)"
        )


@contextlib.contextmanager
def decodable(label: str) -> Iterator[None]:
    """Turns protobuf's DecodeError for too deep a message into InvalidRequest naming it."""
    try:
        yield
    except DecodeError:
        raise InvalidRequest.before_sending(
            f"{label}: its messages nest deeper than {PROTOBUF_DEPTH_LIMIT} levels, protobuf's "
            "decoding limit (a SubTree, Selector or Fallback level takes 3 of them, a "
            "condition tree's level up to 5)"
        ) from None


def check_request(tree: bt_pb2.BehaviorTree, label: str) -> None:
    """InvalidRequest unless `tree` decodes where a request holds it (one level down).

    Condition.behavior_tree (field 1) holds a tree as deep as CreateOperationRequest does,
    so parsing the tree wrapped in one is exactly the executive's decoding."""
    data = tree.SerializeToString()
    wrapped = bytes([1 << 3 | 2]) + _varint(len(data)) + data
    with decodable(label):
        bt_pb2.Condition.FromString(wrapped)


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)
