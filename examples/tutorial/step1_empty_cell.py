"""Step 1: an empty cell. An executive with its PyBullet world, and no skills yet."""

from __future__ import annotations

import grpc
from btexec.client import connect
from btexec.v1 import world_pb2, world_pb2_grpc
from cell import empty_cell

with empty_cell() as address:
    solution = connect(address)
    print(f"skills: {len(solution.skills)}")
    with grpc.insecure_channel(address) as channel:
        world = world_pb2_grpc.WorldServiceStub(channel)
        listed = world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30)
    for obj in listed.objects:
        print(f"{obj.name}: in the tray: {obj.in_tray}")
