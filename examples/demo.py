"""The demo: an executive, the example skill server, and a real tree, printed live.

Starts every process on free ports, runs one tree that uses Sequence, Retry
with recovery, Loop, Branch on a CEL condition over a skill result and
Parallel, prints each node's state changes, reads results back from the
blackboard, and stops everything.

    make demo        (or: .venv/bin/python examples/demo.py)
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from btexec.client import BT, connect
from launch import executive, skill_server
from web_demo import web_view


def build_tree(skills: object) -> object:
    s = skills  # the catalog: one attribute per skill of the registered servers
    inputs = s.dio_read_input()  # type: ignore[attr-defined]
    enable = s.enable_motion(clear_faults=inputs.result[0])  # type: ignore[attr-defined]
    flaky = s.fail_n_times(tag="demo", n=2)  # type: ignore[attr-defined]
    retry = BT.Retry(max_tries=3, child=flaky, recovery=s.echo(text="recovering"))  # type: ignore[attr-defined]
    pose = s.estimate_pose(
        object="cube",  # type: ignore[attr-defined]
        return_value_key="estimate_pose_result",
    )
    good = BT.Branch(
        if_condition=BT.Blackboard("estimate_pose_result.score > 0.5"),
        then_child=s.echo(text="pose is good"),  # type: ignore[attr-defined]
        else_child=s.echo(text="pose is poor"),
    )  # type: ignore[attr-defined]
    loop = BT.Loop(max_times=3, name="three laps")
    loop.set_do_child(s.echo(text="lap", number=loop.loop_counter))  # type: ignore[attr-defined]
    together = BT.Parallel(
        [
            s.sleep(seconds=0.2),  # type: ignore[attr-defined]
            s.echo(text="while sleeping"),
        ],
        name="together",
    )  # type: ignore[attr-defined]
    return BT.Sequence([inputs, enable, retry, pose, good, loop, together], name="demo"), pose


def main() -> int:
    with (
        skill_server("basic.py") as skills_address,
        executive(skills_address, extra=["--no-world"]) as address,
        web_view(address),  # btexec web: prints its URL
    ):
        solution = connect(address)
        print(f"demo: plaintext on loopback ({address}), no tokens; TLS: docs/security.md")
        tree, pose = build_tree(solution.skills)
        print("running the demo tree; each line is one node state change:")
        solution.executive.run(tree, show_progress=True)  # type: ignore[arg-type]
        z = solution.executive.get_value(pose.result.pose.z)  # type: ignore[attr-defined]
        score = solution.executive.get_value(pose.result.score)  # type: ignore[attr-defined]
        print(f"estimate_pose_result: score {score:.3f}, pose.z {z:.3f}")
        print("demo succeeded")
    return 0


if __name__ == "__main__":
    sys.exit(main())
