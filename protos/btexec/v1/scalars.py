"""The protobuf integer kinds' ranges, defined once for every package that checks a value.

The client (a skill parameter given in Python), the executive's assignments (a CEL result
written into a field) and its CEL message literals all refuse an integer that does not fit
its field, and they must agree to the last value: as Python ``range`` objects the upper bound
is exclusive by construction, where two tables once disagreed (one inclusive, one not).
Check only ``int`` values with ``in`` (a float would make ``in`` walk the range).
"""

from __future__ import annotations

from google.protobuf.descriptor import FieldDescriptor

_F = FieldDescriptor

INT32 = range(-(2**31), 2**31)
INT64 = range(-(2**63), 2**63)
UINT32 = range(2**32)
UINT64 = range(2**64)
ENUM = INT32
"""An enum field holds any int32 (an open enum keeps numbers it has no name for)."""

SIGNED: dict[int, range] = {
    _F.TYPE_INT32: INT32,
    _F.TYPE_SINT32: INT32,
    _F.TYPE_SFIXED32: INT32,
    _F.TYPE_INT64: INT64,
    _F.TYPE_SINT64: INT64,
    _F.TYPE_SFIXED64: INT64,
}
"""Field type -> the values it holds, for the signed integer kinds."""

UNSIGNED: dict[int, range] = {
    _F.TYPE_UINT32: UINT32,
    _F.TYPE_FIXED32: UINT32,
    _F.TYPE_UINT64: UINT64,
    _F.TYPE_FIXED64: UINT64,
}
"""Field type -> the values it holds, for the unsigned integer kinds."""

INTEGERS: dict[int, range] = {**SIGNED, **UNSIGNED}
"""Every integer field type (not enums) -> the values it holds."""


def bounds(values: range) -> str:
    """``[low, high]`` with both ends included, for an error message."""
    return f"[{values.start}, {values.stop - 1}]"
