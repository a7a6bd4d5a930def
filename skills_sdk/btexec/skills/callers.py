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
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
from btexec.skills.tls import TlsConfigError
from btexec.v1 import skill_pb2

_SERVICE = "/" + skill_pb2.DESCRIPTOR.services_by_name["SkillService"].full_name + "/"
EXECUTE = _SERVICE + "ExecuteSkill"
EXECUTE_CALLS = _SERVICE + "ExecuteSkillCalls"
GUARDED = {EXECUTE: "ExecuteSkill", EXECUTE_CALLS: "ExecuteSkillCalls"}
"""The methods that run skills, by their short names (what a refusal names)."""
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

    def _knows(self, digest: bytes) -> bool:
        """Whether `digest` is one of the hashes in force, every one compared (no early
        exit, so the time taken says nothing about which matched)."""
        known = False
        for expected in self.token_hashes:
            known |= hmac.compare_digest(digest, expected)
        return known

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler[Req, Resp] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler[Req, Resp] | None:
        handler = await continuation(handler_call_details)
        method = GUARDED.get(handler_call_details.method) if handler is not None else None
        if handler is None or method is None:
            return handler
        subjects = self.subjects
        digest = None
        if self.token_hashes:
            token = _bearer(handler_call_details.invocation_metadata)
            digest = hashlib.sha256(token.encode()).digest()
            if not self._knows(digest):
                return cast("Handler[Req, Resp]", _refusal(handler, method, bool(token)))
        if not subjects and not (digest is not None and handler.request_streaming):
            return handler

        async def check(context: grpc.aio.ServicerContext[Any, Any]) -> None:
            if not subjects:
                return
            names = peer_names(context.auth_context())
            if not names:
                await context.abort(
                    grpc.StatusCode.UNAUTHENTICATED,
                    f"{method} needs the executive's client certificate (mTLS)",
                )
            if not names & subjects:
                await context.abort(
                    grpc.StatusCode.PERMISSION_DENIED,
                    f"{method} is only for {', '.join(sorted(subjects))}; "
                    f"the caller's certificate names {', '.join(sorted(names))[:200]}",
                )

        if handler.request_streaming:
            streams: Any = handler.stream_stream

            async def still_allowed(
                requests: AsyncIterator[Any], context: grpc.aio.ServicerContext[Any, Any]
            ) -> AsyncIterator[Any]:
                """A stream outlives a token rotation: each message is checked against the
                hashes in force now, so a token removed by SIGHUP stops its stream too."""
                async for request in requests:
                    if digest is not None and not self._knows(digest):
                        await context.abort(
                            grpc.StatusCode.UNAUTHENTICATED,
                            f"{method}: the executive's token was revoked (the hash file no"
                            " longer holds it)",
                        )
                    yield request

            async def guarded_stream(
                requests: Any, context: grpc.aio.ServicerContext[Any, Any]
            ) -> AsyncIterator[Any]:
                await check(context)
                async for response in streams(still_allowed(requests, context), context):
                    yield response

            return cast(
                "Handler[Req, Resp]",
                grpc.stream_stream_rpc_method_handler(
                    guarded_stream,
                    request_deserializer=handler.request_deserializer,
                    response_serializer=handler.response_serializer,
                ),
            )
        inner: Any = handler.unary_unary

        async def guarded(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
            await check(context)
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


def _refusal(handler: Any, method: str, presented: bool) -> Any:
    """`method` answered UNAUTHENTICATED: no token, or not the executive's."""
    details = (
        f"{method} needs the executive's token: this one is not it"
        if presented
        else f"{method} needs the executive's token ('authorization: Bearer TOKEN')"
    )

    async def refuse(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> None:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, details)

    async def refuse_stream(requests: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, details)
        yield  # pragma: no cover  (abort raises: never reached, but makes this a stream)

    make = (
        grpc.stream_stream_rpc_method_handler
        if handler.request_streaming
        else grpc.unary_unary_rpc_method_handler
    )
    return make(
        refuse_stream if handler.request_streaming else refuse,
        request_deserializer=handler.request_deserializer,
        response_serializer=handler.response_serializer,
    )
