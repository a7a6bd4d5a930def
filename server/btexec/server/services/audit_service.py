"""AuditService: who did what, read from the record (security/audit.py writes it).

Admin only once tokens are on (roles.py: an RPC not in the table needs admin). A page is
read after every entry queued so far is written, so a call's own entry is there when the
next call lists.
"""

from __future__ import annotations

import grpc
from btexec.server.operations import ErrorKind, OperationError
from btexec.server.security.audit import AuditLog
from btexec.server.services.errors import Context, short, store_read, translated
from btexec.server.store.base import AuditRecord, Store
from btexec.v1 import audit_pb2, audit_pb2_grpc
from google.protobuf import timestamp_pb2

MAX_PAGE = 1000
SERVICE = audit_pb2.DESCRIPTOR.services_by_name["AuditService"].full_name


def entry_message(entry: AuditRecord) -> audit_pb2.AuditEntry:
    stamp = timestamp_pb2.Timestamp()
    stamp.FromNanoseconds(int(entry.time * 1e9))
    code_name = _NAMES.get(entry.code, str(entry.code))
    return audit_pb2.AuditEntry(
        sequence=entry.seq,
        time=stamp,
        principal=entry.principal,
        role=entry.role,
        rpc=entry.rpc,
        operation=entry.operation,
        code=entry.code,
        code_name=code_name,
        message=entry.message,
    )


_NAMES = {code.value[0]: code.name for code in grpc.StatusCode}


class AuditService(audit_pb2_grpc.AuditServiceServicer):
    def __init__(self, store: Store, audit: AuditLog) -> None:
        self.store = store
        self.audit = audit

    @translated
    async def ListAuditEntries(
        self, request: audit_pb2.ListAuditEntriesRequest, context: Context
    ) -> audit_pb2.ListAuditEntriesResponse:
        if request.page_size < 0:
            raise OperationError(ErrorKind.INVALID, "page_size is negative")
        size = min(request.page_size or 100, MAX_PAGE)
        principal = short(request.principal, "principal")
        after = 0
        if request.page_token:
            token = short(request.page_token, "page_token")
            if not token.isdigit():
                raise OperationError(ErrorKind.INVALID, f"page_token '{token}' is not valid")
            after = int(token)
        since = request.since.ToNanoseconds() / 1e9 if request.HasField("since") else 0.0
        await self.audit.drain()
        entries = await store_read(self.store.audit_entries, principal, since, size + 1, after)
        page = entries[:size]
        token_out = str(page[-1].seq) if len(entries) > size else ""
        return audit_pb2.ListAuditEntriesResponse(
            entries=[entry_message(e) for e in page], next_page_token=token_out
        )


def add_audit_service(server: grpc.aio.Server, store: Store, audit: AuditLog) -> str:
    """Serve AuditService on `server`; returns its full name (for reflection and health)."""
    audit_pb2_grpc.add_AuditServiceServicer_to_server(AuditService(store, audit), server)
    return SERVICE
