"""A closed skill network: ExecuteSkill only from the executive (its certificate or token).

With mTLS (`--tls-client-ca`) every caller has a certificate from the CA; this narrows
ExecuteSkill to the subjects named (`--allow-client-subject btexec-executive`, the common
name or a DNS SAN of the executive's certificate), so a person or tool holding another
certificate from the same CA cannot run skills with a forged context. DescribeSkills and
health stay open to any TLS client.

The alternative without client certificates: a shared token. The executive presents it
(`btexec serve --skill-token-file`) as `authorization: Bearer TOKEN`; the skill server keeps
only its SHA-256 (`--executive-token-hash FILE`) and compares it in constant time. With both
configured, a call needs both.
"""

from __future__ import annotations

import hashlib
import hmac
import inspect
import string
from collections.abc import Awaitable, Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
from btexec.skills.tls import TlsConfigError
from btexec.v1 import skill_pb2

EXECUTE = "/" + skill_pb2.DESCRIPTOR.services_by_name["SkillService"].full_name + "/ExecuteSkill"
Req = TypeVar("Req")
Resp = TypeVar("Resp")
if TYPE_CHECKING:
    Handler = grpc.RpcMethodHandler[Req, Resp]


def peer_names(auth_context: Mapping[str, Iterable[bytes]]) -> set[str]:
    """The common name and DNS SANs of the caller's verified certificate (empty without)."""
    keys = ("x509_common_name", "x509_subject_alternative_name")
    return {name.decode(errors="replace") for key in keys for name in auth_context.get(key, ())}


def read_token_hashes(path: str) -> tuple[bytes, ...]:
    """The SHA-256 digests in an --executive-token-hash file, one per line (64 hex digits;
    `#` comments): two during a rotation. TlsConfigError naming the file and line, never
    quoting it (it might hold a raw token)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise TlsConfigError(f"--executive-token-hash {path}: cannot read: {reason}") from None
    digests: list[bytes] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        digest = raw.split("#", 1)[0].strip()
        if not digest:
            continue
        if len(digest) != 64 or not set(digest) <= set(string.hexdigits):
            raise TlsConfigError(
                f"--executive-token-hash {path}:{number}: expected the hex SHA-256 of the "
                "executive's token (64 hex digits), never the token itself"
            )
        digests.append(bytes.fromhex(digest))
    if not digests:
        raise TlsConfigError(f"--executive-token-hash {path}: no SHA-256 in the file")
    return tuple(digests)


def _bearer(metadata: Any) -> str:
    for key, value in metadata or ():
        if key == "authorization" and isinstance(value, str):
            kind, _, token = value.partition(" ")
            return token.strip() if kind.lower() == "bearer" else ""
    return ""


class ExecutiveOnly(grpc.aio.ServerInterceptor):
    """Refuses ExecuteSkill unless the caller's certificate names one of `subjects` and, with
    `token_hashes`, it presents a token whose SHA-256 is one of them."""

    def __init__(
        self, subjects: Iterable[str] = (), token_hashes: Iterable[bytes] = (), token_file: str = ""
    ) -> None:
        self.subjects = frozenset(subjects)
        self.token_hashes = tuple(token_hashes)
        self.token_file = token_file

    def reload(self) -> str:
        """Re-reads `token_file` (SIGHUP); a bad file keeps the hashes in force. Returns a
        line for the log."""
        if not self.token_file:
            return "SIGHUP: no --executive-token-hash file to reload"
        try:
            self.token_hashes = read_token_hashes(self.token_file)
        except TlsConfigError as error:
            return f"SIGHUP: kept the previous executive token hashes: {error}"
        return f"SIGHUP: {len(self.token_hashes)} executive token hashes from {self.token_file}"

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler[Req, Resp] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler[Req, Resp] | None:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method != EXECUTE:
            return handler
        inner: Any = handler.unary_unary
        subjects, hashes = self.subjects, self.token_hashes
        if hashes:
            token = _bearer(handler_call_details.invocation_metadata)
            digest = hashlib.sha256(token.encode()).digest()
            known = False
            for expected in hashes:  # every one compared: no early exit
                known |= hmac.compare_digest(digest, expected)
            if not known:
                return cast("Handler[Req, Resp]", _refusal(handler, bool(token)))
        if not subjects:
            return handler

        async def guarded(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
            names = peer_names(context.auth_context())
            if not names:
                await context.abort(
                    grpc.StatusCode.UNAUTHENTICATED,
                    "ExecuteSkill needs the executive's client certificate (mTLS)",
                )
            if not names & subjects:
                await context.abort(
                    grpc.StatusCode.PERMISSION_DENIED,
                    f"ExecuteSkill is only for {', '.join(sorted(subjects))}; "
                    f"the caller's certificate names {', '.join(sorted(names))[:200]}",
                )
            result = inner(request, context)
            return await result if inspect.isawaitable(result) else result

        return cast(
            "Handler[Req, Resp]",
            grpc.unary_unary_rpc_method_handler(
                guarded,
                request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer,
            ),
        )


def _refusal(handler: Any, presented: bool) -> Any:
    """ExecuteSkill answered UNAUTHENTICATED: no token, or not the executive's."""
    details = (
        "ExecuteSkill needs the executive's token: this one is not it"
        if presented
        else "ExecuteSkill needs the executive's token ('authorization: Bearer TOKEN')"
    )

    async def refuse(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> None:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, details)

    return grpc.unary_unary_rpc_method_handler(
        refuse,
        request_deserializer=handler.request_deserializer,
        response_serializer=handler.response_serializer,
    )
