"""The answer about a live operation, without copying its tree into the answer.

`record_message` builds RunMetadata(behavior_tree=tree), which copies the whole tree, and
then packs it, which serializes it: for a 100,000-node tree 66 ms and 33 ms more, on the
event loop. Protobuf's wire format lets a message field be written on its own and put next
to the others (a length-delimited field 1), so the tree is serialized once, straight into
the answer, and everything else is built as before.
"""

from __future__ import annotations

from btexec.server.services.messages import record_message
from btexec.server.store.base import OperationRecord
from btexec.v1 import executive_pb2
from google.longrunning import operations_pb2


def _varint(value: int) -> bytes:
    """Protobuf's base-128 varint."""
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


_TREE_FIELD = executive_pb2.RunMetadata.DESCRIPTOR.fields_by_name["behavior_tree"].number
_TREE_TAG = _varint(_TREE_FIELD << 3 | 2)  # wire type 2: length-delimited


def operation_answer(record: OperationRecord) -> operations_pb2.Operation:
    """record_message(record), with the tree serialized into the metadata only once."""
    # No tree at all (None leaves the field unset): the bytes are then record_message's own,
    # field 1 first as protobuf writes it, and answers compare equal byte for byte.
    message = record_message(record, with_tree=False)
    tree = record.tree.SerializeToString()
    message.metadata.value = _TREE_TAG + _varint(len(tree)) + tree + message.metadata.value
    return message
