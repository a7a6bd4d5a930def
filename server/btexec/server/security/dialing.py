"""How the executive dials skill servers and a remote world: plaintext, TLS or mTLS, and the
shared token it presents to skill servers (`--skill-token-file`).

One executive per process, so the choice is process-wide: `configure` is called once at
start (Executive.start); `dial` replaces grpc.aio.insecure_channel at the call sites and
ExecuteSkill sends `skill_metadata()`. The token goes only with ExecuteSkill, the one call
a skill server checks it on, and as plain call metadata: gRPC call credentials run a Python
plugin on another thread for every call (+0.3 ms per ExecuteSkill measured), and a client
interceptor costs a Python call object per call (bench/tls_overhead.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import grpc

_credentials: grpc.ChannelCredentials | None = None
_metadata: tuple[tuple[str, str], ...] | None = None
_world_metadata: tuple[tuple[str, str], ...] | None = None


def configure(credentials: grpc.ChannelCredentials | None, token: str = "") -> None:
    """TLS credentials for every channel the executive opens from now on (None: plaintext),
    and the token it presents to skill servers ('' for none; only with TLS, which the caller
    checks)."""
    global _credentials
    _credentials = credentials
    set_token(token)


def set_token(token: str) -> None:
    """The token ExecuteSkill presents from the next call on ('' for none); SIGHUP rotates."""
    global _metadata
    _metadata = (("authorization", f"Bearer {token}"),) if token else None


def skill_metadata() -> tuple[tuple[str, str], ...] | None:
    """The metadata of an ExecuteSkill call: the shared token, or None."""
    return _metadata


def set_world_token(token: str) -> None:
    """The token WorldProxy presents to a standalone world (`--world-token-file`, '' for
    none): the executive's own principal there, never its callers' tokens."""
    global _world_metadata
    _world_metadata = (("authorization", f"Bearer {token}"),) if token else None


def world_metadata() -> tuple[tuple[str, str], ...] | None:
    """The metadata of a forwarded world call: the executive's world token, or None."""
    return _world_metadata


def dial(address: str, options: Sequence[tuple[str, Any]] = ()) -> grpc.aio.Channel:
    """An asyncio channel to `address` with the configured credentials."""
    if _credentials is None:
        return grpc.aio.insecure_channel(address, options=options)
    return grpc.aio.secure_channel(address, _credentials, options=options)
