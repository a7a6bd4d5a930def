"""ListValues a page at a time: one operation's blackboard can hold many large values,
and one answer holding them all took seconds and hundreds of megabytes.

Keys come in order; the page token is the last key of the page before (a key written or
deleted between pages is seen or not, never twice). A page ends at its size, or before
the value that would take it past PAGE_BYTES (a single larger value is a page of its
own), so every value can be read.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from btexec.server.operations import ErrorKind, OperationError
from btexec.v1 import blackboard_pb2 as bb

DEFAULT_PAGE = 100
MAX_PAGE = 1000
PAGE_BYTES = 1024 * 1024


def page_of_values(
    keys: Iterable[str],
    value: Callable[[str], bb.BlackboardValue],
    page_size: int,
    page_token: str,
) -> bb.ListValuesResponse:
    """The page after page_token of the values under keys (any order), built by value()."""
    if page_size < 0:
        raise OperationError(ErrorKind.INVALID, f"page_size is negative ({page_size})")
    size = min(page_size or DEFAULT_PAGE, MAX_PAGE)
    remaining = sorted(key for key in keys if key > page_token)
    values: list[bb.BlackboardValue] = []
    total = 0
    for key in remaining:
        entry = value(key) if len(values) < size else None
        if entry is not None:
            total += entry.ByteSize()
        if entry is None or (values and total > PAGE_BYTES):
            return bb.ListValuesResponse(values=values, next_page_token=values[-1].key)
        values.append(entry)
    return bb.ListValuesResponse(values=values)
