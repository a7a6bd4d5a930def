"""connect(): one channel to an executive, its executive and its skills catalog."""

from __future__ import annotations

from types import TracebackType
from typing import Self, Unpack

import grpc
from btexec.client.connection import unary
from btexec.client.credentials import Credentials, Pem
from btexec.client.errors import ExecutiveUnavailable
from btexec.client.executive import Executive
from btexec.client.skills import SkillCall, Skills
from btexec.client.trees import RegisterOptions, listed_trees
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf.message import Message

_CHANNEL_OPTIONS = [
    ("grpc.max_receive_message_length", 64 * 1024 * 1024),
    ("grpc.max_send_message_length", 64 * 1024 * 1024),
]


class Solution:
    """What a notebook works with: ``solution.executive`` and ``solution.skills``."""

    def __init__(self, address: str, channel: grpc.Channel, skills: Skills, timeout: float) -> None:
        self.address = address
        self.channel = channel
        self._timeout = timeout
        self.skills = skills
        self.executive = Executive(channel, skills.registry)

    def update_skills(self) -> Skills:
        """List the registry's skills again (after a skill server registered)."""
        self.skills = _list_skills(self.channel, self.address, self._timeout, self.skills)
        return self.skills

    def register_skill_server(self, address: str) -> Skills:
        """Have the executive add a skill server (host:port), then reload the catalog."""
        stub = skill_pb2_grpc.SkillRegistryStub(self.channel)
        request = skill_pb2.RegisterSkillServerRequest(address=address)
        unary(f"RegisterSkillServer {address}", stub.RegisterSkillServer, request, self._timeout)
        return self.update_skills()

    def register_tree(self, tree: object, **options: Unpack[RegisterOptions]) -> type[SkillCall]:
        """Register a tree (Executive.register_tree, the same keywords), reload the catalog,
        and return the tree's class there (``solution.skills.<id>``)."""
        registered = self.executive.register_tree(tree, **options)
        return self.update_skills()[registered.tree.tree_id]

    def message_class(self, full_name: str) -> type[Message]:
        """A message class of the skills' descriptors (or a well-known one), e.g. for BT.Data."""
        found = self.skills.registry.message_class(full_name)
        if found is None:
            raise LookupError(f"no message type {full_name} in the skills' descriptors")
        return found

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<Solution {self.address}: {len(self.skills)} skills>"


def _list_skills(
    channel: grpc.Channel, address: str, timeout: float, previous: Skills | None = None
) -> Skills:
    """The catalog; a refresh keeps the previous catalog's pool, which the executive uses."""
    stub = skill_pb2_grpc.SkillRegistryStub(channel)
    response = unary(
        f"ListSkills at {address}", stub.ListSkills, skill_pb2.ListSkillsRequest(), timeout
    )
    # Registered trees are called like skills (docs/trees.md): the catalog has them too.
    trees = [tree.skill for tree in listed_trees(channel, timeout)]
    return Skills([*response.skills, *trees], previous.registry if previous is not None else None)


def connect(
    address: str,
    *,
    timeout: float = 10.0,
    token: str | None = None,
    ca_cert: Pem | None = None,
    client_cert: Pem | None = None,
    client_key: Pem | None = None,
) -> Solution:
    """Connect to the executive at host:port and load its skills catalog.

    `token` is sent as `authorization: Bearer TOKEN`; `ca_cert` (a PEM path or bytes) turns
    TLS on, `client_cert`/`client_key` add a client certificate (mTLS). Each not given is
    read from BTEXEC_TOKEN, BTEXEC_CA_CERT, BTEXEC_CLIENT_CERT, BTEXEC_CLIENT_KEY.
    Raises ExecutiveUnavailable when nothing answers within timeout seconds.
    """
    credentials = Credentials.from_env(token, ca_cert, client_cert, client_key)
    channel = credentials.channel(address, _CHANNEL_OPTIONS)
    try:
        grpc.channel_ready_future(channel).result(timeout=timeout)
    except grpc.FutureTimeoutError:
        channel.close()
        raise ExecutiveUnavailable(
            "connect",
            grpc.StatusCode.UNAVAILABLE,
            f"no executive answered at {address} within {timeout} s"
            + (
                " over TLS (is ca_cert the CA that signed its certificate?)"
                if credentials.tls
                else ""
            ),
        ) from None
    try:
        skills = _list_skills(channel, address, timeout)
    except BaseException:
        channel.close()
        raise
    return Solution(address, channel, skills, timeout)
