"""One executive per record: PATH.lock, flock()ed while the store is open."""

from __future__ import annotations

import fcntl
import os
from typing import IO

from btexec.server.store.errors import StoreError


def lock(path: str) -> IO[str]:
    """Hold PATH.lock for the life of the store, or say who holds it."""
    lock_path = f"{path}.lock"
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
        handle = open(lock_path, "a+")  # noqa: SIM115 - held open until close()
    except OSError as error:
        raise StoreError(
            f"cannot use {path} for the record: {error.strerror} ({error.filename}); "
            "pass a --db in a writable folder"
        ) from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        handle.close()
        raise StoreError(
            f"{path} is in use by another executive (pid {holder}, lock {lock_path}); "
            "stop it or pass another --db"
        ) from None
    except OSError as error:
        handle.close()
        raise StoreError(f"cannot lock {lock_path}: {error.strerror}") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    return handle
