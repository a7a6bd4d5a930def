"""The example basic skills served on a unix socket (`unix:PATH` or `unix-abstract:NAME`).

The SDK's SkillServer listens on HOST:PORT only; this serves the same SkillServicer on a
scheme address, for tests of registrations at such addresses. Prints
`skill server listening on ADDRESS` once ready; stops on SIGTERM/SIGINT.
"""

from __future__ import annotations

import asyncio
import runpy
import signal
import sys
from pathlib import Path

import grpc
from btexec.skills.service import SkillServicer
from btexec.v1 import skill_pb2_grpc

BASIC = Path(__file__).resolve().parents[2] / "examples" / "skills" / "basic.py"


async def serve(address: str) -> None:
    skills = runpy.run_path(str(BASIC))["SKILLS"]
    server = grpc.aio.server()
    skill_pb2_grpc.add_SkillServiceServicer_to_server(SkillServicer(skills), server)
    server.add_insecure_port(address)
    await server.start()
    print(f"skill server listening on {address}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    await server.stop(0.5)


if __name__ == "__main__":
    asyncio.run(serve(sys.argv[1]))
