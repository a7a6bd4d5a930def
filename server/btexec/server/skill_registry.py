"""The executive's side of skills: which servers offer which skills, their message classes,
and calling them.

The call path is lean on purpose (the per-Task overhead is measured against a raw unary
round trip): one reused channel per skill server, classes and type URLs resolved at
registration, nothing but packing and an entry on the server's call stream per call
(skill_call_stream.py; ExecuteSkill for a server without one).
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import grpc
from btexec.server.security import allowlist
from btexec.server.security.dialing import dial, skill_metadata
from btexec.server.skill_call_stream import (
    CallTimedOut,
    SkillCalls,
    StreamBroken,
    StreamUnsupported,
)
from btexec.server.skill_errors import (
    InvalidSkillServerAddress,
    SkillCallError,
    SkillServerRejected,
    SkillServerUnavailable,
    UnknownMessageType,
)
from btexec.server.skill_failures import call_failure, failure, status_code
from btexec.server.skill_types import SkillTypes
from btexec.server.skill_watch import watch
from btexec.skills.quoting import quote
from btexec.v1 import behavior_tree_pb2, skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2, descriptor_pb2, descriptor_pool
from google.protobuf.message import Message

__all__ = [
    "DEFAULT_REGISTER_TIMEOUT",
    "MAX_PENDING_REGISTRATIONS",
    "MAX_REGISTER_TIMEOUT",
    "InvalidSkillServerAddress",
    "SkillCallError",
    "SkillInfo",
    "SkillRegistry",
    "SkillServerRejected",
    "SkillServerUnavailable",
    "TooManyRegistrations",
    "UnknownMessageType",
    "check_address",
]

log = logging.getLogger(__name__)
R = behavior_tree_pb2.FailureReason
SERVING = skill_pb2.SKILL_SERVER_STATE_SERVING
UNAVAILABLE = skill_pb2.SKILL_SERVER_STATE_UNAVAILABLE
TYPE_URL_PREFIX = "type.googleapis.com/"
# How long a registration waits for a server to describe its skills, unless the request
# says otherwise (at most MAX_REGISTER_TIMEOUT), and how many may be pending at once.
DEFAULT_REGISTER_TIMEOUT = 5.0
MAX_REGISTER_TIMEOUT = 60
MAX_PENDING_REGISTRATIONS = 16
# Reconnect quickly after a skill server restarts (gRPC's default backoff grows to 120 s).
# Not grpc.min_reconnect_backoff_ms: it is also the connect timeout, and at 200 ms a server
# slower than that to handshake could never be reached.
CHANNEL_OPTIONS = (
    ("grpc.initial_reconnect_backoff_ms", 200),
    ("grpc.max_reconnect_backoff_ms", 1000),
)


class TooManyRegistrations(Exception):
    """MAX_PENDING_REGISTRATIONS registrations are in flight; try again later."""


@dataclass
class SkillInfo:
    """A registered skill: its description (server_address set) and its message classes."""

    skill: skill_pb2.Skill
    parameter_class: type[Message]
    return_class: type[Message]

    @property
    def address(self) -> str:
        """The skill server that serves it."""
        return self.skill.server_address


@dataclass(eq=False)
class _Server:
    """A registered server, its channel, and what the watcher last saw of it."""

    address: str
    channel: grpc.aio.Channel
    stub: skill_pb2_grpc.SkillServiceAsyncStub
    skill_ids: tuple[str, ...] = ()
    state: skill_pb2.SkillServerState.ValueType = skill_pb2.SKILL_SERVER_STATE_UNSPECIFIED
    since_ns: int = 0
    last_error: str = ""
    skill_set_change: str = ""
    watcher: asyncio.Task[None] | None = field(default=None, repr=False)
    calls: SkillCalls = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.calls = SkillCalls(self.stub)

    def describe(self) -> skill_pb2.SkillServer:
        described = skill_pb2.SkillServer(
            address=self.address,
            state=self.state,
            last_error=self.last_error,
            skill_ids=self.skill_ids,
            skill_set_change=self.skill_set_change,
        )
        described.since.FromNanoseconds(self.since_ns)
        return described

    def unavailable_message(self, skill_id: str) -> str:
        since = datetime.fromtimestamp(self.since_ns / 1e9, UTC).isoformat(timespec="milliseconds")
        return (
            f"skill server {self.address} for '{skill_id}' is unavailable since {since}:"
            f" {self.last_error}"
        )


@dataclass
class _Route:
    """What a call needs, resolved once at registration."""

    info: SkillInfo
    server: _Server
    parameter_type_url: str


class _Events:
    """The watcher's reports on one server, applied to the registry."""

    def __init__(self, registry: SkillRegistry, server: _Server) -> None:
        self._registry = registry
        self._server = server

    async def serving(self) -> None:
        await self._registry._revive(self._server)

    def unavailable(self, why: str) -> None:
        self._registry._set_state(self._server, UNAVAILABLE, why)


def _change(old: Mapping[str, skill_pb2.Skill], new: Sequence[skill_pb2.Skill]) -> str:
    """How a server's skill set changed, in words ("" if not): what Tasks written for the
    old one will now fail on (gone, retyped) and what is new."""
    parts = []
    new_by_id = {skill.id: skill for skill in new}
    gone = sorted(set(old) - set(new_by_id))
    if gone:
        parts.append("no longer offers " + ", ".join(f"'{skill_id}'" for skill_id in gone))
    for skill_id in sorted(set(old) & set(new_by_id)):
        before, after = old[skill_id], new_by_id[skill_id]
        for role, was, now in (
            ("takes", before.parameter_type, after.parameter_type),
            ("returns", before.return_type, after.return_type),
        ):
            if was != now:
                parts.append(f"'{skill_id}' now {role} {now} (was {was})")
    added = sorted(set(new_by_id) - set(old))
    if added:
        parts.append("now also offers " + ", ".join(f"'{skill_id}'" for skill_id in added))
    return "; ".join(parts)


def check_address(address: str, allow_zero: bool = False) -> str:
    """`address` if it is HOST:PORT with a port in 1..65535 (0 too when listening, where it
    picks a free port), else InvalidSkillServerAddress. A skill server address with a scheme
    gRPC dials (unix:, unix-abstract:, ...) passes only when the allowlist names it exactly."""
    scheme = "" if allow_zero else allowlist.scheme_of(address)
    if scheme and allowlist.explicitly_allowed(address):
        if scheme in allowlist.DIALABLE_SCHEMES:
            return address
        raise InvalidSkillServerAddress(
            f"a skill server address must be HOST:PORT or use a scheme gRPC dials "
            f"({', '.join(allowlist.DIALABLE_SCHEMES)}), got {quote(address)}"
        )
    host, sep, port = address.rpartition(":")
    lowest = 0 if allow_zero else 1
    valid = sep and host and port.isdigit() and lowest <= int(port) <= 65535
    if not valid or any(c.isspace() or c == "/" for c in address):
        raise InvalidSkillServerAddress(
            f"a skill server address must be HOST:PORT, got {quote(address)}"
        )
    return address


def _merged_files(
    address: str, skills: Iterable[skill_pb2.Skill]
) -> descriptor_pb2.FileDescriptorSet:
    """Every file the skills of one server send, once each (they usually share them all)."""
    merged = descriptor_pb2.FileDescriptorSet()
    seen: dict[str, bytes] = {}
    for skill in skills:
        for file in skill.file_descriptor_set.file:
            data = file.SerializeToString(deterministic=True)
            known = seen.setdefault(file.name, data)
            if known is data:
                merged.file.add().CopyFrom(file)
            elif known != data:
                raise SkillServerRejected(
                    f"skill server {address} sends two different versions of '{file.name}'"
                )
    return merged


class SkillRegistry:
    """The skills of the registered skill servers (one channel each, reused), and whether
    each server can be reached."""

    def __init__(
        self,
        world_address: str = "",
        *,
        register_timeout: float = DEFAULT_REGISTER_TIMEOUT,
        max_pending: int = MAX_PENDING_REGISTRATIONS,
    ) -> None:
        self.world_address = world_address
        self.register_timeout = register_timeout
        self.max_pending = max_pending
        self._types = SkillTypes()
        self._servers: dict[str, _Server] = {}
        self._routes: dict[str, _Route] = {}
        self._dropped: dict[str, str] = {}  # skill id -> the server that stopped offering it
        self._pending: dict[str, asyncio.Task[list[skill_pb2.Skill]]] = {}

    async def add_server(
        self,
        address: str,
        timeout: float | None = None,
        *,
        wait_for_ready: bool = False,
    ) -> list[skill_pb2.Skill]:
        """Registers the skill server at `address` (again: refreshes its skills) and returns
        its skills; from then on it is watched. InvalidSkillServerAddress for a malformed
        address, TooManyRegistrations when `max_pending` registrations are in flight,
        SkillServerUnavailable if it cannot be described within `timeout` (default
        `register_timeout`; with wait_for_ready, it may come up meanwhile),
        SkillServerRejected (a ValueError) if a skill id is already served by another server
        or its descriptors conflict or are incomplete; nothing changes then.

        Registrations never wait for each other (no lock is held while dialing); one to an
        address already being registered shares that attempt."""
        check_address(address)
        timeout = self.register_timeout if timeout is None else timeout
        pending = self._pending.get(address)
        if pending is None:
            if len(self._pending) >= self.max_pending:
                raise TooManyRegistrations(
                    f"{len(self._pending)} skill server registrations are already pending (the"
                    f" limit); retry once they end (each within {self.register_timeout:g} s)"
                )
            pending = asyncio.create_task(self._register(address, timeout, wait_for_ready))
            self._pending[address] = pending
            pending.add_done_callback(functools.partial(self._registered, address))
            return await asyncio.shield(pending)  # a caller that gives up leaves it to end
        try:
            return await asyncio.wait_for(asyncio.shield(pending), timeout)
        except TimeoutError:
            raise SkillServerUnavailable(
                f"skill server {address} did not describe its skills within {timeout:g} s"
            ) from None

    def _registered(self, address: str, task: asyncio.Task[list[skill_pb2.Skill]]) -> None:
        if self._pending.get(address) is task:
            del self._pending[address]
        if not task.cancelled():
            task.exception()  # retrieved: its callers (if any are left) got it

    async def _register(
        self, address: str, timeout: float, wait_for_ready: bool
    ) -> list[skill_pb2.Skill]:
        server = self._servers.get(address)
        if server is not None:
            return self._apply(server, await self._describe(server, timeout, wait_for_ready))
        channel = dial(address, CHANNEL_OPTIONS)  # TLS when configured
        server = _Server(address, channel, skill_pb2_grpc.SkillServiceStub(channel))
        try:
            skills = self._apply(server, await self._describe(server, timeout, wait_for_ready))
        except BaseException:
            await channel.close()
            raise
        server.watcher = asyncio.create_task(watch(channel, _Events(self, server)))
        return skills

    async def _describe(
        self, server: _Server, timeout: float, wait_for_ready: bool
    ) -> skill_pb2.DescribeSkillsResponse:
        try:
            response: skill_pb2.DescribeSkillsResponse = await server.stub.DescribeSkills(
                skill_pb2.DescribeSkillsRequest(), timeout=timeout, wait_for_ready=wait_for_ready
            )
        except grpc.aio.AioRpcError as error:
            if error.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
                raise SkillServerUnavailable(
                    f"skill server {server.address} did not describe its skills within"
                    f" {timeout:g} s"
                ) from None
            raise SkillServerUnavailable(
                f"skill server {server.address} is unreachable:"
                f" {error.code().name}: {error.details()}"
            ) from None
        return response

    def _apply(
        self, server: _Server, response: skill_pb2.DescribeSkillsResponse
    ) -> list[skill_pb2.Skill]:
        """Makes `response` the server's skill set and the server SERVING (synchronous, so
        no other registration interleaves between the checks and the change);
        SkillServerRejected and nothing changes if it cannot be registered."""
        routes = self._resolve(server, response)
        old = {skill_id: self._routes[skill_id].info.skill for skill_id in server.skill_ids}
        if server.address in self._servers:
            server.skill_set_change = _change(old, [route.info.skill for route in routes])
            if server.skill_set_change:
                log.warning(
                    "skill server %s: skill set changed: %s",
                    server.address,
                    server.skill_set_change,
                )
        for skill_id in server.skill_ids:
            self._routes.pop(skill_id, None)
        self._routes.update((route.info.skill.id, route) for route in routes)
        new_ids = tuple(route.info.skill.id for route in routes)
        self._dropped.update((skill_id, server.address) for skill_id in set(old) - set(new_ids))
        for skill_id in new_ids:
            self._dropped.pop(skill_id, None)
        server.skill_ids = new_ids
        self._servers[server.address] = server
        self._set_state(server, SERVING, "")
        return [route.info.skill for route in routes]

    def _set_state(
        self, server: _Server, state: skill_pb2.SkillServerState.ValueType, why: str
    ) -> None:
        """Records a state change (`since` moves only when the state does) and shows it on
        the server's skills."""
        if why:
            server.last_error = why
        if state == server.state:
            return
        server.state, server.since_ns = state, time.time_ns()
        for skill_id in server.skill_ids:
            self._routes[skill_id].info.skill.server_state = state
        if state == SERVING:
            log.info("skill server %s is serving", server.address)
        else:
            log.warning("skill server %s is unavailable: %s", server.address, why)

    async def _revive(self, server: _Server) -> None:
        """The watcher reached the server again: describe it (it may be a new process) and
        serve it, unless its new skill set cannot be loaded."""
        if server.state == SERVING or self._servers.get(server.address) is not server:
            return
        response = await self._describe(server, self.register_timeout, False)
        try:
            self._apply(server, response)
        except SkillServerRejected as error:
            self._set_state(
                server,
                UNAVAILABLE,
                f"it came back with skills the executive cannot load ({error}); its skills"
                " stay unavailable until it serves its former skills again or the executive"
                " restarts",
            )

    def _resolve(self, server: _Server, response: skill_pb2.DescribeSkillsResponse) -> list[_Route]:
        """Checks a description against the registry, then loads its descriptors."""
        address = server.address
        seen: set[str] = set()
        for skill in response.skills:
            if not skill.id:
                raise SkillServerRejected(f"skill server {address} describes a skill without id")
            if skill.id in seen:
                raise SkillServerRejected(f"skill server {address} describes '{skill.id}' twice")
            seen.add(skill.id)
            other = self._routes.get(skill.id)
            if other is not None and other.info.address != address:
                raise SkillServerRejected(
                    f"skill '{skill.id}' is offered by both {other.info.address} and {address}"
                )
        self._types.add(_merged_files(address, response.skills), address)  # checks them first
        routes = []
        for described in response.skills:
            skill = skill_pb2.Skill()
            skill.CopyFrom(described)
            skill.server_address = address
            classes = []
            for role, full_name in (
                ("parameter", skill.parameter_type),
                ("return", skill.return_type),
            ):
                cls = self._types.message_class(full_name)
                if cls is None:
                    raise SkillServerRejected(
                        f"skill server {address}: skill '{skill.id}' has {role} type"
                        f" {full_name!r}, which its descriptors do not define"
                    )
                classes.append(cls)
            skill.server_state = server.state
            info = SkillInfo(skill, classes[0], classes[1])
            routes.append(_Route(info, server, TYPE_URL_PREFIX + skill.parameter_type))
        return routes

    def get(self, skill_id: str) -> SkillInfo | None:
        route = self._routes.get(skill_id)
        return route.info if route is not None else None

    def skills(self) -> list[skill_pb2.Skill]:
        """Every registered skill (server_address set), by id."""
        return [self._routes[skill_id].info.skill for skill_id in sorted(self._routes)]

    def servers(self) -> list[skill_pb2.SkillServer]:
        """Every registered server with its state, by address."""
        return [self._servers[address].describe() for address in sorted(self._servers)]

    def server(self, address: str) -> skill_pb2.SkillServer | None:
        found = self._servers.get(address)
        return found.describe() if found is not None else None

    @property
    def descriptor_pool(self) -> descriptor_pool.DescriptorPool:
        """The skills' message types (for server reflection)."""
        return self._types.pool

    def message_class(self, full_name: str) -> type[Message] | None:
        """The class of a message type: the skill servers' types first, then the default pool
        (well-known types). Compare messages by DESCRIPTOR.full_name, not isinstance."""
        return self._types.message_class(full_name)

    def unpack(self, value: any_pb2.Any) -> Message:
        """The message in an Any; UnknownMessageType (a KeyError) for an unknown type."""
        return self._types.unpack(value)

    async def call(
        self,
        skill_id: str,
        parameters: Message,
        context: skill_pb2.SkillContext,
        timeout: float | None,
    ) -> any_pb2.Any:
        """Runs a skill and returns its result; SkillCallError if it fails. Cancelling the
        awaiting task cancels the call (the skill sees it). The sent context gets the
        registry's world address when it has none, and the deadline `timeout` implies;
        `context` itself is not modified."""
        route = self._routes.get(skill_id)
        if route is None:
            dropped_by = self._dropped.get(skill_id)
            raise SkillCallError(
                R.FAILURE_REASON_SKILL_UNAVAILABLE,
                f"skill server {dropped_by} no longer offers '{skill_id}' (it came back with"
                " other skills)"
                if dropped_by
                else f"skill '{skill_id}' is not offered by any registered skill server",
            )
        if route.server.state != SERVING:  # fail now, not after the call's deadline
            raise SkillCallError(
                R.FAILURE_REASON_SKILL_UNAVAILABLE, route.server.unavailable_message(skill_id)
            )
        call = skill_pb2.SkillCall()
        request = call.request  # filled in place: no copy for the stream's message
        request.skill_id = skill_id
        request.context.CopyFrom(context)
        if isinstance(parameters, any_pb2.Any):
            request.parameters.CopyFrom(parameters)
        elif parameters.DESCRIPTOR.full_name != route.info.skill.parameter_type:
            raise SkillCallError(
                R.FAILURE_REASON_INVALID_PARAMETERS,
                f"skill '{skill_id}' takes {route.info.skill.parameter_type},"
                f" got {parameters.DESCRIPTOR.full_name}",
            )
        else:  # packed in place: no intermediate Any to copy
            request.parameters.type_url = route.parameter_type_url
            request.parameters.value = parameters.SerializeToString()
        if not context.world_address and self.world_address:
            request.context.world_address = self.world_address
        if timeout is not None:
            deadline_ns = time.time_ns() + int(timeout * 1e9)
            request.context.deadline.seconds = deadline_ns // 1_000_000_000
            request.context.deadline.nanos = deadline_ns % 1_000_000_000
        server = route.server
        if server.calls.supported:
            try:
                outcome = await server.calls.call(call, timeout)
            except StreamUnsupported:
                pass  # not run there: ExecuteSkill below
            except CallTimedOut:
                raise failure(
                    grpc.StatusCode.DEADLINE_EXCEEDED, "", None, skill_id, server.address, timeout
                ) from None
            except StreamBroken as broken:
                raise failure(
                    broken.code, broken.details, None, skill_id, server.address, timeout
                ) from None
            else:
                if outcome.code == 0:
                    return outcome.response.result
                raise failure(
                    status_code(outcome.code),
                    outcome.message,
                    outcome.skill_error if outcome.HasField("skill_error") else None,
                    skill_id,
                    server.address,
                    timeout,
                )
        try:
            response = await server.stub.ExecuteSkill(
                request, timeout=timeout, metadata=skill_metadata()
            )
        except grpc.aio.AioRpcError as error:
            raise call_failure(error, skill_id, route.info.address, timeout) from None
        result: any_pb2.Any = response.result
        return result

    async def close(self) -> None:
        """Stops registrations and watchers and closes every channel; in-flight calls are
        cancelled."""
        tasks: list[asyncio.Task[Any]] = [*self._pending.values()]
        tasks += [server.watcher for server in self._servers.values() if server.watcher]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        servers, self._servers = list(self._servers.values()), {}
        self._routes.clear()
        for server in servers:
            await server.calls.close()
            await server.channel.close()
