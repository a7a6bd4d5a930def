"""Server reflection that also knows the skills' message types.

grpcurl users write skill parameters as JSON Any (`"@type": ".../EchoParams"`),
which grpcurl can only encode if reflection describes that type. The
executive's own API is in the default pool; skill messages are in the
registry's private pool; this looks in both.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import grpc
from google.protobuf import descriptor_pool
from grpc_reflection.v1alpha import reflection


class ChainedPool:
    """The lookups reflection makes, tried on each pool in turn."""

    def __init__(self, pools: Callable[[], Sequence[descriptor_pool.DescriptorPool]]) -> None:
        self._pools = pools

    def _first(self, method: str, *args: Any) -> Any:
        error: KeyError | None = None
        for pool in self._pools():
            try:
                return getattr(pool, method)(*args)
            except KeyError as missing:
                error = missing
        raise error or KeyError(args[0] if args else method)

    def FindFileByName(self, name: str) -> Any:
        return self._first("FindFileByName", name)

    def FindFileContainingSymbol(self, symbol: str) -> Any:
        try:
            return self._first("FindFileContainingSymbol", symbol)
        except KeyError:
            # A method name (pkg.Service.Method): the file of its service.
            service = symbol.rpartition(".")[0]
            return self._first("FindServiceByName", service).file

    def FindMessageTypeByName(self, name: str) -> Any:
        return self._first("FindMessageTypeByName", name)

    def FindExtensionByNumber(self, message: Any, number: int) -> Any:
        return self._first("FindExtensionByNumber", message, number)

    def FindAllExtensions(self, message: Any) -> Any:
        return self._first("FindAllExtensions", message)


def enable_reflection(
    server: grpc.aio.Server,
    service_names: Sequence[str],
    skill_pool: Callable[[], descriptor_pool.DescriptorPool | None],
) -> None:
    def pools() -> list[descriptor_pool.DescriptorPool]:
        extra = skill_pool()
        return [descriptor_pool.Default()] + ([extra] if extra is not None else [])

    reflection.enable_server_reflection(
        [*service_names, reflection.SERVICE_NAME], server, pool=ChainedPool(pools)
    )
