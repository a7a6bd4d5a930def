"""Where operations, events and blackboards are kept (DESIGN §8)."""

from btexec.server.store.base import OperationRecord, Store
from btexec.server.store.memory import MemoryStore

__all__ = ["MemoryStore", "OperationRecord", "Store"]
