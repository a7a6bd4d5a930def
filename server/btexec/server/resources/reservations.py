"""Reservations: which Task holds which resource, and who waits for it, first come first served.

A Task asks for all its resources at once and gets all or none, so no Task ever holds one
resource while it waits for another: Tasks cannot deadlock each other. A request is granted
when no holder conflicts with it (an exclusive claim conflicts with every holder, a shared one
with exclusive holders) and no earlier waiter asks for one of its resources in a conflicting
way: nobody overtakes the queue on a resource, so a waiter is never starved. Releases grant
the queue in order. A waiter that is cancelled leaves the queue (and, if it was granted in the
same instant, releases what it got).

Everything is in memory and per executive, on purpose: a crash or a restart releases every
reservation, and the operations that held them end FAILED (EXECUTIVE_RESTARTED) from the record.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Holder:
    """The Task that holds (or waits for) a reservation."""

    operation: str
    tree_id: str
    node_id: int
    node_name: str

    def describe(self) -> str:
        name = f" '{self.node_name}'" if self.node_name else ""
        return f"{self.operation} tree '{self.tree_id}' node {self.node_id}{name}"


@dataclass(frozen=True)
class Claim:
    """One resource a Task needs: by name, exclusive unless shared; `label` says it in
    messages ("arm 'panda' (slot arm)")."""

    resource: str
    shared: bool
    label: str


class _Request:
    __slots__ = ("claims", "granted", "holder", "waiter")

    def __init__(self, claims: Sequence[Claim], holder: Holder) -> None:
        self.claims = claims
        self.holder = holder
        self.granted = False
        self.waiter: asyncio.Future[None] | None = None


def _conflicts(a: Claim, b: Claim) -> bool:
    return a.resource == b.resource and not (a.shared and b.shared)


class ResourceConflict(Exception):
    """A request that cannot be granted now (conflict_handling_mode FAIL)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class Reservation:
    """Granted resources; release() gives them back (once; later calls do nothing)."""

    __slots__ = ("_owner", "_request")

    def __init__(self, owner: Reservations, request: _Request) -> None:
        self._owner = owner
        self._request: _Request | None = request

    def release(self) -> None:
        request, self._request = self._request, None
        if request is not None:
            self._owner._release(request)


class Reservations:
    """Every reservation of one executive, across all its operations."""

    def __init__(self) -> None:
        self._held: dict[str, list[_Request]] = {}  # resource -> its holders
        self._queue: list[_Request] = []  # waiters, oldest first

    def holders(self, resource: str) -> list[Holder]:
        return [r.holder for r in self._held.get(resource, ())]

    def waiters(self) -> list[Holder]:
        return [r.holder for r in self._queue]

    async def acquire(
        self,
        claims: Sequence[Claim],
        holder: Holder,
        wait: bool = True,
        on_wait: Callable[[str], None] | None = None,
    ) -> Reservation:
        """All of `claims`, now or (wait) when they are free: on_wait is told, once, what
        blocks them. Not waiting, a conflict raises ResourceConflict naming the holders."""
        request = _Request(claims, holder)
        blocked = self._blocking(request, len(self._queue))
        if not blocked:
            self._grant(request)
            return Reservation(self, request)
        if not wait:
            raise ResourceConflict(blocked)
        request.waiter = asyncio.get_running_loop().create_future()
        self._queue.append(request)
        try:
            if on_wait is not None:
                on_wait(f"waiting for {blocked}")
            await request.waiter
        except BaseException:  # cancelled (or on_wait failed): out of the queue, nothing held
            if request.granted:  # granted in the same instant as the cancel
                self._release(request)
            else:
                self._queue.remove(request)
                self._grant_waiters()  # those behind it may go now
            raise
        return Reservation(self, request)

    def _blocking(self, request: _Request, position: int) -> str:
        """What keeps `request` (at `position` in the queue) from being granted, for a
        message; empty when nothing does. Waiters ahead are named by the first of them and
        counted (a long queue makes no long message)."""
        parts = []
        for claim in request.claims:
            holders = [
                other.holder.describe()
                for other in self._held.get(claim.resource, ())
                if any(_conflicts(claim, mine) for mine in other.claims)
            ]
            ahead = [
                other
                for other in self._queue[:position]
                if any(_conflicts(claim, theirs) for theirs in other.claims)
            ]
            behind = ""
            if ahead:
                more = f" and {len(ahead) - 1} more" if len(ahead) > 1 else ""
                behind = f"queued behind {ahead[0].holder.describe()}{more}"
            if holders:
                text = f"{claim.label} held by {', '.join(holders)}"
                parts.append(f"{text} ({behind})" if behind else text)
            elif behind:
                parts.append(f"{claim.label}, {behind}")
        return "; ".join(parts)

    def _grant(self, request: _Request) -> None:
        request.granted = True
        for claim in request.claims:
            self._held.setdefault(claim.resource, []).append(request)

    def _release(self, request: _Request) -> None:
        for claim in request.claims:
            holders = self._held.get(claim.resource)
            if holders and request in holders:
                holders.remove(request)
                if not holders:
                    del self._held[claim.resource]
        self._grant_waiters()

    def _held_conflicts(self, claim: Claim) -> bool:
        return any(
            _conflicts(claim, theirs)
            for other in self._held.get(claim.resource, ())
            for theirs in other.claims
        )

    def _grant_waiters(self) -> None:
        """Grant the queue in order: each waiter nothing held and nobody ahead blocks. One
        pass, remembering what the waiters left in the queue ask for (resource -> whether
        any of them wants it exclusively), so a release costs O(queue), not O(queue^2)."""
        ahead: dict[str, bool] = {}
        kept: list[_Request] = []
        for request in self._queue:
            blocked = any(
                claim.resource in ahead and (ahead[claim.resource] or not claim.shared)
                for claim in request.claims
            ) or any(self._held_conflicts(claim) for claim in request.claims)
            if blocked:
                kept.append(request)
                for claim in request.claims:
                    ahead[claim.resource] = ahead.get(claim.resource, False) or not claim.shared
                continue
            self._grant(request)
            if request.waiter is not None and not request.waiter.done():
                request.waiter.set_result(None)
        self._queue = kept
