"""Operation records read back from the file, trees parsed only when used."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from btexec.server.store.base import OperationRecord
from btexec.server.store.errors import StoreError
from btexec.v1 import behavior_tree_pb2, executive_pb2
from google.protobuf.message import DecodeError

_UNPARSED = behavior_tree_pb2.BehaviorTree()
"""What StoredRecord hands the dataclass's __init__ for its tree, which stays unparsed."""


class StoredRecord(OperationRecord):
    """A record read from the file; its tree is parsed when first used.

    ListOperations reads every stored record to merge and sort them, and shows
    one page: parsing only what is shown saves about 1 ms per 10,000-node tree.
    """

    def __init__(self, path: str, tree: bytes, **fields: Any) -> None:
        self._path = path
        self._tree_bytes: bytes | None = tree
        self._tree: behavior_tree_pb2.BehaviorTree | None = None
        super().__init__(tree=_UNPARSED, **fields)  # the setter keeps the bytes for later

    @property
    def tree(self) -> behavior_tree_pb2.BehaviorTree:
        if self._tree is None:
            data, self._tree_bytes = self._tree_bytes or b"", None
            try:
                self._tree = behavior_tree_pb2.BehaviorTree.FromString(data)
            except DecodeError as error:
                raise StoreError(
                    f"the tree of operation {self.operation_id} in {self._path} is damaged: {error}"
                ) from None
        return self._tree

    @tree.setter
    def tree(self, value: behavior_tree_pb2.BehaviorTree | None) -> None:
        if value is not None and value is not _UNPARSED:
            self._tree, self._tree_bytes = value, None

    def __eq__(self, other: object) -> bool:
        """Equal to any OperationRecord with the same fields (not only to StoredRecords)."""
        if not isinstance(other, OperationRecord):
            return NotImplemented
        return all(getattr(self, f.name) == getattr(other, f.name) for f in fields(OperationRecord))

    # Unhashable (mutable), as the dataclass it extends: defining __eq__ sets __hash__ to None.


_SAME_NAMES = ("state", "create_time", "start_time", "end_time", "execution", "last_sequence")
"""OperationRecord fields kept as they are, in the row's columns of the same names."""


def record_from_row(path: str, row: Mapping[str, Any]) -> OperationRecord:
    """An operation's row (SQLite's or PostgreSQL's: bytea may come as a buffer) as a record
    whose tree is parsed when first used; StoreError naming `path` when it is damaged."""
    ident = row["id"]
    try:
        failure = (
            executive_pb2.NodeFailure.FromString(bytes(row["failure"]))
            if row["failure"] is not None
            else None
        )
        keys = json.loads(row["blackboard_keys"]) if row["blackboard_keys"] else []
    except (DecodeError, ValueError) as error:
        raise StoreError(f"operation {ident} in {path} is damaged: {error}") from None
    return StoredRecord(
        path,
        bytes(row["tree"]),
        operation_id=ident,
        failure=failure,
        **{name: row[name] for name in _SAME_NAMES},
        blackboard_keys=list(keys),
        creator=row.get("creator") or "",
    )
