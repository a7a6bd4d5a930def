"""A closed skill network: ExecuteSkill only from the executive's client certificate.

With mTLS (`--tls-client-ca`) every caller has a certificate from the CA; this narrows
ExecuteSkill to the subjects named (`--allow-client-subject btexec-executive`, the common
name or a DNS SAN of the executive's certificate), so a person or tool holding another
certificate from the same CA cannot run skills with a forged context. DescribeSkills and
health stay open to any TLS client.
"""

from __future__ import annotations

import inspect
from collections.abc import Awaitable, Callable, Iterable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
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


class ExecutiveOnly(grpc.aio.ServerInterceptor):
    """Refuses ExecuteSkill unless the caller's certificate names one of `subjects`."""

    def __init__(self, subjects: Iterable[str]) -> None:
        self.subjects = frozenset(subjects)

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler[Req, Resp] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler[Req, Resp] | None:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method != EXECUTE:
            return handler
        inner: Any = handler.unary_unary
        subjects = self.subjects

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
