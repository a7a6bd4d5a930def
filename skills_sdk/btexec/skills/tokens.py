"""Bearer tokens for any btexec server: the token file and a gate checking each call.

The token file has one `ROLE PRINCIPAL SHA256HEX` per line, `#` comments; roles are
viewer < operator < admin, each including the rights of those before it. It lives here,
in the SDK, because the executive and the standalone world (which depends on the SDK, not
on the server) both check tokens: one parser, one gate, each server its own role table.

Only hashes are kept, on disk and in memory: a leaked file or heap dump gives no token. A
presented token is hashed and compared with every entry in constant time
(`hmac.compare_digest`, no early exit), so timing tells nothing about which entry is close.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import string
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc

log = logging.getLogger(__name__)

ROLES = ("viewer", "operator", "admin")  # each includes the rights of those before it
OPEN = ""  # a role table's value for an RPC that needs no token (health)
_HEX = set(string.hexdigits)
_BEARER = "bearer "


class TokenFileError(ValueError):
    """The token file is unusable; the message names the file and line (never a token)."""


@dataclass(frozen=True)
class Principal:
    """Who is calling, as the token file names them."""

    name: str
    role: str

    def has(self, role: str) -> bool:
        """True when this principal's role includes `role`."""
        return ROLES.index(self.role) >= ROLES.index(role)


def token_digest(token: str) -> str:
    """The hex SHA-256 of a token: what the token file stores."""
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass(frozen=True)
class _Entry:
    principal: Principal
    digest: bytes


class TokenTable:
    """The principals of one token file."""

    def __init__(self, entries: list[_Entry], path: str = "") -> None:
        self._entries = entries
        self.path = path

    def __len__(self) -> int:
        return len(self._entries)

    def lookup(self, token: str) -> Principal | None:
        """The principal whose hash matches `token`, or None; every entry is compared."""
        digest = hashlib.sha256(token.encode()).digest()
        found: Principal | None = None
        for entry in self._entries:
            if hmac.compare_digest(digest, entry.digest):
                found = entry.principal
        return found


def parse_tokens(text: str, path: str = "<tokens>") -> TokenTable:
    """A TokenTable from the file's text; TokenFileError naming `path:line` otherwise."""
    entries: list[_Entry] = []
    seen: set[bytes] = set()
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{path}:{number}"
        fields = line.split()
        if len(fields) != 3:
            raise TokenFileError(
                f"{where}: expected ROLE PRINCIPAL SHA256HEX, got {len(fields)} fields"
            )
        role, name, digest = fields
        if role not in ROLES:
            raise TokenFileError(f"{where}: unknown role {role[:40]!r} (one of {', '.join(ROLES)})")
        if len(digest) != 64 or not set(digest) <= _HEX:
            # Not quoted: a mistaken raw token must not end up in a log.
            raise TokenFileError(
                f"{where}: the third field must be 64 hex digits, the SHA-256 of the token "
                "(never the token itself; `btexec dev-certs` writes such a file)"
            )
        value = bytes.fromhex(digest)
        if value in seen:
            raise TokenFileError(f"{where}: the same token hash appears twice")
        seen.add(value)
        entries.append(_Entry(Principal(name, role), value))
    return TokenTable(entries, path)


def load_tokens(path: str, flag: str = "--tokens") -> TokenTable:
    """The token file at `path`; TokenFileError when missing, unreadable or malformed."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise TokenFileError(f"{flag} {path}: cannot read: {reason}") from None
    return parse_tokens(text, path)


def read_token(path: str, flag: str) -> str:
    """A token kept in a file (its first non-comment line), e.g. the one the executive
    presents to skill servers; TokenFileError naming the flag and file, never the content."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise TokenFileError(f"{flag} {path}: cannot read: {reason}") from None
    lines = [line.strip() for line in text.splitlines()]
    token = next((line for line in lines if line and not line.startswith("#")), "")
    if not token or any(c.isspace() for c in token):
        raise TokenFileError(f"{flag} {path}: expected one token on its first line")
    return token


Req = TypeVar("Req")
Resp = TypeVar("Resp")
if TYPE_CHECKING:  # grpc's classes are generic only in the stubs
    Handler = grpc.RpcMethodHandler[Req, Resp]


def bearer_token(metadata: Any) -> str:
    """The bearer token in a call's metadata, '' when there is none."""
    for key, value in metadata or ():
        if key == "authorization" and isinstance(value, str):
            if value[: len(_BEARER)].lower() == _BEARER:
                return value[len(_BEARER) :].strip()
            return ""
    return ""


def refusal(
    handler: Handler[Req, Resp] | None, code: grpc.StatusCode, details: str
) -> Handler[Req, Resp]:
    """A handler of the same kind as `handler` that only refuses the call."""

    async def refuse(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> None:
        await context.abort(code, details)

    async def refuse_stream(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
        """A streaming method's refusal is a stream too (an async generator), so whatever
        wraps it (the audit's `async for`) sees the abort, not a coroutine to iterate."""
        await context.abort(code, details)
        yield  # never reached: abort raises

    request_streaming = handler is not None and handler.request_streaming
    response_streaming = handler is not None and handler.response_streaming
    make: Any = grpc.unary_unary_rpc_method_handler
    if request_streaming and response_streaming:
        make = grpc.stream_stream_rpc_method_handler
    elif request_streaming:
        make = grpc.stream_unary_rpc_method_handler
    elif response_streaming:
        make = grpc.unary_stream_rpc_method_handler
    return cast("Handler[Req, Resp]", make(refuse_stream if response_streaming else refuse))


NO_TOKEN = "a valid token is required: send 'authorization: Bearer TOKEN'"
BAD_TOKEN = "the token is not valid (unknown, or revoked)"


class TokenGate(grpc.aio.ServerInterceptor):
    """`authorization: Bearer TOKEN` checked on every call `role_for` does not call OPEN.

    A missing or unknown token gets UNAUTHENTICATED; a role too small gets
    PERMISSION_DENIED naming the role needed. `replace` swaps the table (SIGHUP). Tokens
    are never logged: a refusal logs the method and the principal's name only. Subclasses
    learn who called through `identified` (refused or not) and `admitted`.
    """

    def __init__(self, table: TokenTable, role_for: Callable[[str], str]) -> None:
        self._table = table
        self._role_for = role_for

    def replace(self, table: TokenTable) -> None:
        self._table = table

    def identified(self, principal: Principal | None) -> None:
        """Called with the token's principal (None: no or unknown token) before any check."""

    def admitted(self, principal: Principal) -> None:
        """Called when the call goes on to its handler (same task as the handler)."""

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler[Req, Resp] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler[Req, Resp] | None:
        method = handler_call_details.method
        needed = self._role_for(method)
        if needed == OPEN:
            return await continuation(handler_call_details)
        token = bearer_token(handler_call_details.invocation_metadata)
        principal = self._table.lookup(token) if token else None
        self.identified(principal)
        handler = await continuation(handler_call_details)
        if principal is None:
            log.info("refused %s: %s token", method, "unknown" if token else "no")
            details = BAD_TOKEN if token else NO_TOKEN
            return refusal(handler, grpc.StatusCode.UNAUTHENTICATED, details)
        if not principal.has(needed):
            log.info(
                "refused %s to %s (%s): needs %s", method, principal.name, principal.role, needed
            )
            return refusal(
                handler,
                grpc.StatusCode.PERMISSION_DENIED,
                f"{method.rsplit('/', 1)[-1]} needs the {needed} role; "
                f"{principal.name} is {principal.role}",
            )
        self.admitted(principal)
        return handler
