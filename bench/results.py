"""Benches hand their figures to `make bench` (bench/run_all.py) through a JSON file.

Each bench takes `--json PATH`; run_all.py passes a temporary one per bench, gathers them
into bench/results.json and draws docs/performance.svg from it (bench/plot.py). Run by
hand without --json, a bench only prints.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def add_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", default="", help="write the figures to this file")


def write(args: argparse.Namespace, name: str, figures: dict[str, Any]) -> None:
    """Writes {"name": name, **figures} to --json, if given."""
    if args.json:
        Path(args.json).write_text(json.dumps({"name": name, **figures}, indent=1))
