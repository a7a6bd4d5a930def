"""The message classes of registered skills, built from the descriptors skill servers send.

One private descriptor pool holds the files of every skill server, so the executive never
needs their generated code and a value of one skill's result type can be assigned into
another skill's parameters when both use the same file. Names not in it fall back to the
default pool (well-known types, btexec.v1). Note that a class from this pool is not the
generated class of the same name: compare messages by DESCRIPTOR.full_name, not isinstance.
"""

from __future__ import annotations

from btexec.server.skill_errors import SkillServerRejected, UnknownMessageType
from google.protobuf import any_pb2, descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message


class SkillTypes:
    """The private pool and a cache of the classes built from it."""

    def __init__(self) -> None:
        self._pool = descriptor_pool.DescriptorPool()
        self._files: dict[str, tuple[bytes, str]] = {}  # name -> (serialized proto, sent by)
        self._classes: dict[str, type[Message]] = {}

    @property
    def pool(self) -> descriptor_pool.DescriptorPool:
        return self._pool

    def check(self, files: descriptor_pb2.FileDescriptorSet, source: str) -> None:
        """Raises SkillServerRejected if a file conflicts with one already registered."""
        for file in files.file:
            known = self._files.get(file.name)
            if known is not None and known[0] != file.SerializeToString(deterministic=True):
                raise SkillServerRejected(
                    f"skill server {source} sends '{file.name}' that differs from the one"
                    f" registered from {known[1]}"
                )

    def add(self, files: descriptor_pb2.FileDescriptorSet, source: str) -> None:
        """Adds the files not yet in the pool (same name and content: skipped)."""
        self.check(files, source)
        for file in files.file:
            if file.name in self._files:
                continue
            try:
                self._pool.Add(file)
            except (TypeError, ValueError) as error:
                raise SkillServerRejected(
                    f"skill server {source}: cannot load '{file.name}': {error}"
                ) from None
            self._files[file.name] = (file.SerializeToString(deterministic=True), source)

    def message_class(self, full_name: str) -> type[Message] | None:
        """The class of `full_name`: the skills' pool first, then the default pool."""
        cls = self._classes.get(full_name)
        if cls is not None:
            return cls
        for pool in (self._pool, descriptor_pool.Default()):
            try:
                descriptor = pool.FindMessageTypeByName(full_name)
            except KeyError:
                continue
            cls = message_factory.GetMessageClass(descriptor)
            self._classes[full_name] = cls
            return cls
        return None

    def unpack(self, value: any_pb2.Any) -> Message:
        """The message in `value`; UnknownMessageType if no pool knows its type."""
        full_name = value.type_url.rpartition("/")[2]
        cls = self.message_class(full_name)
        if cls is None:
            raise UnknownMessageType(
                f"unknown message type {full_name or repr(value.type_url)}: no registered skill"
                " server describes it"
            )
        message = cls()
        message.ParseFromString(value.value)
        return message
