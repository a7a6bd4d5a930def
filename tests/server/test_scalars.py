"""btexec.v1.scalars: the client and the executive take the same integers for a field.

A value the client accepts for a skill parameter must be one the executive accepts when a
CEL result is assigned to that field, to the last value at each end of every integer kind.
"""

from __future__ import annotations

from typing import Any

import pytest
from btexec.client.parameters import fill_parameters
from btexec.server.assignments import AssignmentError, assign, parse_path
from btexec.v1 import scalars
from google.protobuf import wrappers_pb2

WRAPPERS: list[tuple[Any, range]] = [
    (wrappers_pb2.Int32Value, scalars.INT32),
    (wrappers_pb2.Int64Value, scalars.INT64),
    (wrappers_pb2.UInt32Value, scalars.UINT32),
    (wrappers_pb2.UInt64Value, scalars.UINT64),
]


@pytest.mark.parametrize(("kind", "values"), WRAPPERS)
def test_both_sides_take_each_end_and_refuse_one_past_it(kind: Any, values: range) -> None:
    for inside in (values.start, values.stop - 1):
        message = kind()
        fill_parameters("s", message, {"value": inside})
        assert message.value == inside
        assigned = kind()
        assign(assigned, parse_path("value"), inside)
        assert assigned.value == inside
    for outside in (values.start - 1, values.stop):
        with pytest.raises(ValueError, match=rf"outside \[{values.start}, {values.stop - 1}\]"):
            fill_parameters("s", kind(), {"value": outside})
        with pytest.raises(AssignmentError, match="out of range"):
            assign(kind(), parse_path("value"), outside)


def test_every_integer_field_type_has_a_range() -> None:
    from google.protobuf.descriptor import FieldDescriptor as F

    kinds = {F.TYPE_INT32, F.TYPE_SINT32, F.TYPE_SFIXED32, F.TYPE_INT64, F.TYPE_SINT64}
    kinds |= {F.TYPE_SFIXED64, F.TYPE_UINT32, F.TYPE_FIXED32, F.TYPE_UINT64, F.TYPE_FIXED64}
    assert set(scalars.INTEGERS) == kinds
    assert scalars.bounds(scalars.UINT32) == f"[0, {2**32 - 1}]"
