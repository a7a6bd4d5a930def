"""Trees for the browser tests, as protobuf JSON (what the page's start form posts)."""

from __future__ import annotations

import json
from typing import Any

SLEEP = "type.googleapis.com/btexec.examples.v1.SleepParams"
ECHO = "type.googleapis.com/btexec.examples.v1.EchoParams"


def _sleep(node_id: int, seconds: float, name: str) -> dict[str, Any]:
    return {
        "id": node_id,
        "name": name,
        "task": {
            "call_behavior": {
                "skill_id": "sleep",
                "parameters": {"@type": SLEEP, "seconds": seconds},
                "return_value_name": f"slept_{node_id}",
            }
        },
    }


def naps(count: int, seconds: float, name: str = "naps") -> str:
    """A sequence of `count` sleeps, each writing its result to the blackboard."""
    children = [_sleep(i + 2, seconds, f"nap {i + 1}") for i in range(count)]
    tree = {"name": name, "root": {"id": 1, "name": name, "sequence": {"children": children}}}
    return json.dumps(tree)


def long_nap(seconds: float) -> str:
    return json.dumps({"name": "long nap", "root": _sleep(1, seconds, "long nap")})


def wide(nodes: int) -> str:
    """One sequence over nodes - 1 echo tasks (never started: a tree to render)."""
    children = [
        {
            "id": i + 2,
            "name": f"echo {i + 1}",
            "task": {
                "call_behavior": {
                    "skill_id": "echo",
                    "parameters": {"@type": ECHO, "text": f"n{i}", "number": i},
                }
            },
        }
        for i in range(nodes - 1)
    ]
    tree = {"name": "wide", "root": {"id": 1, "name": "wide", "sequence": {"children": children}}}
    return json.dumps(tree)
