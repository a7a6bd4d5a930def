"""Issue 8's fuzz test: thousands of random trees against a real executive, every promise kept.

Each run draws a fresh seed (printed; pytest -s shows it) unless BTEXEC_FUZZ_SEED is set;
BTEXEC_FUZZ_CASE=N replays one case of that seed alone, BTEXEC_FUZZ_TREES sets how many
(default 2,000). The trees cover every node kind, decorator and condition (CEL from
tests/fuzz/cel_grammar.py, all_of/any_of/not, subtree conditions), with random parameters
(some invalid on purpose) and random cancels, suspends, resumes, reruns and deletes while
they run, 20 operations at a time, against `btexec serve --db <file>` and two skill servers.

Asserted for every case: no UNKNOWN or INTERNAL answer; CreateOperation refuses exactly the
flawed trees (INVALID_ARGUMENT); each execution's stream is numbered without gaps and ends
with exactly one terminal operation state, which GetOperation (and WaitOperation) agree
with; every node transition is legal and every node ends terminal or ACCEPTED; health
answers SERVING throughout. Timing (when a cancel lands) is not reproducible, the trees and
plans are.
"""

from __future__ import annotations

import asyncio
import os
import random
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest

from tests.fuzz.driver import Driver, HealthWatch
from tests.fuzz.trees import EXTRA_SKILLS, MAX_DEPTH_FLAG, MAX_NODES_FLAG, generate
from tests.support.processes import BTEXEC, PYTHON, ServerProcess, skill_server_argv, started

CONCURRENCY = 20
REPO = Path(__file__).resolve().parents[2]


def _seed() -> int:
    text = os.environ.get("BTEXEC_FUZZ_SEED", "")
    return int(text) if text else random.SystemRandom().randrange(2**32)


SEED = _seed()


@dataclass
class Cell:
    """How to start the executive (twice, on one record file), and the skill server the
    test stops halfway through the run."""

    argv: list[str]
    extra: ServerProcess

    def without_extra(self) -> list[str]:
        """The argv without the stopped server (serve refuses an unreachable one at start)."""
        at = self.argv.index(self.extra.address)
        return self.argv[: at - 1] + self.argv[at + 1 :]


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    db = tmp_path_factory.mktemp("fuzz") / "fuzz.db"
    extra = str(REPO / "tests" / "skills" / "extra_skills.py")
    with (
        started(skill_server_argv()) as basic,
        started([PYTHON, extra, "--listen", "127.0.0.1:0"]) as more,
    ):
        argv = [
            BTEXEC,
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--db",
            str(db),
            "--no-world",
            "--skill-server",
            basic.address,
            "--skill-server",
            more.address,
            "--max-depth",
            str(MAX_DEPTH_FLAG),
            "--max-nodes",
            str(MAX_NODES_FLAG),
        ]
        yield Cell(argv, more)


async def _loop_lag(channel: grpc.aio.Channel, reset: bool = False) -> float | None:
    """DiagnosticsService's loop-lag maximum, or None where the executive does not have it."""
    try:
        from tests.support.loop_lag import loop_lag_max
    except ImportError:
        return None
    try:
        return await loop_lag_max(channel, reset=reset)
    except grpc.aio.AioRpcError as error:
        if error.code() == grpc.StatusCode.UNIMPLEMENTED:
            return None
        raise


async def test_random_trees_keep_every_promise(
    cell: Cell, capsys: pytest.CaptureFixture[str]
) -> None:
    count = int(os.environ.get("BTEXEC_FUZZ_TREES", "2000"))
    only = os.environ.get("BTEXEC_FUZZ_CASE", "")
    indexes = [int(only)] if only else list(range(count))
    with capsys.disabled():  # the seed shows in `make test` too, not only with -s
        print(f"\nfuzz seed {SEED}: {len(indexes)} trees (replay: BTEXEC_FUZZ_SEED={SEED})")
    began = time.monotonic()
    with started(cell.argv) as executive:
        async with grpc.aio.insecure_channel(executive.address) as channel:
            await _loop_lag(channel, reset=True)
            driver = Driver(channel)
            queue = iter(indexes)

            async def worker() -> None:
                for index in queue:
                    if index >= count // 2 and not driver.gone:
                        # Halfway, one skill server dies: its Tasks must fail cleanly
                        # (SKILL_UNAVAILABLE), and every promise still hold.
                        driver.gone |= EXTRA_SKILLS
                        cell.extra.process.kill()
                    await driver.run(generate(SEED, index))

            with HealthWatch(executive.address) as health:
                await asyncio.gather(*(worker() for _ in range(CONCURRENCY)))
            lag = await _loop_lag(channel)
            took = time.monotonic() - began
            await driver.check_record("before the restart")
        output = executive.output
    with started(cell.without_extra()) as again:  # the same record file, read back by a new process
        async with grpc.aio.insecure_channel(again.address) as channel:
            driver.use(channel)
            await driver.check_record("after a restart")
        output = output + again.output
    stats = driver.stats
    print(
        f"fuzz seed {SEED}: {len(indexes)} trees in {took:.1f} s; outcomes "
        f"{dict(sorted(stats.outcomes.items()))}; {stats.events} events (longest stream "
        f"{stats.longest}: {stats.longest_case}); {stats.costly} refused as too costly"
    )
    print(f"answers: {dict(sorted(stats.codes.items()))}")
    print(f"node transitions: {dict(sorted(stats.moves.items()))}")
    print(f"failures by origin reason: {dict(stats.reasons.most_common())}")
    shown = "not available" if lag is None else f"{lag * 1000:.1f} ms"
    with capsys.disabled():
        print(
            f"fuzz seed {SEED}: {len(indexes)} trees in {took:.1f} s; health {health.checks} "
            f"checks, worst {health.worst * 1000:.1f} ms; loop lag max {shown}"
        )
    tracebacks = [line for line in output if "Traceback" in line or " ERROR " in line]
    problems = driver.problems + [f"seed {SEED}: {f}" for f in health.failures[:5]]
    problems += [
        f"seed {SEED}: the executive logged: {line.strip()[:300]}" for line in tracebacks[:5]
    ]
    assert not problems, (
        f"seed {SEED}: {len(problems)} broken promises (replay: BTEXEC_FUZZ_SEED={SEED}):\n"
        + "\n".join(problems[:25])
    )
    assert health.checks > 0, f"seed {SEED}: no health check ran"
