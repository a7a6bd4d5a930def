"""The client's own descriptor pool for the skills' messages.

Skill servers are separate programs: their parameter and return messages reach
the client only as FileDescriptorSets in the registry's Skill entries. They go
into a pool private to one catalog, never into the process-wide default pool,
so two connections (or two versions of a skill) cannot collide there.
"""

from __future__ import annotations

from google.protobuf import any_pb2, descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor
from google.protobuf.message import Message


class ProtoRegistry:
    """Message types from FileDescriptorSets, falling back to the default pool.

    Files are shared between skills when identical; a file that differs from one
    already loaded (another version of the same .proto) goes into a pool of its
    own for that skill.
    """

    def __init__(self) -> None:
        self._pools: list[descriptor_pool.DescriptorPool] = [descriptor_pool.DescriptorPool()]
        self._files: list[dict[str, bytes]] = [{}]

    def add_file_set(
        self, file_set: descriptor_pb2.FileDescriptorSet, owner: str
    ) -> descriptor_pool.DescriptorPool:
        """Load a set's files (dependencies first); returns the pool they are in."""
        files = {file.name: file for file in file_set.file}
        for index, loaded in enumerate(self._files):
            if all(
                loaded.get(name, file.SerializeToString(deterministic=True))
                == file.SerializeToString(deterministic=True)
                for name, file in files.items()
            ):
                self._load(index, files, owner)
                return self._pools[index]
        self._pools.append(descriptor_pool.DescriptorPool())
        self._files.append({})
        self._load(len(self._pools) - 1, files, owner)
        return self._pools[-1]

    def _load(
        self, index: int, files: dict[str, descriptor_pb2.FileDescriptorProto], owner: str
    ) -> None:
        load_files(self._pools[index], files, self._files[index], f"skill {owner}")

    def find_descriptor(
        self, full_name: str, prefer: descriptor_pool.DescriptorPool | None = None
    ) -> Descriptor | None:
        """The message descriptor of that name: from the preferred pool (a skill's own),
        else the skills' pools in order, else the default pool. Well-known types come
        from the default pool first, so values are the usual classes (struct_pb2.ListValue)."""
        pools = [prefer] if prefer is not None else []
        default = descriptor_pool.Default()
        first = [default] if full_name.startswith("google.protobuf.") else []
        for pool in (*first, *pools, *self._pools, default):
            try:
                return pool.FindMessageTypeByName(full_name)
            except KeyError:
                continue
        return None

    def message_class(
        self, full_name: str, prefer: descriptor_pool.DescriptorPool | None = None
    ) -> type[Message] | None:
        descriptor = self.find_descriptor(full_name, prefer)
        return None if descriptor is None else message_factory.GetMessageClass(descriptor)

    def unpack(self, value: any_pb2.Any) -> Message:
        """The message inside an Any, as its class from this registry (the Any if unknown)."""
        message_class = self.message_class(value.TypeName())
        if message_class is None:
            return value
        message = message_class()
        message.ParseFromString(value.value)
        return message


def load_files(
    pool: descriptor_pool.DescriptorPool,
    files: dict[str, descriptor_pb2.FileDescriptorProto],
    loaded: dict[str, bytes],
    owner: str,
) -> None:
    """Add `files` to `pool`, each after its dependencies; a dependency `files` lacks (a
    well-known type) comes from the default pool. `loaded` records what the pool holds.
    Raises ValueError naming `owner`."""

    def load(name: str, chain: tuple[str, ...]) -> None:
        if name in loaded:
            return
        if name in chain:
            raise ValueError(f"{owner}: descriptor files import each other: {chain}")
        file = files.get(name)
        if file is None:
            file = _default_file(name, owner)
        for dependency in file.dependency:
            load(dependency, (*chain, name))
        try:
            pool.Add(file)
        except TypeError as error:
            raise ValueError(f"{owner}: cannot load {name}: {error}") from None
        loaded[name] = file.SerializeToString(deterministic=True)

    for name in files:
        load(name, ())


def _default_file(name: str, owner: str) -> descriptor_pb2.FileDescriptorProto:
    """A dependency missing from a set, taken from the default pool (well-known types)."""
    try:
        found = descriptor_pool.Default().FindFileByName(name)
    except KeyError:
        raise ValueError(
            f"{owner}: its descriptors import {name}, which is not in its FileDescriptorSet"
        ) from None
    file = descriptor_pb2.FileDescriptorProto()
    found.CopyToProto(file)
    return file
