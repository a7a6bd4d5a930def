"""How the executive dials skill servers and a remote world: plaintext, TLS or mTLS.

One executive per process, so the choice is process-wide: `configure` is called once at
start (Executive.start) and `dial` replaces grpc.aio.insecure_channel at the call sites.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import grpc

_credentials: grpc.ChannelCredentials | None = None


def configure(credentials: grpc.ChannelCredentials | None) -> None:
    """TLS credentials for every channel the executive opens from now on; None: plaintext."""
    global _credentials
    _credentials = credentials


def dial(address: str, options: Sequence[tuple[str, Any]] = ()) -> grpc.aio.Channel:
    """An asyncio channel to `address` with the configured credentials."""
    if _credentials is None:
        return grpc.aio.insecure_channel(address, options=options)
    return grpc.aio.secure_channel(address, _credentials, options=options)
