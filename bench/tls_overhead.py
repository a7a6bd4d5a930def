"""Per-Task overhead with TLS and tokens, divided by the same run in plaintext.

Two cells side by side, each a real executive in front of a real skill server
(examples/skills/basic.py): one all plaintext, one secured the way docs/security.md
describes (TLS on both, tokens on the executive, the executive's shared token towards the
skill server). A Sequence of N noop Tasks is run through the client on each, interleaved
(each round runs both, in alternating order) so both see the same machine load; the ratio
is the median over rounds of secure per-Task time / plaintext per-Task time.

    .venv/bin/python bench/tls_overhead.py [--tasks 200] [--repeats 21]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.client import BT, connect
from btexec.client.solution import Solution

from tests.support.processes import BTEXEC, executive_argv, skill_server_argv, started

TARGET = 1.15


def _tokens(kit: Path) -> dict[str, str]:
    done = subprocess.run(
        [BTEXEC, "dev-certs", str(kit)], capture_output=True, text=True, check=True
    )
    return {f[0]: f[2] for f in (line.split() for line in done.stdout.splitlines()) if len(f) == 3}


CLOCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (where the extra time goes)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK


def per_task_ms(solution: Solution, tree: object, tasks: int) -> float:
    started_at = time.perf_counter()
    solution.executive.run(tree, timeout=300)
    return (time.perf_counter() - started_at) / tasks * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        kit = Path(tmp) / "dev"
        tokens = _tokens(kit)
        tls = ["--tls-cert", str(kit / "server.pem"), "--tls-key", str(kit / "server.key")]
        secure_skills = skill_server_argv(
            "basic.py", *tls, "--executive-token-hash", str(kit / "executive.token.sha256")
        )
        secure_extra = [
            "--no-world",
            *tls,
            "--tokens",
            str(kit / "tokens"),
            "--skill-tls-ca",
            str(kit / "ca.pem"),
            "--skill-token-file",
            str(kit / "executive.token"),
        ]
        with (
            started(skill_server_argv()) as plain_skills,
            started(executive_argv(plain_skills.address, extra=["--no-world"])) as plain,
            started(secure_skills) as tls_skills,
            started(executive_argv(tls_skills.address, extra=secure_extra)) as secure,
        ):
            cells = {
                "plaintext": connect(plain.address),
                "TLS+tokens": connect(
                    secure.address, token=tokens["operator"], ca_cert=str(kit / "ca.pem")
                ),
            }
            trees = {
                name: BT.Sequence([s.skills.noop() for _ in range(args.tasks)])
                for name, s in cells.items()
            }
            for name, solution in cells.items():  # warm up both
                per_task_ms(solution, trees[name], args.tasks)
            times: dict[str, list[float]] = {name: [] for name in cells}
            pids = {
                "plaintext": (plain.process.pid, plain_skills.process.pid),
                "TLS+tokens": (secure.process.pid, tls_skills.process.pid),
            }
            cpu: dict[str, list[float]] = {name: [0.0, 0.0, 0.0] for name in cells}
            for round_ in range(args.repeats):
                order = list(cells.items())
                for name, solution in order if round_ % 2 else reversed(order):
                    before = [cpu_seconds(pid) for pid in (*pids[name], os.getpid())]
                    times[name].append(per_task_ms(solution, trees[name], args.tasks))
                    after = [cpu_seconds(pid) for pid in (*pids[name], os.getpid())]
                    for index, (a, b) in enumerate(zip(after, before, strict=True)):
                        cpu[name][index] += (a - b) / args.tasks / args.repeats * 1e3
    medians = {name: statistics.median(values) for name, values in times.items()}
    paired = [t / p for t, p in zip(times["TLS+tokens"], times["plaintext"], strict=True)]
    for name, values in times.items():
        shown = ", ".join(f"{v:.3f}" for v in values)
        print(f"{name}: {medians[name]:.3f} ms per Task (median; runs: {shown})")
        executive, skills, client = cpu[name]
        print(
            f"  CPU per Task: executive {executive:.3f} ms, skill server {skills:.3f} ms, "
            f"client {client:.3f} ms (means)"
        )
    cpu_ratio = sum(cpu["TLS+tokens"]) / sum(cpu["plaintext"])
    print(f"CPU per Task, all three processes: ratio {cpu_ratio:.2f} (less noisy than wall time)")
    print(f"medians: {medians['TLS+tokens'] / medians['plaintext']:.2f} (secure / plaintext)")
    # Each round runs both cells back to back (order alternating): the median of the
    # per-round ratios cancels the machine's slow swings in load.
    ratio = statistics.median(paired)
    print(f"bench tls_overhead: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    main()
