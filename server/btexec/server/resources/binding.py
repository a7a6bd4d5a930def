"""A Task's equipment: its skill's resource slots bound to the cell's resources when the tree
is compiled, and reserved around the skill call when it runs.

Binding (BehaviorCall.resources, slot -> resource name) is checked at CreateOperation, so a
slot the skill does not declare, a resource the cell does not have or one of the wrong type is
one INVALID_ARGUMENT naming the node and the slot, never a run-time surprise. A slot left out
binds to the resource named like the slot if its type fits, else to the only resource of its
type. At run time the Task asks for all its resources at once (reservations.py): with WAIT it
shows NODE_STATE_WAITING naming the holders until it gets them, with FAIL it fails at once
(FAILURE_REASON_RESOURCE_CONFLICT, the holders in its message and status).
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from btexec.server.failures import Failure
from btexec.server.resources.cell import Cell
from btexec.server.resources.reservations import (
    Claim,
    Holder,
    Reservation,
    Reservations,
    ResourceConflict,
)
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import enums, skill_pb2

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext
    from btexec.server.nodes.base import RuntimeNode

WAITING = bt.NODE_STATE_WAITING
RUNNING = bt.NODE_STATE_RUNNING
FAIL = bt.CONFLICT_HANDLING_MODE_FAIL


class BindingError(ValueError):
    """A Task's resources that cannot be bound; `field` is below call_behavior."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


@dataclass
class Equipment:
    """The cell and its reservations, as the executive hands them to the compiler."""

    cell: Cell
    reservations: Reservations


class EquippedSkills:
    """The skill registry plus the cell's equipment: what OperationManager compiles against.
    The compiler finds the equipment here (equipment_of); everything else is the registry."""

    def __init__(self, registry: Any, equipment: Equipment) -> None:
        self._registry = registry
        self.equipment = equipment

    def __getattr__(self, name: str) -> Any:
        return getattr(self._registry, name)

    def get(self, skill_id: str) -> Any:
        return self._registry.get(skill_id)

    async def call(self, *args: Any, **kwargs: Any) -> Any:
        return await self._registry.call(*args, **kwargs)


def equipment_of(skills: object) -> Equipment | None:
    """The equipment the skills come with; None (no reservations) for a bare registry."""
    found = getattr(skills, "equipment", None)
    return found if isinstance(found, Equipment) else None


def bind(
    skill: skill_pb2.Skill | None, call: bt.BehaviorCall, equipment: Equipment, node: str
) -> TaskEquipment | None:
    """The Task's claims, or None when its skill needs nothing; BindingError if a binding is
    wrong. `node` names the Task in messages ("Task 'home' (id 3)")."""
    slots = {slot.name: slot for slot in skill.resources} if skill is not None else {}
    skill_id = call.skill_id
    for slot_name in sorted(call.resources):
        if slot_name not in slots:
            declared = ", ".join(slots) or "none"
            raise BindingError(
                f"resources[{slot_name!r}]",
                f"{node}: skill '{skill_id}' has no resource slot '{slot_name}' "
                f"(its slots: {declared})",
            )
    mode = call.conflict_handling_mode
    if mode not in enums.known(bt.ConflictHandlingMode):
        raise BindingError(
            "conflict_handling_mode", f"{node}: unknown conflict handling mode {mode}"
        )
    if not slots:
        return None
    cell = equipment.cell
    claims: dict[str, Claim] = {}
    for slot in slots.values():
        field = f"resources[{slot.name!r}]"
        name = call.resources.get(slot.name, "")
        if name:
            resource = cell.by_name.get(name)
            if resource is None:
                raise BindingError(
                    field,
                    f"{node}: slot '{slot.name}' of skill '{skill_id}' is bound to '{name}', "
                    f"which the cell does not have (its resources: {cell.describe()}; "
                    "btexec serve --resource TYPE=NAME)",
                )
            if resource.type != slot.type:
                raise BindingError(
                    field,
                    f"{node}: slot '{slot.name}' of skill '{skill_id}' needs a resource of "
                    f"type '{slot.type}', and '{name}' is of type '{resource.type}'",
                )
        else:
            named = cell.by_name.get(slot.name)
            if named is not None and named.type == slot.type:
                resource = named
            else:
                fitting = cell.of_type(slot.type)
                if len(fitting) != 1:
                    which = (
                        f"several: {', '.join(r.name for r in fitting)}; bind one"
                        if fitting
                        else "none (btexec serve --resource TYPE=NAME)"
                    )
                    raise BindingError(
                        field,
                        f"{node}: slot '{slot.name}' of skill '{skill_id}' needs a resource of "
                        f"type '{slot.type}' and the cell has {which}",
                    )
                resource = fitting[0]
        label = f"{resource.label()} (slot {slot.name})"
        known = claims.get(resource.name)
        if known is not None:  # two slots on one resource: one claim, exclusive if either is
            label = f"{known.label[:-1]}, {slot.name})"
            claims[resource.name] = Claim(resource.name, known.shared and slot.shared, label)
        else:
            claims[resource.name] = Claim(resource.name, slot.shared, label)
    return TaskEquipment(tuple(claims.values()), mode == FAIL, equipment.reservations)


class TaskEquipment:
    """One Task's claims and conflict handling, reserved for each of its skill calls."""

    __slots__ = ("claims", "fail", "reservations")

    def __init__(self, claims: Sequence[Claim], fail: bool, reservations: Reservations) -> None:
        self.claims = tuple(claims)
        self.fail = fail
        self.reservations = reservations

    def describe(self) -> str:
        return ", ".join(claim.label for claim in self.claims)

    async def reserve(self, task: RuntimeNode, ctx: ExecutionContext) -> Reservation | Failure:
        """The reservation, after WAITING if it had to; a Failure in FAIL mode. Cancelled
        while waiting, the Task leaves the queue (the CancelledError goes on).

        Leaving WAITING is a node boundary: granted while a suspension is requested (or in
        force), the Task gives the resources back and holds with the operation, so nothing
        moves while it is suspended; on resume it asks again (and may wait again)."""
        holder = Holder(ctx.operation, task.tree_id, task.node_id, task.name)
        waited = False

        def waiting(message: str) -> None:
            nonlocal waited
            waited = True
            task.failure_message = message  # what GetOperation shows while it waits
            if task.state != WAITING:  # asking again after a suspension: still WAITING
                task.transition(ctx, WAITING, bt.FAILURE_REASON_UNSPECIFIED, message)

        try:
            while True:
                try:
                    reservation = await self.reservations.acquire(
                        self.claims, holder, wait=not self.fail, on_wait=waiting
                    )
                except ResourceConflict as conflict:
                    return task.fail(
                        bt.FAILURE_REASON_RESOURCE_CONFLICT,
                        f"{conflict.message} (conflict_handling_mode FAIL)",
                    )
                if not (waited and ctx.suspend_requested):
                    break
                reservation.release()  # the others may use it while this operation is held
                await ctx.hold()
        except asyncio.CancelledError:
            task.failure_message = ""  # CANCELED, no longer waiting for anything
            raise
        if waited:
            task.failure_message = ""
            task.transition(ctx, RUNNING)
        return reservation
