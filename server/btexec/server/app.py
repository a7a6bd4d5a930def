"""The executive process: every service on one port, plus reflection and health."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import grpc
from btexec.server.budget import BudgetLimits
from btexec.server.compiler import DECODABLE_DEPTH, Limits
from btexec.server.loop_lag import LoopLagMonitor
from btexec.server.operations import OperationError, OperationManager, Retention
from btexec.server.resources.binding import Equipment, EquippedSkills
from btexec.server.resources.cell import PYBULLET_CELL, Cell
from btexec.server.resources.reservations import Reservations
from btexec.server.security.audit import AuditInterceptor, AuditLog
from btexec.server.security.config import Security, SecurityConfig, SecurityError
from btexec.server.services.blackboard_service import MAX_VALUE_BYTES, BlackboardService
from btexec.server.services.executive_service import ExecutiveService
from btexec.server.services.limits import RequestSizeLimit, max_receive_bytes
from btexec.server.services.reflection import enable_reflection
from btexec.server.skill_registry import (
    DEFAULT_REGISTER_TIMEOUT,
    InvalidSkillServerAddress,
    SkillRegistry,
    SkillServerUnavailable,
    check_address,
)
from btexec.server.store.base import Store
from btexec.server.store.memory import MemoryStore
from btexec.skills.health_port import HealthListen, HealthPort, HealthPortError
from btexec.skills.request_decoding import RequestDecoding
from btexec.v1 import blackboard_pb2, blackboard_pb2_grpc, executive_pb2, executive_pb2_grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

if TYPE_CHECKING:
    from btexec.server.tree_registry import TreeRegistry

log = logging.getLogger(__name__)


@dataclass
class Config:
    listen: str = "127.0.0.1:50051"
    skill_servers: list[str] = field(default_factory=list)
    db: str = ":memory:"
    world: bool = True
    world_address: str = ""
    advertise: str = ""
    seed: int = 0
    security: SecurityConfig = field(default_factory=SecurityConfig)
    limits: Limits = field(default_factory=Limits)
    skill_server_wait: float = 10.0
    skill_register_timeout: float = DEFAULT_REGISTER_TIMEOUT
    keep_operations: int = 0
    keep_seconds: float = 0.0
    keep_in_memory: int = Retention.keep_in_memory
    budget: BudgetLimits = field(default_factory=BudgetLimits)
    # The cell's resources (--resource, --resource-file); None: the PyBullet cell's.
    cell: Cell | None = None
    # The cell's name in a PostgreSQL record shared by a fleet (--cell; store/postgres.py),
    # and how long a lost connection to it is ridden out (--db-outage-limit, seconds).
    db_cell: str = ""
    db_outage_limit: float = 30.0
    # A plaintext port serving only grpc.health.v1 (--health-port; btexec.skills.health_port).
    health: HealthListen | None = None


def _check_listen(address: str) -> None:
    """HOST:PORT with a port in 0..65535 (0 picks a free one), before gRPC sees it."""
    try:
        check_address(address, allow_zero=True)
    except InvalidSkillServerAddress:
        raise StartupError(
            f"--listen {address!r}: expected HOST:PORT, e.g. 127.0.0.1:50051"
        ) from None


def _reachable(address: str) -> str:
    """A listen address as a local client dials it (0.0.0.0 / [::] are not dialable)."""
    host, _, port = address.rpartition(":")
    if host in ("0.0.0.0", "[::]", "::", ""):
        return f"127.0.0.1:{port}"
    return address


class StartupError(Exception):
    """The executive cannot start; the message says why and what to change."""


def open_store(db: str, cell: str = "", outage_limit: float = 30.0) -> Store:
    if db.startswith(("postgresql://", "postgres://")):
        return _open_postgres(db, cell, outage_limit)
    if cell:
        raise StartupError(
            f"--cell {cell}: a cell is named only in a PostgreSQL record shared by a fleet "
            "(--db postgresql://...); an SQLite or :memory: record is the executive's own"
        )
    if db == ":memory:":
        return MemoryStore()
    from btexec.server.store.sqlite import SqliteStore, StoreError  # the record (DESIGN §8)

    try:
        return SqliteStore(db)
    except StoreError as error:
        raise StartupError(str(error)) from None


def _open_postgres(db: str, cell: str, outage_limit: float) -> Store:
    """The fleet's record (store/postgres.py), for this executive's cell."""
    from btexec.server.store.postgres import PostgresStore, describe
    from btexec.server.store.sqlite import StoreError

    if not cell:
        raise StartupError(
            f"--db {describe(db)} is a PostgreSQL record shared by many cells: give the cell "
            "this executive drives with --cell NAME (env BTEXEC_CELL)"
        )
    try:
        return PostgresStore(db, cell, outage_limit)
    except StoreError as error:
        raise StartupError(str(error)) from None


class Executive:
    """A running executive; `address` is where it listens."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.address = ""
        self.server: grpc.aio.Server | None = None
        self.registry: SkillRegistry | None = None
        self.manager: OperationManager | None = None
        self.trees: TreeRegistry | None = None  # registered trees (tree_registry.py)
        self._world: Any = None
        self._pruner: asyncio.Task[None] | None = None
        self._store: Store | None = None
        self.loop_lag = LoopLagMonitor()
        self.security: Security | None = None
        self._audit: AuditLog | None = None
        self.equipment: Equipment | None = None
        self._health: health.aio.HealthServicer | None = None
        self.health_port: HealthPort | None = None

    async def start(self, before_serving: Callable[[], None] | None = None) -> None:
        """Start everything, then serve. `before_serving` runs once all is loaded but before
        gRPC takes a call (btexec serve freezes the collector's view there): what exists
        after that point includes the server's per-call state, which must stay collectable.
        """
        config = self.config
        _check_listen(config.listen)
        if config.health is not None:
            try:  # e.g. the main port itself: refused before anything opens
                config.health.address(config.listen)
            except HealthPortError as error:
                raise StartupError(str(error)) from None
        if config.limits.max_depth > DECODABLE_DEPTH:  # such trees could never be decoded
            raise StartupError(
                f"--max-depth {config.limits.max_depth}: at most {DECODABLE_DEPTH} (protobuf "
                "decodes no deeper request)"
            )
        try:  # TLS files, tokens and the plaintext rule: checked before anything opens
            self.security = security = Security(
                config.security, config.listen, config.skill_servers
            )
        except SecurityError as error:
            raise StartupError(str(error)) from None
        self.loop_lag.start()
        store = self._store = open_store(config.db, config.db_cell, config.db_outage_limit)
        self.registry = registry = SkillRegistry(
            world_address=config.world_address, register_timeout=config.skill_register_timeout
        )
        for address in config.skill_servers:
            await self._add_skill_server(registry, address)
        retention = Retention(config.keep_operations, config.keep_seconds, config.keep_in_memory)
        # Reservations live in memory only: a restart releases them (docs/resources.md).
        self.equipment = Equipment(config.cell or Cell(PYBULLET_CELL), Reservations())
        self.manager = manager = OperationManager(
            EquippedSkills(registry, self.equipment),
            registry.unpack,
            store,
            config.limits,
            retention,
            config.budget,
        )
        await self._recover(store)
        from btexec.server.services.tree_registry_service import load_trees
        from btexec.server.tree_registry import TreeRegistry

        self.trees = trees = TreeRegistry()  # before the reload: its trees may call them
        await asyncio.to_thread(load_trees, trees, registry, store)
        manager.trees = trees
        await self._reload_accepted(manager, store)
        manager.prune()
        if config.keep_seconds:
            # Age-based retention also applies to an idle executive.
            self._pruner = asyncio.create_task(self._prune_every(min(config.keep_seconds, 60.0)))
        receive = max_receive_bytes(config.limits.max_tree_bytes, MAX_VALUE_BYTES)
        audit = self._audit = AuditLog(manager.writer, config.keep_seconds)
        self.server = server = grpc.aio.server(
            options=[("grpc.max_receive_message_length", receive)],
            interceptors=[
                AuditInterceptor(audit),  # first: it sees every refusal of those below
                *security.interceptors(),
                RequestSizeLimit(config.limits.max_tree_bytes),  # measures, then decodes
                RequestDecoding(),
            ],
        )
        executive_service = ExecutiveService(manager, self.loop_lag)
        executive_pb2_grpc.add_ExecutiveServiceServicer_to_server(executive_service, server)
        blackboard_pb2_grpc.add_BlackboardServiceServicer_to_server(
            BlackboardService(manager), server
        )
        from btexec.server.services.audit_service import add_audit_service
        from btexec.server.services.diagnostics_service import add_diagnostics_service
        from btexec.server.services.skill_registry_service import add_skill_registry_service
        from btexec.server.services.tree_registry_service import add_tree_registry_service

        names = [
            executive_pb2.DESCRIPTOR.services_by_name["ExecutiveService"].full_name,
            blackboard_pb2.DESCRIPTOR.services_by_name["BlackboardService"].full_name,
            add_skill_registry_service(server, registry),
            add_tree_registry_service(server, trees, registry, manager),
            add_audit_service(server, store, audit),
            add_diagnostics_service(
                server, manager, self.loop_lag, lambda: executive_service.watchers.total
            ),
        ]
        if config.world and not config.world_address:
            from btexec.world.service import serve_world

            self._world = await serve_world(server, seed=config.seed)
            names.append(self._world.service_name)
        elif config.world_address:
            from btexec.server.services.world_proxy import SERVICE, WorldProxy

            self._world = WorldProxy(config.world_address)
            server.add_generic_rpc_handlers((self._world,))
            names.append(SERVICE)
        health_servicer = self._health = health.aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
        names.append(health_pb2.DESCRIPTOR.services_by_name["Health"].full_name)
        enable_reflection(server, names, lambda: getattr(registry, "descriptor_pool", None))
        _check_listen(config.listen)
        try:
            port = security.bind(server, config.listen)
        except (RuntimeError, ValueError) as error:
            raise StartupError(f"cannot listen on {config.listen}: {error}") from None
        host = config.listen.rsplit(":", 1)[0]
        self.address = f"{host}:{port}"
        if config.world and not config.world_address:
            registry.world_address = config.advertise or _reachable(self.address)
        if before_serving is not None:
            before_serving()
        await server.start()
        # a fleet's record: where this cell is
        await asyncio.to_thread(store.announce, config.advertise or _reachable(self.address))
        for name in ["", *names]:
            await health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
        if config.health is not None:  # after the main port: a passing probe means it is up
            self.health_port = HealthPort(health_servicer, config.health)
            try:
                await self.health_port.start(config.listen)
            except HealthPortError as error:
                raise StartupError(str(error)) from None

    def reload_tokens(self) -> None:
        """SIGHUP: re-read the --tokens file; the tokens in force stay if it is bad."""
        if self.security is not None:
            self.security.reload_tokens()

    async def _add_skill_server(self, registry: SkillRegistry, address: str) -> None:
        """Wait a little for a skill server that is still starting, then give up clearly."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.skill_server_wait
        while True:
            try:
                await registry.add_server(address)
                return
            except SkillServerUnavailable as error:
                if loop.time() >= deadline:
                    raise StartupError(str(error)) from None
            except ValueError as error:
                raise StartupError(f"skill server {address}: {error}") from None
            await asyncio.sleep(0.2)

    async def _reload_accepted(self, manager: OperationManager, store: Store) -> None:
        """Operations created but never started before a restart can still be started."""
        accepted = await asyncio.to_thread(
            store.list_operations, [executive_pb2.OPERATION_STATE_ACCEPTED], 1_000_000, ""
        )
        for record in accepted:
            try:
                compiled = await asyncio.to_thread(manager.compile, record.tree)
            except OperationError as error:  # e.g. its skill server is no longer configured
                log.warning("operation %s stays unstartable: %s", record.operation_id, error)
                continue
            manager.add(compiled, record.operation_id, record.create_time, record.creator)

    async def _recover(self, store: Store) -> None:
        """Mark operations that a previous executive left running as failed."""
        try:
            await asyncio.to_thread(store.recover_interrupted)
        except Exception as error:  # the store's errors name the file and what to do
            raise StartupError(f"cannot recover the record: {error}") from None

    async def _prune_every(self, seconds: float) -> None:
        while True:
            await asyncio.sleep(seconds)
            if self.manager is not None:
                self.manager.prune()

    async def stop(self, grace: float = 1.0) -> None:
        await self.loop_lag.stop()
        if self._pruner is not None:
            self._pruner.cancel()
        if self._health is not None:  # both ports answer NOT_SERVING from here on
            await self._health.enter_graceful_shutdown()
        if self.server is not None:
            await self.server.stop(grace)
        if self.health_port is not None:  # after the main port: probes see it drain
            await self.health_port.stop()
        if self._audit is not None:
            self._audit.flush_soon()  # the last calls' entries, before the writer closes
        if self.manager is not None:
            await self.manager.close()  # closes the store after the last write
        elif self._store is not None:
            self._store.close()  # start failed before the manager existed: release the file
        if self._world is not None:
            await self._world.close()
        if self.registry is not None:
            await self.registry.close()
