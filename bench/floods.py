"""What one flooding request costs the executive (issue 8, defect class 3).

Starts a real executive (memory store, then a SQLite file) and runs, one at a time for
--seconds each: an unlimited Retry over a Fail with the default backoff, the same with an
empty backoff (retries back to back: what every unlimited Retry did before backoffs; the
event budget must stop it), and a Loop without an end over a Data node. Then a Retry over
a skill whose server was killed. Prints events/s, RSS growth (/proc/PID/status), record
growth and the loop-lag maximum (DiagnosticsService) for each.

    .venv/bin/python bench/floods.py [--seconds 5] [--serve-arg=--max-events-per-second=...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc

from tests.support.floods import (
    endless_loop,
    measure,
    metadata,
    retry_over_echo,
    retry_over_fail,
)
from tests.support.loop_lag import loop_lag_max_sync
from tests.support.processes import executive_argv, skill_server_argv, started

TARGET_EVENTS_PER_SECOND = 100.0  # an unlimited Retry over a failing child, default backoff


def _cases() -> list[tuple[str, bt.BehaviorTree]]:
    return [
        ("retry, default backoff", retry_over_fail()),
        ("retry, back to back", retry_over_fail(bt.Backoff())),
        ("loop without end", endless_loop()),
    ]


def _run(store: str, seconds: float, serve_args: list[str], folder: Path) -> float:
    db = folder / f"{store}.db"
    extra = ["--no-world", "--db", ":memory:" if store == "memory" else str(db), *serve_args]
    worst = 0.0
    with (
        started(executive_argv(extra=extra)) as executive,
        grpc.insecure_channel(executive.address) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        for label, tree in _cases():
            loop_lag_max_sync(executive.address, reset=True)
            name, cost = measure(
                channel, executive.process.pid, tree, seconds, db if store == "sqlite" else None
            )
            if metadata(ops, name).state == ex.OPERATION_STATE_RUNNING:
                ops.CancelOperation(ex.CancelOperationRequest(name=name))
            lag = loop_lag_max_sync(executive.address)
            print(f"{store:6} {label:24} {cost.describe()}; loop lag max {lag * 1e3:.1f} ms")
            if label == "retry, default backoff":
                worst = cost.events_per_second
    return worst


def _dead_server(seconds: float, serve_args: list[str]) -> None:
    with started(skill_server_argv()) as skills:
        argv = executive_argv(skills.address, extra=["--no-world", *serve_args])
        with started(argv) as executive, grpc.insecure_channel(executive.address) as channel:
            skills.stop()
            for label, backoff in (("default backoff", None), ("back to back", bt.Backoff())):
                name, cost = measure(
                    channel, executive.process.pid, retry_over_echo(backoff), seconds
                )
                tries = (cost.events - 2) / 3  # each try: the Task's SELECTED, RUNNING, FAILED
                ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
                if metadata(ops, name).state == ex.OPERATION_STATE_RUNNING:
                    ops.CancelOperation(ex.CancelOperationRequest(name=name))
                print(
                    f"dead skill server, {label}: ~{tries / cost.seconds:,.0f} attempts/s; "
                    f"{cost.describe()}"
                )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--serve-arg", action="append", default=[])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        rates = [
            _run(store, args.seconds, args.serve_arg, Path(folder))
            for store in ("memory", "sqlite")
        ]
    _dead_server(args.seconds, args.serve_arg)
    ratio = max(rates) / TARGET_EVENTS_PER_SECOND
    print(f"bench floods: ratio {ratio:.2f} (target 1.0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
