"""The web view beside a running cell: the pick-and-place, watched in a browser.

    .venv/bin/python examples/web_demo.py          (one pick-and-place, then stop)
    .venv/bin/python examples/web_demo.py --live   (re-run it on a freshly reset world until
                                                    Ctrl-C: `make demo-live`)

Starts the robot skill server, an executive with the PyBullet world and `btexec web`, prints
the web view's URL, then runs the tree. `web_view(address)` is what examples/demo.py uses.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import grpc
from btexec.v1 import world_pb2, world_pb2_grpc

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from launch import executive, skill_server  # noqa: E402

from tests.support.processes import BTEXEC, started  # noqa: E402


@contextlib.contextmanager
def web_view(address: str, listen: str = "127.0.0.1:0") -> Iterator[str]:
    """`btexec web` in front of the executive at `address`; yields its URL (printed)."""
    argv = [BTEXEC, "web", "--listen", listen, "--executive", address]
    with started(argv, ready_timeout=60.0) as server:
        print(f"web view: {server.address}  (open it in a browser)", flush=True)
        try:
            yield server.address
        finally:
            print("stopped web view", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--live", action="store_true", help="re-run until Ctrl-C")
    parser.add_argument(
        "--listen", default="127.0.0.1:8080", metavar="HOST:PORT", help="the web view's address"
    )
    parser.add_argument("--out", type=Path, default=HERE.parent / "var" / "demo")
    args = parser.parse_args(argv)
    # Ctrl-C and SIGTERM both stop the cell (also when started in the background, where the
    # shell leaves SIGINT ignored).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        with (
            skill_server("robot.py") as skills,
            executive(skills) as address,
            web_view(address, args.listen),
            grpc.insecure_channel(address) as channel,
        ):
            world = world_pb2_grpc.WorldServiceStub(channel)
            run = 0
            while True:
                run += 1
                print(f"pick-and-place run {run}", flush=True)
                # Its own process, so that Ctrl-C (or SIGINT to this one) ends the run at once:
                # the client's progress view would otherwise finish the tree first.
                subprocess.run(
                    [
                        sys.executable,
                        str(HERE / "pick_and_place.py"),
                        "--executive",
                        address,
                        "--out",
                        str(args.out),
                    ],
                    check=False,
                )
                if not args.live:
                    return 0
                world.Reset(world_pb2.ResetRequest(seed=run), timeout=60)
    except KeyboardInterrupt:
        print("interrupted: stopping the cell", flush=True)
        return 0


if __name__ == "__main__":
    sys.exit(main())
