"""The reservation queue on its own (no processes: it is plain asyncio): all or nothing,
first come first served, shared and exclusive claims, a cancelled waiter leaving the queue."""

from __future__ import annotations

import asyncio

import pytest
from btexec.server.resources.reservations import (
    Claim,
    Holder,
    Reservation,
    Reservations,
    ResourceConflict,
)

ARM = Claim("panda", False, "arm 'panda' (slot arm)")
HAND = Claim("panda_hand", False, "gripper 'panda_hand' (slot gripper)")
LOOK = Claim("camera", True, "camera 'camera' (slot camera)")
CAMERA_EXCLUSIVE = Claim("camera", False, "camera 'camera' (slot camera)")


def holder(node: int) -> Holder:
    return Holder("operations/x", "root", node, f"task {node}")


async def settle() -> None:
    """Let every woken waiter run (each grant wakes a future; its task runs next)."""
    for _ in range(5):
        await asyncio.sleep(0)


def test_waiters_are_granted_in_arrival_order_and_nobody_overtakes() -> None:
    async def run() -> list[int]:
        reservations = Reservations()
        first = await reservations.acquire([ARM], holder(1))
        order: list[int] = []
        messages: dict[int, str] = {}

        async def wait(node: int, claims: list[Claim]) -> Reservation:
            got = await reservations.acquire(
                claims, holder(node), on_wait=lambda text: messages.__setitem__(node, text)
            )
            order.append(node)
            return got

        arm_and_hand = asyncio.create_task(wait(2, [ARM, HAND]))
        await settle()
        hand_only = asyncio.create_task(wait(3, [HAND]))  # hand is free, but 2 waits for it
        await settle()
        assert order == [] and set(messages) == {2, 3}
        assert "arm 'panda' (slot arm) held by operations/x tree 'root' node 1" in messages[2]
        assert "queued behind operations/x tree 'root' node 2 'task 2'" in messages[3]
        first.release()
        (await arm_and_hand).release()
        (await hand_only).release()
        return order

    assert asyncio.run(run()) == [2, 3]


def test_shared_claims_hold_together_and_an_exclusive_one_waits_for_them() -> None:
    async def run() -> None:
        reservations = Reservations()
        one = await reservations.acquire([LOOK], holder(1))
        two = await reservations.acquire([LOOK], holder(2))  # shared: granted at once
        assert [h.node_id for h in reservations.holders("camera")] == [1, 2]
        with pytest.raises(ResourceConflict) as conflict:
            await reservations.acquire([CAMERA_EXCLUSIVE], holder(3), wait=False)
        assert "node 1 'task 1'" in conflict.value.message
        assert "node 2 'task 2'" in conflict.value.message
        exclusive = asyncio.create_task(reservations.acquire([CAMERA_EXCLUSIVE], holder(3)))
        await settle()
        late_shared = asyncio.create_task(reservations.acquire([LOOK], holder(4)))
        await settle()
        assert not exclusive.done() and not late_shared.done()  # 4 does not overtake 3
        one.release()
        await settle()
        assert not exclusive.done()
        two.release()
        (await exclusive).release()
        (await late_shared).release()
        assert reservations.holders("camera") == [] and reservations.waiters() == []

    asyncio.run(run())


def test_a_cancelled_waiter_leaves_the_queue_and_those_behind_it_go_on() -> None:
    async def run() -> None:
        reservations = Reservations()
        first = await reservations.acquire([ARM], holder(1))
        cancelled = asyncio.create_task(reservations.acquire([ARM], holder(2)))
        await settle()
        behind = asyncio.create_task(reservations.acquire([ARM], holder(3)))
        await settle()
        assert [h.node_id for h in reservations.waiters()] == [2, 3]
        cancelled.cancel()
        await settle()
        assert [h.node_id for h in reservations.waiters()] == [3]
        first.release()
        got = await behind
        assert [h.node_id for h in reservations.holders("panda")] == [3]
        got.release()
        got.release()  # a second release does nothing
        assert reservations.holders("panda") == []

    asyncio.run(run())


def test_fail_mode_conflicts_with_an_earlier_waiter_too() -> None:
    async def run() -> None:
        reservations = Reservations()
        arm = await reservations.acquire([ARM], holder(1))
        waiter = asyncio.create_task(reservations.acquire([ARM, HAND], holder(2)))
        await settle()
        with pytest.raises(ResourceConflict) as conflict:  # hand is free, 2 waits for it
            await reservations.acquire([HAND], holder(3), wait=False)
        assert "queued behind operations/x tree 'root' node 2" in conflict.value.message
        arm.release()
        (await waiter).release()

    asyncio.run(run())
