"""One request must not flood memory or disk (issue 8, class 3), against real processes.

Before backoffs and budgets, an unlimited Retry over a Fail emitted ~120,000-350,000
events/s (+150-470 MB of RSS in 5 s with the memory store, +44-131 MB of SQLite), an
unlimited Retry against a dead skill server made ~4,000-25,000 attempts/s, and a Loop
without an end grew the executive by +160-210 MB in 5 s. Each test reads RSS from
/proc/PID/status, the record's size from its files, and the loop lag from the executive's
DiagnosticsService (printed; run with -s to see the figures).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, wrappers_pb2
from google.protobuf.duration_pb2 import Duration
from google.rpc import code_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.support.floods import (
    MB,
    endless_loop,
    measure,
    metadata,
    retry_over_echo,
    retry_over_fail,
    rss_bytes,
    start,
)
from tests.support.loop_lag import LOOP_LAG_LIMIT, loop_figures_sync, loop_lag_max_sync
from tests.support.processes import (
    BTEXEC,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

SECONDS = 3.0
MAX_EVENTS_PER_SECOND = 50.0  # the default backoff gives ~4/s; a flood gave 100,000s
MAX_RSS_GROWTH = 20 * MB
MAX_RECORD_GROWTH = 1 * MB


@pytest.fixture(params=["memory", "sqlite"])
def executive(
    request: pytest.FixtureRequest, tmp_path: Path
) -> Iterator[tuple[ServerProcess, Path]]:
    db = tmp_path / "record.db"
    store = ":memory:" if request.param == "memory" else str(db)
    with started(executive_argv(extra=["--no-world", "--db", store])) as server:
        yield server, db


def _stop(channel: grpc.Channel, name: str) -> None:
    ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
    if metadata(ops, name).state == ex.OPERATION_STATE_RUNNING:
        ops.CancelOperation(ex.CancelOperationRequest(name=name), timeout=10)


def test_an_unlimited_retry_over_a_failing_child_stays_cheap(
    executive: tuple[ServerProcess, Path],
) -> None:
    server, db = executive
    with grpc.insecure_channel(server.address) as channel:
        loop_lag_max_sync(server.address, reset=True)
        name, cost = measure(channel, server.process.pid, retry_over_fail(), SECONDS, db)
        loop = loop_figures_sync(server.address)
        _stop(channel, name)
    print(f"unlimited retry over a Fail: {cost.describe()}; {loop}")
    assert cost.state == ex.OPERATION_STATE_RUNNING  # it keeps retrying, slowly
    assert cost.events_per_second <= MAX_EVENTS_PER_SECOND
    assert cost.rss_growth <= MAX_RSS_GROWTH
    assert cost.record_growth <= MAX_RECORD_GROWTH
    assert loop.hold <= LOOP_LAG_LIMIT, loop


def test_an_unlimited_retry_against_a_dead_skill_server_makes_a_few_attempts_a_second() -> None:
    with started(skill_server_argv()) as skills:
        argv = executive_argv(skills.address, extra=["--no-world"])
        with started(argv) as server, grpc.insecure_channel(server.address) as channel:
            skills.stop()  # registered, then gone: every call fails at once
            name, cost = measure(channel, server.process.pid, retry_over_echo(), SECONDS)
            board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
            counter = board.GetValue(bb.GetValueRequest(operation=name, key="tries"), timeout=10)
            _stop(channel, name)
    tries = wrappers_pb2.Int64Value()
    counter.value.Unpack(tries)
    attempts = tries.value + 1  # the counter is 0-based
    rate = attempts / cost.seconds
    print(f"dead skill server: {attempts} attempts in {cost.seconds:.1f} s ({rate:.1f}/s)")
    assert cost.state == ex.OPERATION_STATE_RUNNING
    assert attempts >= 2 and rate <= 3.0


def test_a_loop_without_end_is_failed_by_the_budget_while_the_rest_goes_on(
    tmp_path: Path,
) -> None:
    """With the default budgets and the default (SQLite) store."""
    db = tmp_path / "record.db"
    with (
        started(executive_argv(extra=["--no-world", "--db", str(db)])) as server,
        grpc.insecure_channel(server.address) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        health = health_pb2_grpc.HealthStub(channel)
        bystander = start(ops, retry_over_fail())  # an ordinary long-running operation
        pid = server.process.pid
        rss_before = rss_bytes(pid)
        answers: list[float] = []
        stop = threading.Event()

        def keep_asking() -> None:  # health and the other operation, all through the flood
            while not stop.is_set():
                began = time.monotonic()
                check = health.Check(health_pb2.HealthCheckRequest(), timeout=5)
                assert check.status == health_pb2.HealthCheckResponse.SERVING
                assert metadata(ops, bystander).state == ex.OPERATION_STATE_RUNNING
                answers.append(time.monotonic() - began)
                stop.wait(0.05)

        asker = threading.Thread(target=keep_asking, daemon=True)
        loop_lag_max_sync(server.address, reset=True)
        began = time.monotonic()
        flood = start(ops, endless_loop())
        asker.start()
        try:
            ended = ops.WaitOperation(
                ex.WaitOperationRequest(name=flood, timeout=Duration(seconds=30)), timeout=40
            )
        finally:
            stop.set()
            asker.join(10)
        took = time.monotonic() - began
        loop = loop_figures_sync(server.address)
        rss_growth = rss_bytes(pid) - rss_before
        final = metadata(ops, flood)
        assert metadata(ops, bystander).state == ex.OPERATION_STATE_RUNNING
        _stop(channel, bystander)
    print(
        f"loop without end: {ex.OperationState.Name(final.state)} after "
        f"{took:.2f} s and {final.last_sequence} events, RSS "
        f"+{rss_growth / MB:.1f} MB; {len(answers)} health+GetOperation answers, slowest "
        f"{max(answers) * 1000:.0f} ms; {loop}"
    )
    assert ended.done and ended.error.code == code_pb2.RESOURCE_EXHAUSTED
    assert "RESOURCE_EXHAUSTED" in ended.error.message
    assert "--max-events-per-second" in ended.error.message
    assert took < 10.0
    assert answers and max(answers) < 1.0
    assert rss_growth <= 60 * MB
    assert loop.hold <= LOOP_LAG_LIMIT, loop


def test_update_value_past_the_blackboard_budget_is_resource_exhausted() -> None:
    extra = ["--no-world", "--max-blackboard-bytes", "4K"]
    with (
        started(executive_argv(extra=extra)) as server,
        grpc.insecure_channel(server.address) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
        created = ops.CreateOperation(
            ex.CreateOperationRequest(behavior_tree=retry_over_fail()), timeout=10
        )

        def write(key: str, size: int) -> None:
            value = any_pb2.Any()
            value.Pack(wrappers_pb2.BytesValue(value=b"x" * size))
            request = bb.UpdateValueRequest(operation=created.name, key=key, value=value)
            board.UpdateValue(request, timeout=10)

        write("a", 3000)
        with pytest.raises(grpc.RpcError) as refused:
            write("b", 2000)
        assert refused.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "--max-blackboard-bytes" in (refused.value.details() or "")
        assert "4 KiB" in (refused.value.details() or "")
        write("a", 3500)  # replacing a value is measured as a replacement
        keys = board.ListValues(bb.ListValuesRequest(operation=created.name), timeout=10)
        assert [v.key for v in keys.values] == ["a"]
        assert metadata(ops, created.name).state == ex.OPERATION_STATE_ACCEPTED  # untouched


def test_serve_help_lists_every_budget_with_its_default() -> None:
    import subprocess

    shown = subprocess.run(
        [BTEXEC, "serve", "--help"], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    for flag, default in [
        ("--max-events-per-operation", "1000000000"),
        ("--max-events-per-second", "10000"),
        ("--max-record-bytes-per-operation", "32 GiB"),
        ("--max-blackboard-bytes", "64 MiB"),
    ]:
        assert flag in shown
        section = shown[shown.rindex(flag) :]  # its entry, after the usage line
        assert f"default {default}" in " ".join(section.split()[:40])
    bad = subprocess.run(
        [BTEXEC, "serve", "--max-blackboard-bytes", "12X"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "'12X' is not a size" in bad.stderr


def test_a_long_run_keeps_a_bounded_history_in_memory_with_the_memory_store() -> None:
    """The rate budget off, a Loop runs past 500,000 events: the EventLog keeps at most
    ~100k, the memory store 100k (as plain tuples), so RSS stops growing (before: ~220 bytes
    per event for ever, +150 MB per 700k events)."""
    extra = ["--no-world", "--max-events-per-second", "0"]
    with (
        started(executive_argv(extra=extra)) as server,
        grpc.insecure_channel(server.address) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        pid = server.process.pid
        before = rss_bytes(pid)
        name = start(ops, endless_loop())
        deadline = time.monotonic() + 30
        meta = metadata(ops, name)
        while meta.last_sequence < 500_000 and time.monotonic() < deadline:
            time.sleep(0.2)  # sampling a count over wall-clock time, not waiting for an event
            meta = metadata(ops, name)
        growth = rss_bytes(pid) - before
        _stop(channel, name)
    print(f"long run: {meta.last_sequence} events, RSS +{growth / MB:.1f} MB")
    assert meta.last_sequence >= 500_000
    assert growth <= 60 * MB
