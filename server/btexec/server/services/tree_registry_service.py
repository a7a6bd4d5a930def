"""The TreeRegistry gRPC service: register, list, get and delete reusable trees.

A registration is validated as CreateOperation validates a tree (the same compiler, with
the candidate registered, so a call back to it anywhere down its calls is refused as
recursion), written to the record, and only then answered and visible to new operations
(DESIGN §10: nothing is told before it is durable). Registrations and deletions take one
lock: two registrations validated side by side could otherwise close a cycle neither saw.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import cast

import grpc
from btexec.server.compiler import TreeError, compile_tree
from btexec.server.debugging import check_tree
from btexec.server.names import too_long
from btexec.server.operations import OperationManager
from btexec.server.services.errors import Context, abort_code
from btexec.server.skill_registry import SkillRegistry
from btexec.server.store.base import Store, TreeRecord
from btexec.server.tree_registry import (
    RegisteredTree,
    SignatureError,
    TreeRegistry,
    build,
    check_tree_id,
)
from btexec.v1 import tree_registry_pb2 as tr
from btexec.v1 import tree_registry_pb2_grpc as tr_grpc
from google.protobuf.descriptor import Descriptor

log = logging.getLogger(__name__)
SERVICE_NAME = tr.DESCRIPTOR.services_by_name["TreeRegistry"].full_name


def descriptor_lookup(skills: SkillRegistry) -> Callable[[str], Descriptor | None]:
    """Message types by full name for signatures: the skills' pool, then the default one."""

    def lookup(full_name: str) -> Descriptor | None:
        cls = skills.message_class(full_name)
        return None if cls is None else cast(Descriptor, cls.DESCRIPTOR)

    return lookup


def load_trees(trees: TreeRegistry, skills: SkillRegistry, store: Store) -> None:
    """At start: the record's trees into the registry. One whose signature names a message
    no skill server describes now is left out with a warning (it stays in the record, and
    is back once registered again)."""
    lookup = descriptor_lookup(skills)
    for record in store.trees():
        try:
            trees.put(build(record.tree, lookup, record.register_time))
        except SignatureError as error:
            log.warning("registered tree %s cannot be loaded: %s", record.tree_id, error)


class TreeRegistryServicer(tr_grpc.TreeRegistryServicer):
    def __init__(
        self, trees: TreeRegistry, skills: SkillRegistry, manager: OperationManager
    ) -> None:
        self._trees = trees
        self._skills = skills
        self._manager = manager
        self._lock = asyncio.Lock()

    def describe(self, registered: RegisteredTree) -> tr.RegisteredTree:
        answer = tr.RegisteredTree(
            tree=registered.tree,
            skill=registered.skill,
            calls=registered.calls(lambda tree_id: self._trees.get(tree_id) is not None),
        )
        answer.register_time.FromNanoseconds(int(registered.register_time * 1e9))
        return answer

    async def RegisterTree(
        self, request: tr.RegisterTreeRequest, context: Context
    ) -> tr.RegisteredTree:
        if not request.HasField("tree"):
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, "tree: required")
        tree_id = request.tree.tree_id
        if problem := check_tree_id(tree_id):
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, f"tree.{problem}")
        skill = self._skills.get(tree_id)
        if skill is not None:
            await abort_code(
                context,
                grpc.StatusCode.ALREADY_EXISTS,
                f"tree_id '{tree_id}' is a skill of the server at {skill.address}; a Task "
                "calls skills and trees by one id, so a tree cannot take it",
            )
        try:
            registered = build(request.tree, descriptor_lookup(self._skills))
        except SignatureError as error:
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, str(error))
        async with self._lock:
            problem = await asyncio.to_thread(self._validate, registered)
            if problem:
                await abort_code(
                    context, grpc.StatusCode.INVALID_ARGUMENT, f"tree '{tree_id}': {problem}"
                )
            record = TreeRecord(tree_id, registered.tree, registered.register_time)
            await self._write(context, f"tree '{tree_id}'", self._manager.save_tree(record))
            self._trees.put(registered)
        return self.describe(registered)

    def _validate(self, registered: RegisteredTree) -> str:
        """Why the tree cannot be registered ('' if it can): compiled as an operation would
        be, with it registered (so recursion through it shows)."""
        manager = self._manager
        try:
            compiled = compile_tree(
                registered.tree,
                self._skills,
                manager.resolve,
                manager.limits,
                self._trees.with_candidate(registered),
                within=registered.tree_id,
            )
        except TreeError as error:
            return str(error)
        return check_tree(compiled)

    async def ListTrees(
        self, request: tr.ListTreesRequest, context: Context
    ) -> tr.ListTreesResponse:
        return tr.ListTreesResponse(trees=[self.describe(t) for t in self._trees.all()])

    async def GetTree(self, request: tr.GetTreeRequest, context: Context) -> tr.RegisteredTree:
        return self.describe(await self._find(request.id, context))

    async def DeleteTree(
        self, request: tr.DeleteTreeRequest, context: Context
    ) -> tr.DeleteTreeResponse:
        async with self._lock:
            registered = await self._find(request.id, context)
            tree_id = registered.tree_id
            await self._write(
                context, f"the deletion of tree '{tree_id}'", self._manager.delete_tree(tree_id)
            )
            self._trees.remove(tree_id)
        return tr.DeleteTreeResponse()

    async def _find(self, tree_id: str, context: Context) -> RegisteredTree:
        if not tree_id:
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, "id: required")
        if problem := too_long(tree_id, "id"):
            await abort_code(context, grpc.StatusCode.INVALID_ARGUMENT, problem)
        registered = self._trees.get(tree_id)
        if registered is None:
            known = ", ".join(self._trees.ids()) or "none"
            await abort_code(
                context,
                grpc.StatusCode.NOT_FOUND,
                f"tree '{tree_id}' not found (registered: {known})",
            )
        return registered

    async def _write(self, context: Context, what: str, write: Awaitable[None]) -> None:
        """Await the manager's store write; a failure is the caller's UNAVAILABLE and
        nothing changes in memory."""
        try:
            await write
        except Exception as error:  # the store's errors name the file
            await abort_code(context, grpc.StatusCode.UNAVAILABLE, f"cannot record {what}: {error}")


def add_tree_registry_service(
    server: grpc.aio.Server, trees: TreeRegistry, skills: SkillRegistry, manager: OperationManager
) -> str:
    """Adds the TreeRegistry service to `server`; returns its full name (for reflection)."""
    tr_grpc.add_TreeRegistryServicer_to_server(TreeRegistryServicer(trees, skills, manager), server)
    return SERVICE_NAME
